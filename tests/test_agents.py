"""Agents as real OS processes over a real Zenoh router on loopback (free ports, multicast off).

(a) sync lockstep reproduces `model.simulator.simulate_discrete` to 1e-9 (polygon-10 leaderless;
    zhao-7 with leaders 0, 1, 2 on a maneuver; weights served by query with an epoch switch at a
    given step, agents started before the router and before the weights exist);
(b) async free-running: tracking error < 1e-3 and fitted rate >= 0.9x the theoretical rate;
(c) 20 % injected loss on every link (async): still converges, the loss is what was asked;
(d) SIGKILL: another process sees the liveliness token vanish within 1 s; SIGTERM: clean exit;
    agents watching the orchestrator survive a router restart and stop when it goes;
(e) malformed / oversized / wrong-version / NaN / forged messages are counted and ignored.
Plus the pure link-fault filter, and that an agent process imports neither cvxpy nor rerun.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from rigidswarm.agent.faults import FaultFilter
from rigidswarm.designer.p1 import design_sparse_stress
from rigidswarm.model.formations import load_formation
from rigidswarm.model.maneuver import Maneuver
from rigidswarm.model.simulator import (
    fit_convergence_rate,
    simulate_discrete,
    theoretical_rate,
    tracking_errors,
)
from rigidswarm.model.stress import StressDesign
from rigidswarm.wire import keys
from rigidswarm.wire.codec import SCHEMA_VERSION, pack
from rigidswarm.wire.messages import Fault, Position, Weights
from rigidswarm.wire.report import AgentReport
from rigidswarm.wire.session import ZenohOptions, open_session
from tests.conftest import ROOT, Processes, free_port, start_router

ASYNC_RATE = 100.0  # Hz
ASYNC_GAIN = 6.5  # g λ_{D+2} ≈ 2.5 /s on polygon-10 (λ_{D+2} = 0.382): 1e-3 in ≈ 3 s


@pytest.fixture(scope="module")
def designs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[StressDesign, Path]]:
    out = {}
    root = tmp_path_factory.mktemp("designs")
    for name, leaders in (("polygon-10", None), ("zhao-7", [0, 1, 2])):
        d = design_sparse_stress(load_formation(name, leaders=leaders))
        assert d.check().valid
        path = root / f"{name}.json"
        path.write_text(d.to_json())
        out[name] = (d, path)
    return out


def initial_states(design: StressDesign, seed: int, spread: float = 0.5) -> np.ndarray:
    """The agents' default z_i(0) = p_i + spread·N(0, I), drawn as `agent.agent` does."""
    p = design.formation.positions
    return np.array([p[i] + spread * np.random.default_rng([seed, i]).standard_normal(p.shape[1])
                     for i in range(len(p))])


def spawn_agents(procs: Processes, endpoint: str, n: int, swarm: str, tmp: Path,
                 *args: str) -> list[subprocess.Popen]:
    return [procs.spawn("rigidswarm.agent", "--swarm", swarm, "--id", str(i), "--connect", endpoint,
                        "--report", str(tmp / f"report-{i}.json"), *args, name=f"agent-{i}")
            for i in range(n)]


def finish(procs: Processes, agents: list[subprocess.Popen], tmp: Path,
           timeout: float = 60.0) -> list[AgentReport]:
    codes = procs.wait_all(agents, timeout)
    logs = "\n".join(procs.log(f"agent-{i}")[-400:] for i in range(len(agents)))
    assert codes == [0] * len(agents), f"agent exit codes {codes}\n{logs}"
    return [AgentReport.load(tmp / f"report-{i}.json") for i in range(len(agents))]


def swarm_errors(reports: list[AgentReport], positions: np.ndarray, step_s: float = 0.02):
    """Rebuild Z(t) on a common wall-clock grid from the agents' histories (each agent's latest
    state at t) over the window where all ran; returns (t, δ(t))."""
    hist = [np.array(r.history) for r in reports]
    t0, t1 = max(h[0, 0] for h in hist), min(h[-1, 0] for h in hist)
    grid = np.arange(t0, t1, step_s)
    z = np.stack([h[np.searchsorted(h[:, 0], grid, side="right") - 1, 2:] for h in hist], axis=1)
    return grid - t0, tracking_errors(z, positions)


