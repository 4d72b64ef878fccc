"""A new user's deployment by hand, on loopback: routers on IPv6 and Unix socket endpoints,
listen failures, an agent id the design does not know, and a neighbour whose wall clock is two
minutes behind (docs/deployment.md, "Deploying by hand: what was checked"). Real processes,
real SDPs; no mocks.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from conftest import Processes, free_port

from rigidswarm.wire.report import AgentReport

SKEW_S = -120.0  # the forged neighbour's clock: two minutes behind the receiver's

# A neighbour that runs on its own clock: it learns the design from the designer's weights and
# publishes, at 20 Hz, the target position of every agent but the real one, with honest seq/inc;
# the first neighbour of the real agent stamps its frames with a wall clock SKEW_S off.
FORGER = """
import json, random, sys, time
from rigidswarm.wire import keys
from rigidswarm.wire.messages import Position, Weights
from rigidswarm.wire.session import ZenohOptions, open_session

endpoint, swarm = sys.argv[1], sys.argv[2]
real, seconds, skew = int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
with open_session(ZenohOptions(connect=(endpoint,)), wait_s=20) as s:
    w = None
    deadline = time.monotonic() + 30
    while w is None and time.monotonic() < deadline:
        for r in s.get(keys.weights(swarm), timeout=1.0):
            if r.ok is not None:
                w = Weights.decode(r.ok.payload.to_bytes())
    skewed = min(w.neighbours(real))
    print(json.dumps({"skewed": skewed, "target": list(w.positions[real])}), flush=True)
    pubs = {j: s.declare_publisher(keys.pos(swarm, j)) for j in range(w.n) if j != real}
    inc = {j: random.getrandbits(32) + 1 for j in pubs}
    end = time.monotonic() + seconds
    k = 0
    while time.monotonic() < end:
        for j, pub in pubs.items():
            t = time.time() + (skew if j == skewed else 0.0)
            pub.put(Position(id=j, seq=k, t=t, epoch=w.epoch, position=tuple(w.positions[j]),
                             step=k, inc=inc[j]).encode())
        k += 1
        time.sleep(0.05)
