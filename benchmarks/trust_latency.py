"""Latency cost of swarm membership: plain vs password login vs password login + access control
vs mutual TLS + access control.

For each configuration a real router process (``python -m rigidswarm.wire.router``) and two real client
processes play ping-pong with real agent keys: agent-0 puts on ``pos/0``, agent-1 echoes each
sample on ``pos/1``, agent-0 times the round trip. Configurations are interleaved over several
rounds in the same run so that machine load affects them alike; the result is each one's median
and p99 round trip and the ratio of its median to the plain run's.

    .venv/bin/python benchmarks/trust_latency.py [--pings 1000] [--rounds 3]

Prints a table and writes benchmarks/results/trust_latency.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rigidswarm.orchestrator.launch import free_port

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "trust_latency.json"
SWARM = "bench"
CONFIGS = ("plain", "usrpwd", "usrpwd+acl", "mtls+acl")


def _client(role: str, endpoint: str, pings: int) -> int:
    """Child process: ``echo`` (agent-1) or ``ping`` (agent-0, prints round trips in µs)."""
    import zenoh

    from rigidswarm.wire import keys
    from rigidswarm.wire.session import ZenohOptions, open_session
    from rigidswarm.wire.trust import load_credentials

    tls = os.environ.get("RS_BENCH_ZENOH_CONFIG") or None
    opts = ZenohOptions(connect=(endpoint,), credentials=load_credentials(),
                        config_file=None if tls is None else Path(tls))
    with open_session(opts, wait_s=10.0, name=role) as s:
        if role == "echo":
            pub = s.declare_publisher(keys.pos(SWARM, 1))
            sub = s.declare_subscriber(keys.pos(SWARM, 0), lambda sample: pub.put(
                sample.payload))
            print("ready", flush=True)
            sys.stdin.read()  # until the parent closes our stdin
            sub.undeclare()
            return 0
        pong = s.declare_subscriber(keys.pos(SWARM, 1), zenoh.handlers.FifoChannel(16))
        pub = s.declare_publisher(keys.pos(SWARM, 0))
        echoed, deadline = 0, time.monotonic() + 10.0
        while echoed < 20 and time.monotonic() < deadline:  # warm-up: until echoes return
            pub.put(b"warm")
            time.sleep(0.02)
            while pong.try_recv() is not None:
                echoed += 1
        rtts: list[float] = []
        for k in range(pings):
            t0 = time.perf_counter_ns()
            pub.put(k.to_bytes(8, "little"))
            while (sample := pong.try_recv()) is None:
                if time.perf_counter_ns() - t0 > 1e9:
                    break
            if sample is not None:
                rtts.append((time.perf_counter_ns() - t0) / 1e3)
            time.sleep(0.002)
        print(json.dumps(rtts), flush=True)
    return 0


def _spawn(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *args], cwd=ROOT, env={**os.environ, **env},
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def _wait_line(proc: subprocess.Popen, text: str) -> None:
    line = proc.stdout.readline()
    if text not in line:
        raise RuntimeError(f"expected {text!r}, got {line!r} (exit {proc.poll()})")


def measure(config: str, trust_dir: Path, pings: int) -> list[float]:
    """Round trips (µs) of ``pings`` messages through a router in ``config``."""
    proto = "tls" if config.startswith("mtls") else "tcp"
    endpoint = f"{proto}/127.0.0.1:{free_port()}"
    router_args = ["-m", "rigidswarm.wire.router", "--listen", endpoint]
    none = {"RIGIDSWARM_CREDENTIALS": "", "RS_BENCH_ZENOH_CONFIG": ""}

    def member(user: str) -> dict[str, str]:
        if config.startswith("usrpwd"):
            return {**none, "RIGIDSWARM_CREDENTIALS": str(trust_dir / "members" / f"{user}.cred")}
        if config.startswith("mtls"):
            return {**none, "RS_BENCH_ZENOH_CONFIG": str(trust_dir / "tls" / "members"
                                                          / f"{user}.json5")}
        return none

    if config.startswith("usrpwd"):
        router_args += ["--trust", str(trust_dir)] + (["--no-acl"] if config == "usrpwd" else [])
    elif config.startswith("mtls"):
        router_args += ["--zenoh-config", str(trust_dir / "tls" / "router.json5")]
    me = [str(Path(__file__).resolve())]
    procs = []
    try:
        router = _spawn(router_args, {})
        procs.append(router)
        _wait_line(router, "router ready")
        echo = _spawn([*me, "--role", "echo", "--endpoint", endpoint], member("agent-1"))
        procs.append(echo)
        _wait_line(echo, "ready")
        ping = _spawn([*me, "--role", "ping", "--endpoint", endpoint, "--pings", str(pings)],
                      member("agent-0"))
        procs.append(ping)
        out, _ = ping.communicate(timeout=120)
        return json.loads(out.strip().splitlines()[-1])
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                if p.stdin:
                    p.stdin.close()
                p.terminate()
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def main(pings: int, rounds: int) -> dict:
    from rigidswarm.wire.tls import write_swarm_tls
    from rigidswarm.wire.trust import write_swarm_trust

    samples: dict[str, list[float]] = {c: [] for c in CONFIGS}
    with tempfile.TemporaryDirectory() as tmp:
        trust = write_swarm_trust(Path(tmp) / "trust", SWARM, 2)
        write_swarm_tls(trust.root, SWARM, 2)
        for r in range(rounds):
            for config in CONFIGS if r % 2 == 0 else reversed(CONFIGS):
                samples[config] += measure(config, trust.root, pings)
    base = float(np.median(samples["plain"]))
    rows = []
    for config in CONFIGS:
        s = np.asarray(samples[config])
        rows.append({"config": config, "pings": int(s.size), "lost": pings * rounds - int(s.size),
                     "rtt_us_p50": float(np.median(s)), "rtt_us_p99": float(np.percentile(s, 99)),
                     "ratio_p50_vs_plain": float(np.median(s)) / base})
    print(f"{'config':<12} {'pings':>6} {'lost':>5} {'rtt p50 µs':>11} {'rtt p99 µs':>11} "
          f"{'p50 / plain':>11}")
    for row in rows:
        print(f"{row['config']:<12} {row['pings']:>6} {row['lost']:>5} {row['rtt_us_p50']:>11.0f} "
              f"{row['rtt_us_p99']:>11.0f} {row['ratio_p50_vs_plain']:>11.2f}")
    result = {"benchmark": "trust_latency", "rounds": rounds, "pings_per_round": pings,
              "machine_cpus": os.cpu_count(), "rows": rows}
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {RESULTS.relative_to(ROOT)}")
    return result


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pings", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--role", choices=("echo", "ping"), default=None, help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.role is not None:
        sys.path.insert(0, str(ROOT))
        sys.exit(_client(a.role, a.endpoint, a.pings))
    sys.path.insert(0, str(ROOT))
    main(a.pings, a.rounds)