def wait_for_log(procs: Processes, n: int, text: str, timeout: float = 30.0) -> None:
    """Block until agents 0..n-1 all logged a line containing ``text``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if all(text in procs.log(f"agent-{i}") for i in range(n)):
            return
        time.sleep(0.05)
    raise AssertionError(f"not every agent logged {text!r}: {procs.log('agent-0')}")


def wait_for_positions(session: zenoh.Session, swarm: str, n: int, timeout: float = 30.0) -> None:
    """Block until every agent 0..n-1 has published a position (so it is subscribed)."""
    sub = session.declare_subscriber(keys.pos_all(swarm), zenoh.handlers.RingChannel(1024))
    seen: set[int] = set()
    deadline = time.monotonic() + timeout
    while len(seen) < n and time.monotonic() < deadline:
        s = sub.try_recv()
        if s is None:
            time.sleep(0.005)
            continue
        seen.add(keys.last_id(str(s.key_expr)))
    sub.undeclare()
    assert len(seen) == n, f"only agents {sorted(seen)} published"


# ---- pure: the link-fault filter ---------------------------------------------------------------


def _pattern(f: FaultFilter, sender: int, n: int = 2000) -> list[bool]:
    return [f.drops(sender) for _ in range(n)]


def test_fault_filter_is_seeded_per_link_and_matches_the_requested_loss() -> None:
    loss = Fault("loss", p=0.2, seed=7)
    a, b = FaultFilter(0), FaultFilter(0)
    a.apply(loss)
    b.apply(loss)
    pa, pb = _pattern(a, 1), _pattern(b, 1)
    assert pa == pb  # reproducible
    assert pa != _pattern(a, 2)  # links do not share a stream
    assert 0.17 < np.mean(pa) < 0.23
    assert a.judged == {1: 2000, 2: 2000}  # every sample under loss
    c = FaultFilter(3)
    c.apply(Fault("cut", links=((3, 4),)))
    assert all(_pattern(c, 4, 50)) and not any(_pattern(c, 5, 50))
    c.apply(Fault("restore", links=((4, 3),)))
    assert not any(_pattern(c, 4, 50))
    assert c.judged == {4: 50}  # kept over the restore; none after it
    c.apply(Fault("delay", links=((3, 5),), delay_ms=20.0))
    _pattern(c, 5, 50)
    assert 5 not in c.judged  # a delay drops nothing, so it judges nothing
    burst = FaultFilter(1)
    burst.apply(Fault("burst", links=((1, 2),), p=0.05, burst=6, seed=1))
    drops = np.array(_pattern(burst, 2, 5000), dtype=int)
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, drops, 0])))[::2]
    if drops[-1]:  # the sample ends inside a burst: its last run is cut short
        runs = runs[:-1]
    assert len(runs) > 20 and np.all(runs % 6 == 0)  # runs of L (or back-to-back bursts)
    burst.apply(Fault("clear"))
    assert not any(_pattern(burst, 2, 100))
    assert burst.judged == {2: 5000}


# ---- (a) sync lockstep equals the reference simulator --------------------------------------


@pytest.mark.parametrize("name", ["polygon-10", "zhao-7"])
def test_sync_lockstep_reproduces_simulate_discrete(designs, procs, router, tmp_path,
                                                    name) -> None:
    design, path = designs[name]
    n, steps, dt, gain = design.formation.n, 40, 0.1, 1.0
    extra: list[str] = []
    maneuver = None
    if design.formation.leaders:
        maneuver = Maneuver.translation([1.0, -0.5], duration=2.0, start=0.5)
        (tmp_path / "man.json").write_text(json.dumps(maneuver.to_dict()))
        extra = ["--maneuver", str(tmp_path / "man.json")]
    agents = spawn_agents(procs, router, n, f"sync-{name}", tmp_path, "--weights", str(path),
                          "--mode", "sync", "--rate", "0", "--dt", str(dt), "--gain", str(gain),
                          "--steps", str(steps), "--seed", "3", "--sync-timeout", "20",
                          *extra)  # no step timed out even on a busy machine: exact lockstep
    reports = finish(procs, agents, tmp_path)
    ref = simulate_discrete(design.omega, initial_states(design, 3), steps, dt, gain,
                            leaders=design.formation.leaders, maneuver=maneuver,
                            positions=design.formation.positions)
    z = np.array([r.position for r in reports])
    assert all(r.step == steps for r in reports)
    assert all(r.drops.get("sync_timeout", 0) == 0 for r in reports)
    assert np.max(np.abs(z - ref.z[-1])) < 1e-9
    assert np.max(np.abs(z - ref.z[0])) > 1e-3  # the swarm did move


def test_sync_waits_for_router_and_weights_then_switches_epoch_at_the_step(designs, procs,
                                                                           tmp_path) -> None:
    """Agents start before the router and before any weights; the test serves epoch 0 on the
    weights queryable, then publishes epoch 1 (Ω/2) with switch_step = 15: the swarm equals
    15 simulator steps with Ω followed by 15 with Ω/2."""
    design, _ = designs["polygon-10"]
    n, steps, switch, dt = design.formation.n, 30, 15, 0.1
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    swarm = "epochs"
    agents = spawn_agents(procs, endpoint, n, swarm, tmp_path, "--mode", "sync", "--rate", "20",
                          "--dt", str(dt), "--steps", str(steps), "--seed", "5")
    wait_for_log(procs, n, "zenoh router")  # the agents are up, retrying the router
    start_router(procs, int(endpoint.rsplit(":", 1)[1]))
    w0 = Weights.from_design_dict(design.to_dict(), epoch=0)
    w1 = replace(w0, epoch=1, switch_step=switch,
                 edges=tuple((i, j, 0.5 * w) for i, j, w in w0.edges))
    with open_session(ZenohOptions(connect=(endpoint,))) as s:
        wait_for_log(procs, n, "for weights")  # ... and now waiting for weights
        queryable = s.declare_queryable(keys.weights(swarm), zenoh.handlers.FifoChannel(64))
        served = 0
        deadline = time.monotonic() + 30
        sub = s.declare_subscriber(keys.pos_all(swarm), zenoh.handlers.RingChannel(1024))
        started: set[int] = set()
        while len(started) < n and time.monotonic() < deadline:
            q = queryable.try_recv()
            if q is not None:
                q.reply(keys.weights(swarm), w0.encode())
                served += 1
            smp = sub.try_recv()
            if smp is not None:
                started.add(keys.last_id(str(smp.key_expr)))
            if q is None and smp is None:
                time.sleep(0.002)
        s.put(keys.weights(swarm), w1.encode())
        reports = finish(procs, agents, tmp_path)
        queryable.undeclare()
        sub.undeclare()
    assert served >= n
    z0 = initial_states(design, 5)
    half = simulate_discrete(design.omega, z0, switch, dt).z[-1]
    ref = simulate_discrete(0.5 * design.omega, half, steps - switch, dt).z[-1]
    assert all(r.epochs == (0, 1) and r.step == steps for r in reports)
    assert np.max(np.abs(np.array([r.position for r in reports]) - ref)) < 1e-9


# ---- (b), (c) async free-running --------------------------------------------------------------


def _run_async(designs, procs, router, tmp_path, swarm: str, loss: float | None = None):
    design, path = designs["polygon-10"]
    n = design.formation.n
    agents = spawn_agents(procs, router, n, swarm, tmp_path, "--weights", str(path),
                          "--mode", "async", "--rate", str(ASYNC_RATE), "--gain", str(ASYNC_GAIN),
                          "--duration", "5", "--seed", "1", "--history")
    if loss is not None:
        with open_session(ZenohOptions(connect=(router,))) as s:
            wait_for_positions(s, swarm, n)  # all subscribed to faults (and in the start barrier)
            s.put(keys.faults(swarm), Fault("loss", p=loss, seed=11).encode())
    reports = finish(procs, agents, tmp_path)
    t, err = swarm_errors(reports, design.formation.positions)
    return design, reports, t, err


def test_async_converges_at_the_theoretical_rate(designs, procs, router, tmp_path) -> None:
    design, reports, t, err = _run_async(designs, procs, router, tmp_path, "async")
    dt = reports[0].dt
    assert dt == pytest.approx(1 / ASYNC_RATE)
    # δ decays per tick by ρ = max|1 − dt g λ|: per second, by the ticks each agent achieved
    # (ASYNC_RATE unless the machine is starved; late ticks make the loop slower, not wrong).
    # The tick rate only converts the bound; it is not asserted (pace is benchmarks' business).
    hist = [np.array(r.history)[1:] for r in reports]  # row 0 is before the start barrier
    ticks_per_s = np.mean([(h[-1, 1] - h[0, 1]) / (h[-1, 0] - h[0, 0]) for h in hist])
    rate = theoretical_rate(design.omega, 2, ASYNC_GAIN, dt=dt) * dt * ticks_per_s
    fit = fit_convergence_rate(t, err)
    assert err[-1] < 1e-3
    assert fit.rate >= 0.9 * rate, (fit, rate)
    stale = sum(r.drops.get("stale", 0) for r in reports)
    assert stale < 0.01 * sum(r.ticks for r in reports)


def test_async_converges_with_20_percent_loss_on_every_link(designs, procs, router,
                                                            tmp_path) -> None:
    _, reports, _, err = _run_async(designs, procs, router, tmp_path, "lossy", loss=0.2)
    assert err[-1] < 1e-3
    assert err[-1] < 1e-3 * err[0]
    dropped = sum(r.drops.get("fault", 0) for r in reports)
    accepted = sum(link.received for r in reports for link in r.links.values())
    assert 0.15 < dropped / (dropped + accepted) < 0.25


def test_async_epoch_switch_waits_until_the_new_neighbours_are_heard(designs, procs, router,
                                                                     tmp_path) -> None:
    """Epoch 1 (P1 at α = 1.5: 35 links, a superset of epoch 0's 15) gives every agent new
    neighbours. They are subscribed to on receipt and the switch waits for their first value,
    so no new neighbour is ever missing from the sum (without the wait each is missing at the
    switch tick: missed ≥ 1), and the swarm converges on the new stress."""
    design, path = designs["polygon-10"]
    dense = design_sparse_stress(design.formation, alpha=1.5)
    assert set(design.edges) < set(dense.edges)
    n, swarm = design.formation.n, "rejoin-epoch"
    agents = spawn_agents(procs, router, n, swarm, tmp_path, "--weights", str(path),
                          "--mode", "async", "--rate", "20", "--gain", "2", "--duration", "8",
                          "--seed", "1", "--stale-after", "2")
    with open_session(ZenohOptions(connect=(router,))) as s:
        wait_for_positions(s, swarm, n)  # all flying epoch 0 (subscribed to weights)
        s.put(keys.weights(swarm), Weights.from_design_dict(dense.to_dict(), epoch=1).encode())
        reports = finish(procs, agents, tmp_path)
    old = {i: {j for e in design.edges for j in e if i in e and j != i} for i in range(n)}
    new_links = [(r.id, j) for r in reports for j in r.links if j not in old[r.id]]
    assert all(r.epochs == (0, 1) for r in reports), [r.epochs for r in reports]
    assert len(new_links) == 2 * (len(dense.edges) - len(design.edges))
    missed = [reports[i].links[j].missed for i, j in new_links]
    assert missed == [0] * len(missed), dict(zip(new_links, missed, strict=True))
    final = np.array([r.position for r in reports])
    assert tracking_errors(final[None], design.formation.positions)[0] < 1e-2


# ---- (d) liveliness and signals --------------------------------------------------------------


LONG_LEASE_S = 60.0  # a lease no connection close on loopback comes near, even under load


def test_sigkill_token_vanishes_before_the_lease_and_sigterm_exits_cleanly(designs, procs, router,
                                                                            tmp_path) -> None:
    """A SIGKILLed agent's token goes when its connection closes, not when its lease runs out.
    The agents' lease is set to LONG_LEASE_S, so the two are told apart by a bounded wait of
    half of it, not by a wall-time bound (≈ 3 ms on a quiet loopback)."""
    _, path = designs["polygon-10"]
    swarm = "alive"
    agents = spawn_agents(procs, router, 3, swarm, tmp_path, "--weights", str(path),
                          "--mode", "async", "--rate", "20", "--start-wait", "0.2",
                          "--lease-ms", str(int(LONG_LEASE_S * 1000)))
    with open_session(ZenohOptions(connect=(router,))) as s:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # all three tokens present (liveliness query)
            ids = {keys.last_id(str(r.ok.key_expr))
                   for r in s.liveliness().get(keys.alive_all(swarm), timeout=1.0) if r.ok}
            if ids == {0, 1, 2}:
                break
            time.sleep(0.1)
        assert ids == {0, 1, 2}, (ids, [p.poll() for p in agents], procs.log("agent-1"))
        sub = s.liveliness().declare_subscriber(keys.alive_all(swarm),
                                                zenoh.handlers.FifoChannel(256), history=True)
        alive: set[int] = set()

        def drain(until: float, want) -> float | None:
            while time.monotonic() < until:
                smp = sub.try_recv()
                if smp is None:
                    time.sleep(0.001)
                    continue
                i = keys.last_id(str(smp.key_expr))
                if smp.kind == zenoh.SampleKind.PUT:
                    alive.add(i)
                else:
                    alive.discard(i)
                if want():
                    return time.monotonic()
            return None

        up = drain(time.monotonic() + 30, lambda: alive == {0, 1, 2})
        assert up is not None, (alive, [p.poll() for p in agents], procs.log("agent-1"))
        # let them tick: a token (and the first frames, sent during the start barrier) come
        # before the first tick, which a loaded machine can delay past a fixed sleep
        pos = s.declare_subscriber(keys.pos(swarm, 2), zenoh.handlers.RingChannel(16))
        ticking = time.monotonic() + 30
        while (smp := pos.try_recv()) is None or Position.decode(smp.payload.to_bytes()).step < 1:
            assert time.monotonic() < ticking, ("agent 2 never ticked", procs.log("agent-2"))
            time.sleep(0.01)
        pos.undeclare()
        agents[1].send_signal(signal.SIGKILL)
        killed = time.monotonic()
        assert drain(killed + LONG_LEASE_S / 2, lambda: 1 not in alive) is not None
        agents[2].send_signal(signal.SIGTERM)
        assert agents[2].wait(10) == 0
        assert drain(time.monotonic() + 5, lambda: 2 not in alive) is not None
        report = AgentReport.load(tmp_path / "report-2.json")
        assert report.stopped_by == "signal" and report.ticks > 0
        agents[0].send_signal(signal.SIGINT)
        assert agents[0].wait(10) == 0
        sub.undeclare()


def test_a_second_agent_with_a_running_id_is_refused_and_a_crashed_one_is_replaced(
        designs, procs, router, tmp_path) -> None:
    """Two processes publishing pos/0 would interleave two positions: the second start of an id
    whose token is held exits 2 with one line; after a SIGKILL of the holder the id is free."""
    _, path = designs["polygon-10"]
    args = ("--swarm", "dup", "--id", "0", "--connect", router, "--weights", str(path),
            "--rate", "20", "--start-wait", "0.2")
    first = procs.spawn("rigidswarm.agent", *args, "--duration", "60", name="first")
    with open_session(ZenohOptions(connect=(router,))) as s:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not any(
                r.ok for r in s.liveliness().get(keys.alive("dup", 0), timeout=1.0)):
            time.sleep(0.1)
    second = procs.spawn("rigidswarm.agent", *args, "--duration", "1", name="second")
    assert second.wait(30) == 2
    line = procs.log("second").strip().splitlines()[-1]
    assert "agent 0 of swarm dup is already running" in line and "Traceback" not in procs.log("second")
    assert first.poll() is None
    first.send_signal(signal.SIGKILL)
    first.wait(10)
    third = procs.spawn("rigidswarm.agent", *args, "--duration", "1", name="third")
    assert third.wait(30) == 0, procs.log("third")


def test_sigterm_while_waiting_for_the_router_says_so_and_exits_cleanly(procs) -> None:
    """The wait for a router ends on SIGTERM with exit code 0 and a true line (it used to say
    "not opened after 30 s" after 1 s, with exit code 3)."""
    agent = procs.spawn("rigidswarm.agent", "--swarm", "early", "--id", "0", "--connect",
                        f"tcp/127.0.0.1:{free_port()}", name="agent")
    deadline = time.monotonic() + 30  # a bound on the wait, not a timing under test
    while ("waiting up to 30 s for a zenoh router" not in procs.log("agent")
           and agent.poll() is None and time.monotonic() < deadline):
        time.sleep(0.05)
    assert "waiting up to 30 s for a zenoh router" in procs.log("agent"), procs.log("agent")
    agent.send_signal(signal.SIGTERM)
    assert agent.wait(10) == 0, procs.log("agent")
    last = procs.log("agent").strip().splitlines()[-1]
    assert "stopped (signal): interrupted while waiting for a zenoh router" in last, last


def test_watched_agents_survive_a_router_restart_and_stop_when_the_orchestrator_goes(
        designs, procs, tmp_path) -> None:
    """--watch-orchestrator: a router restart takes every token away at once (the orchestrator's
    included) for longer than the 1 s grace; the agents reconnect and fly on. When the
    orchestrator's token alone goes, they stop ("orchestrator gone")."""
    _, path = designs["polygon-10"]
    swarm, n, port = "watched", 3, free_port()
    endpoint = start_router(procs, port)
    agents = spawn_agents(procs, endpoint, n, swarm, tmp_path, "--weights", str(path),
                          "--mode", "async", "--rate", "20", "--start-wait", "0.2",
                          "--duration", "600", "--watch-orchestrator", "--lease-ms", "1000")
    with open_session(ZenohOptions(connect=(endpoint,), lease_ms=1000)) as s:
        token = s.liveliness().declare_token(keys.alive(swarm, "orchestrator"))
        wait_for_positions(s, swarm, n)
        time.sleep(0.5)  # the agents have seen the token (history) before it goes
        router = next(p for p, name in procs.procs if name == "router")
        router.kill()
        router.wait(10)
        time.sleep(3.0)  # three times the grace with no router at all
        start_router(procs, port)
        wait_for_positions(s, swarm, n, timeout=60.0)  # heard again, through the new router
        assert [a.poll() for a in agents] == [None] * n, procs.log("agent-0")
        token.undeclare()
        reports = finish(procs, agents, tmp_path, timeout=30.0)
    assert [r.stopped_by for r in reports] == ["orchestrator gone"] * n


# ---- (e) hostile input -----------------------------------------------------------------------


def _frame(**override) -> bytes:
    body = {"id": 0, "seq": 10**6, "t": time.time(), "epoch": 0, "p": [0.0, 0.0], "k": 10**6}
    body.update(override)
    return pack("pos", body)


def test_bad_messages_are_counted_and_ignored(designs, procs, router, tmp_path) -> None:
    design, path = designs["polygon-10"]
    n, swarm, target = design.formation.n, "hostile", 1
    w = Weights.from_design_dict(design.to_dict())
    nbrs = {i: set(w.neighbours(i)) for i in range(n)}
    other = next(iter(nbrs[target] - {0}))  # a neighbour of `target` used as a forged id
    agents = spawn_agents(procs, router, n, swarm, tmp_path, "--weights", str(path),
                          "--mode", "async", "--rate", str(ASYNC_RATE), "--gain", str(ASYNC_GAIN),
                          "--duration", "5", "--seed", "2", "--history")
    rounds = 5
    bad = {
        "malformed": b"\xc1 not msgpack",
        "oversized": _frame(id=target, pad="x" * 2000),
        "version": msgpack.packb({"v": SCHEMA_VERSION + 1, "type": "pos", "id": target}),
        "non_finite": _frame(id=target, p=[math.nan, 0.0]),
        "dimension": _frame(id=target, p=[0.0, 0.0, 0.0]),
        "id_range": _frame(id=n + 3),
        "schema": _frame(id=target, seq=-1),
        "forged": Position(id=other, seq=10**6, t=time.time(), epoch=0, position=(9.0, 9.0),
                           step=10**6).encode(),
    }
    with open_session(ZenohOptions(connect=(router,))) as s:
        wait_for_positions(s, swarm, n)
        for _ in range(rounds):
            for frame in bad.values():
                s.put(keys.pos(swarm, target), frame)
            s.put(keys.faults(swarm), b"\xc1 not msgpack")
            s.put(keys.weights(swarm), msgpack.packb({"v": SCHEMA_VERSION, "type": "weights"}))
            time.sleep(0.05)
        reports = finish(procs, agents, tmp_path)
    for i, r in enumerate(reports):
        drops = r.drops
        listens = target in nbrs[i]
        for reason in ("oversized", "version", "non_finite", "dimension", "id_range"):
            assert drops.get(reason, 0) == (rounds if listens else 0), (i, reason, drops)
        assert drops.get("malformed", 0) == rounds * (2 if listens else 1), (i, drops)
        assert drops.get("schema", 0) == rounds * (2 if listens else 1), (i, drops)  # + weights
        forged = drops.get("key_mismatch", 0) + drops.get("not_neighbour", 0)
        assert forged == (rounds if listens else 0), (i, drops)
        if listens:
            assert drops.get("key_mismatch", 0) == (rounds if other in nbrs[i] else 0)
        dropped = r.links[target].dropped if target in r.links else 0
        assert dropped == (len(bad) * rounds if listens else 0)
    _, err = swarm_errors(reports, design.formation.positions)
    assert err[-1] < 1e-3


# ---- the agent process stays light ---------------------------------------------------------


def test_agent_process_imports_neither_cvxpy_nor_rerun(designs, router, tmp_path) -> None:
    _, path = designs["polygon-10"]
    code = (
        "import sys\nfrom agent.__main__ import cli\n"
        f"rc = cli(['--swarm', 'light', '--id', '0', '--connect', {router!r}, '--weights', "
        f"{str(path)!r}, '--steps', '3', '--start-wait', '0.1', '--rate', '50'])\n"
        "heavy = sorted({m.split('.')[0] for m in sys.modules} & {'cvxpy', 'rerun', 'scipy', "
        "'matplotlib', 'clarabel'})\n"
        "print('rc', rc, 'heavy', heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert "rc 0 heavy []" in out.stdout, out.stdout + out.stderr


def test_sync_cut_link_times_out_per_step_and_never_deadlocks(designs, procs, router,
                                                              tmp_path) -> None:
    """A cut link in lockstep: both ends miss each other (counted as sync_timeout and fault
    drops) and every agent still completes all its steps."""
    design, path = designs["polygon-10"]
    n, swarm, steps = design.formation.n, "cut", 40
    a, b = design.edges[0]
    agents = spawn_agents(procs, router, n, swarm, tmp_path, "--weights", str(path), "--mode",
                          "sync", "--rate", "50", "--steps", str(steps), "--sync-timeout", "0.05")
    with open_session(ZenohOptions(connect=(router,))) as s:
        wait_for_positions(s, swarm, n)
        s.put(keys.faults(swarm), Fault("cut", links=((a, b),)).encode())
        reports = finish(procs, agents, tmp_path)
    assert all(r.step == steps for r in reports)
    for i, j in ((a, b), (b, a)):
        assert reports[i].links[j].missed > 0
        assert reports[i].drops["fault"] > 0 and reports[i].drops["sync_timeout"] > 0
    assert all("fault" not in r.drops for i, r in enumerate(reports) if i not in (a, b))
    # messages accounted for: re-published steps are frames sent too, the cut ones as well
    for r in reports:
        for link in r.links.values():
            assert link.expected >= link.received + link.dropped > 0, r
    assert reports[a].links[b].dropped > 0 and reports[b].links[a].dropped > 0


@pytest.mark.parametrize("launcher", [("rigidswarm.agent",), ("rigidswarm.orchestrator.cli",
                                                              "agent")])
def test_a_negative_first_coordinate_is_the_initial_position(designs, procs, router, tmp_path,
                                                             launcher) -> None:
    """``--initial -3,3`` (two words): argparse alone read -3,3 as an option and stopped."""
    _, path = designs["polygon-10"]
    report = tmp_path / "agent-3.json"
    agent = procs.spawn(*launcher, "--swarm", "negative", "--id", "3", "--connect", router,
                        "--weights", str(path), "--initial", "-3,3", "--steps", "0",
                        "--start-wait", "0.1", "--report", str(report), name="agent-3")
    assert procs.wait_all([agent], timeout=60) == [0], procs.log("agent-3")
    rep = AgentReport.load(report)
    assert (rep.step, rep.position, rep.leader) == (0, (-3.0, 3.0), False)


@pytest.mark.parametrize(("args", "message"), [
    (["--swarm", "a/b", "--id", "0"], "swarm name"),
    (["--swarm", "s", "--id", "0", "--mode", "async", "--rate", "0"], "rate"),
    (["--swarm", "s", "--id", "0", "--weights", "/nonexistent/design.json"], "weights file"),
    (["--swarm", "s", "--id", "99", "--weights", "{polygon}"], "--id 99"),
    (["--swarm", "s", "--id", "-1"], "agent ids are 0"),
    # these two used to fly a diverging swarm / exit 3 ("no router")
    (["--swarm", "s", "--id", "0", "--weights", "{polygon}", "--gain", "10", "--dt", "1"],
     "Euler step unstable"),
    (["--swarm", "s", "--id", "0", "--connect", "foo"], "endpoint 'foo'"),
])
def test_bad_agent_arguments_fail_with_a_clear_message(designs, args, message) -> None:
    args = [a.replace("{polygon}", str(designs["polygon-10"][1])) for a in args]
    out = subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", "agent", *args,
                          "--connect", f"tcp/127.0.0.1:{free_port()}", "--wait-router", "0"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stderr
    assert message in out.stderr and "Traceback" not in out.stderr