"""


def _router(procs: Processes, endpoint: str, timeout: float = 15.0) -> subprocess.Popen:
    proc = procs.spawn("rigidswarm.wire.router", "--listen", endpoint, name="router")
    deadline = time.monotonic() + timeout
    while "router ready" not in procs.log("router", "out"):
        assert proc.poll() is None, procs.log("router")
        assert time.monotonic() < deadline, f"router not ready: {procs.log('router')}"
        time.sleep(0.05)
    return proc


def _designer(procs: Processes, endpoint: str, swarm: str) -> subprocess.Popen:
    return procs.spawn("rigidswarm.orchestrator.cli", "designer", "--swarm", swarm,
                       "--formation", "xiao-6", "--leaders", "0,1,2", "--connect", endpoint,
                       name="designer")


def _run_router(*endpoint: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rigidswarm.wire.router", "--listen", *endpoint],
                          capture_output=True, text=True, timeout=30)


def test_router_that_cannot_listen_says_why_in_one_line(tmp_path: Path) -> None:
    """Before: every listen failure read "no Zenoh router listens at : start the router or fix
    --connect" (the client's diagnosis, with no endpoint)."""
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        busy = _run_router(f"tcp/127.0.0.1:{port}")
    cases = {
        "busy": (busy, f"port {port} is in use"),
        "foreign": (_run_router("tcp/192.0.2.1:7447"), "192.0.2.1 is not an address of this machine"),
        "no folder": (_run_router(f"unixsock-stream/{tmp_path}/missing/r.sock"),
                      f"folder {tmp_path}/missing does not exist"),
        "no port": (_run_router("tcp/127.0.0.1"), "write tcp/HOST:PORT"),
    }
    for name, (done, expected) in cases.items():
        assert done.returncode == 2, (name, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and expected in lines[0], (name, lines)
        assert "no Zenoh router listens" not in lines[0], (name, lines)


def test_agent_with_an_id_the_design_lacks_exits_at_once(procs: Processes, tmp_path: Path) -> None:
    """Over IPv6 loopback: agent 9 of a 6-agent swarm. Before: it logged "not part of it" at
    every retry for --wait-weights seconds, then blamed the designer ("start the designer") and
    exited 3 (no router/weights)."""
    endpoint = f"tcp/[::1]:{free_port()}"
    _router(procs, endpoint)
    _designer(procs, endpoint, "v6")
    agent = procs.spawn("rigidswarm.agent", "--swarm", "v6", "--id", "9", "--connect", endpoint,
                        "--wait-weights", "60", name="agent-9")
    assert procs.wait_all([agent], timeout=90) == [2], procs.log("agent-9")
    log = procs.log("agent-9")
    assert "--id 9: swarm v6's design" in log and "agents 0..5" in log, log
    assert "start the designer" not in log and "not part of it" not in log, log


def test_neighbour_on_a_skewed_clock_is_used_and_not_counted_as_latency(
        procs: Processes, tmp_path: Path) -> None:
    """Over a Unix socket: real agent 4 among forged neighbours, one of which stamps its frames
    two minutes in the past. Its frames must be used (staleness and order run on the receiver's
    monotonic clock), and the report must say its clock is off instead of a p99 "latency" of
    120 000 ms (before: the receipt delays of every neighbour were pooled as latencies)."""
    sock = tmp_path / "router.sock"
    endpoint = f"unixsock-stream/{sock}"
    router = _router(procs, endpoint)
    _designer(procs, endpoint, "skew")
    (tmp_path / "forge_skewed.py").write_text(FORGER)
    forger = procs.spawn("forge_skewed", endpoint, "skew", "4", "25", str(SKEW_S), name="forger",
                         cwd=tmp_path)
    deadline = time.monotonic() + 60
    while not procs.log("forger", "out").strip():
        assert forger.poll() is None and time.monotonic() < deadline, procs.log("forger")
        time.sleep(0.1)
    forged = json.loads(procs.log("forger", "out").splitlines()[0])
    report = tmp_path / "agent-4.json"
    agent = procs.spawn("rigidswarm.agent", "--swarm", "skew", "--id", "4", "--connect", endpoint,
                        "--rate", "20", "--duration", "8", "--history", "--report", str(report),
                        name="agent-4")
    assert procs.wait_all([agent], timeout=60) == [0], procs.log("agent-4")
    rep = AgentReport.load(report)
    j = forged["skewed"]
    link = rep.links[j]
    assert link.received > 50 and link.used > 50, rep
    assert link.missed <= 0.1 * link.used, rep
    assert rep.drops.get("implausible", 0) == rep.drops.get("reordered", 0) == 0, rep.drops
    assert set(rep.clock_skew_s) == {j}, rep.clock_skew_s
    assert abs(rep.clock_skew_s[j] - SKEW_S) < 1.0, rep.clock_skew_s
    assert rep.latency_ms.n > 0 and rep.latency_ms.p99 < 5000, rep.latency_ms
    # and the law used them: agent 4 closed in on its target between its first and last tick
    target = forged["target"]
    first, last = rep.history[0][2:], rep.history[-1][2:]

    def err(z: list[float]) -> float:
        return sum((a - b) ** 2 for a, b in zip(z, target, strict=True)) ** 0.5

    assert err(last) < 0.5 * err(first), (first, last, target)
    procs.close()
    assert router.returncode == 0 and not sock.exists()  # the socket file went with the router


def test_endpoints_in_a_zenoh_config_file_are_used(procs: Processes, tmp_path: Path) -> None:
    """`--zenoh-config FILE` alone: the router listens, and a client connects, where the file
    says. Before: the default tcp/127.0.0.1:7447 silently replaced the file's endpoints."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    (tmp_path / "router.json5").write_text(
        f'{{ mode: "router", listen: {{ endpoints: ["{endpoint}"] }} }}')
    (tmp_path / "client.json5").write_text(
        f'{{ mode: "client", connect: {{ endpoints: {{ client: ["{endpoint}"] }} }} }}')
    router = procs.spawn("rigidswarm.wire.router", "--zenoh-config", str(tmp_path / "router.json5"),
                         name="router")
    designer = procs.spawn("rigidswarm.orchestrator.cli", "designer", "--swarm", "file",
                           "--formation", "xiao-6", "--leaders", "0,1,2",
                           "--zenoh-config", str(tmp_path / "client.json5"), name="designer")
    deadline = time.monotonic() + 60
    # the designer may connect before the router has printed its line (a loaded machine)
    while "[designer] ready" not in procs.log("designer") or not procs.log("router", "out"):
        assert designer.poll() is None and router.poll() is None, procs.log("designer")
        assert time.monotonic() < deadline, procs.log("designer") + procs.log("router")
        time.sleep(0.1)
    assert procs.log("router", "out").split() == ["router", "ready", endpoint]


def test_docker_compose_accepts_every_generated_file(tmp_path: Path) -> None:
    """The real `docker compose config` (it parses and resolves, no engine needed) on the files
    `rigidswarm compose` writes: plain, members only, and agents joining over IPv6. Before, the
    folders written as a user would (``--trust trust --runs out``) became named volumes, which
    compose refused ("refers to undefined volume trust")."""
    import shutil

    from conftest import ROOT

    if shutil.which("docker") is None or subprocess.run(
            ["docker", "compose", "version"], capture_output=True, timeout=30).returncode != 0:
        import pytest
        pytest.skip("docker compose v2 is not installed (docker/engine.sh ensure installs it)")
    cli = [sys.executable, "-m", "rigidswarm.orchestrator.cli"]
    demo = str(ROOT / "examples/demo.toml")
    subprocess.run([*cli, "trust", "--scenario", demo, "--out", str(tmp_path / "trust")],
                   check=True, capture_output=True, timeout=60)
    variants = {"plain": [], "trust": ["--trust", "trust", "--runs", "out"],
                "v6": ["--connect", "tcp/[::1]:7447"]}
    for name, extra in variants.items():
        out = tmp_path / f"{name}.yml"
        subprocess.run([*cli, "compose", demo, "--out", str(out), *extra], check=True, cwd=tmp_path,
                       capture_output=True, timeout=60)
        done = subprocess.run(["docker", "compose", "-f", str(out), "config", "--format", "json"],
                              capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert done.returncode == 0, (name, done.stderr)
        services = json.loads(done.stdout)["services"]
        agents = sorted(s for s in services if s.startswith("agent-"))
        assert agents == [f"agent-{i}" for i in range(6)], (name, sorted(services))
        mounts = [v for s in services.values() for v in s.get("volumes", [])]
        assert mounts and all(v["type"] == "bind" for v in mounts), (name, mounts)
        if name == "trust":
            assert all(services[a].get("secrets") for a in agents), services["agent-0"]
            assert {v["source"] for v in mounts} >= {str(tmp_path / "trust"), str(tmp_path / "out")}


def test_members_only_over_a_unix_socket(procs: Processes, tmp_path: Path) -> None:
    """A members-only router on a Unix socket: a refused login is named as such (before: "no
    Zenoh router listens", since only TCP endpoints were probed), and an agent started with
    another agent's credentials is bad input (before: it flew, and the router silently dropped
    everything it published)."""
    from rigidswarm.wire.trust import ENV_CREDENTIALS, Credentials, diagnose_open_failure

    trust_dir = tmp_path / "trust"
    subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", "trust", "--swarm", "m",
                    "--agents", "6", "--out", str(trust_dir)], check=True, capture_output=True,
                   timeout=60)
    endpoint = f"unixsock-stream/{tmp_path}/r.sock"
    procs.spawn("rigidswarm.wire.router", "--listen", endpoint, "--trust", str(trust_dir),
                name="router")
    deadline = time.monotonic() + 15
    while "router ready" not in procs.log("router", "out"):
        assert time.monotonic() < deadline, procs.log("router")
        time.sleep(0.05)
    why = diagnose_open_failure([endpoint], Credentials("agent-3", "wrong"))
    assert why.startswith(f"the router at {endpoint} is reachable but refused"), why
    agent = subprocess.run([sys.executable, "-m", "rigidswarm.agent", "--swarm", "m", "--id", "4",
                            "--connect", endpoint], capture_output=True, text=True, timeout=60,
                           env={**os.environ, ENV_CREDENTIALS: str(trust_dir / "members/agent-3.cred")})
    assert agent.returncode == 2, agent.stderr
    assert "--id 4 with the credentials of agent-3" in agent.stderr, agent.stderr


def test_designer_rides_out_a_router_restart(procs: Processes, tmp_path: Path) -> None:
    """Router restarted mid-run (SIGINT, a new process on the same port), agent 5 stopped while
    it is down. The designer's own link went with the router, and every token with it; before,
    it read that as agents leaving one by one: three re-designs for one restart (epoch 1 without
    the first token to go, a follower promoted to leader, epochs 2 and 3 as they came back).
    Now: no re-design for the restart, one for agent 5, which did not come back."""
    import signal

    from conftest import start_router

    port = free_port()
    endpoint = start_router(procs, port)
    router = procs.procs[-1][0]
    designer = _designer(procs, endpoint, "restart")
    # the agents fly until the test stops them: an agent ending its own flight is a departure
    # the designer re-designs for (under a suite's load agent 0 ended first and was "gone")
    agents = [procs.spawn("rigidswarm.agent", "--swarm", "restart", "--id", str(i), "--connect",
                          endpoint, "--rate", "20", "--duration", "120", "--report",
                          str(tmp_path / f"agent-{i}.json"), name=f"agent-{i}") for i in range(6)]
    deadline = time.monotonic() + 60
    while not all("first frame" in procs.log(f"agent-{i}") for i in range(6)):
        assert time.monotonic() < deadline, [procs.log(f"agent-{i}") for i in range(6)]
        time.sleep(0.2)
    router.send_signal(signal.SIGINT)
    assert procs.wait_all([router], timeout=15) == [0]
    agents[5].send_signal(signal.SIGTERM)
    assert procs.wait_all([agents[5]], timeout=15) == [0]
    time.sleep(1.0)
    start_router(procs, port)
    deadline = time.monotonic() + 45
    while "[designer] epoch 1" not in procs.log("designer"):
        assert designer.poll() is None and time.monotonic() < deadline, procs.log("designer")
        time.sleep(0.2)
    time.sleep(5.0)  # a re-design the restart wrong-footed would come within this window
    log = procs.log("designer")
    for agent in agents[:5]:
        agent.send_signal(signal.SIGTERM)
    assert procs.wait_all(agents[:5], timeout=60) == [0] * 5, procs.log("agent-0")
    assert "lost the router" in log and "agents [5] did not come back" in log, log
    # the restart itself re-designs nothing: epoch 1 is for agent 5, and no epoch has an agent
    # other than 5 leave or a follower promoted. (A later epoch for a link found stale, and
    # back, is the link-health mechanism: under a full suite's load a new link 0-3 of epoch 1
    # was stale for 0.5 s, so epochs 2 and 3 are allowed.)
    epochs = [line for line in log.splitlines() if line.startswith("[designer] epoch ")][1:]
    assert epochs and "(agent 5 gone)" in epochs[0], log
    assert all("leaders [0, 1, 2]" in e for e in epochs), log
    assert not [e for e in epochs[1:] if "gone" in e or "promoted" in e], log
    for i in range(5):
        rep = AgentReport.load(tmp_path / f"agent-{i}.json")
        assert rep.epochs[:2] == (0, 1), (i, rep.epochs)  # no epoch of the restart
