"""How many agent processes fit on this machine: N in {10, 30, 50, 100} at a given rate.

For each N: a real router process (``python -m rigidswarm.wire.router``) and N real agent processes
(``python -m rigidswarm.agent --mode async``) on a random generic 2-D formation with the Yang et al. banded
stress (no solver needed; max degree 6, so each agent listens to up to 6 neighbours). After
all agents publish and a warm-up, a measurement window of ``--window`` seconds gives

- ``cpu_cores``: CPU seconds of router + agents (/proc/<pid>/stat) per wall second
  (``router_cores``: the router's share);
- ``delivered``: accepted / expected neighbour samples over the window (from the agents' own
  ``health/<i>`` link counters: expected = the neighbour's sequence-number span);
- ``late_ticks``: fraction of control ticks that overran their period (health counters);
- ``latency_ms_p50/p99``: one-way publication → delivery latency of ``pos/<i>`` samples, taken
  by this process with a callback subscriber (sender's ``time.time()`` in the frame);
- ``rss_mib``: mean resident memory per agent process (VmRSS).

Then ``ctl stop`` ends the agents. The machine is shared: the 1-minute load average before each
row is recorded as ``load_1min``.

    .venv/bin/python benchmarks/swarm_scaling.py [--sizes 10 30 50 100] [--rate 20] [--window 10]

Prints a table and writes benchmarks/results/swarm_scaling.json (a list of rows).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "benchmarks" / "results" / "swarm_scaling.json"
CLK_TCK = os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime + stime


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def write_design(n: int, path: Path) -> None:
    from rigidswarm.designer.baselines.yang import yang_design
    from rigidswarm.model.formations import load_formation

    design = yang_design(load_formation(f"random:{n}:2:seed=1"))
    if not design.check().valid:
        raise RuntimeError(f"the benchmark design for N = {n} is invalid: {design.check()}")
    path.write_text(design.to_json())


def run_size(n: int, rate: float, window: float, warmup: float, tmp: Path) -> dict:
    from rigidswarm.wire import keys
    from rigidswarm.wire.messages import Control, Health, Position
    from rigidswarm.wire.session import ZenohOptions, open_session

    swarm = f"scale{n}"
    design = tmp / f"design-{n}.json"
    write_design(n, design)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    logs = open(tmp / f"scale-{n}.log", "wb")  # noqa: SIM115 - closed below
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    router = subprocess.Popen([sys.executable, "-m", "rigidswarm.wire.router", "--listen", endpoint],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=logs, env=env)
    assert "router ready" in router.stdout.readline().decode()
    load = os.getloadavg()[0]
    agents = [subprocess.Popen(
        [sys.executable, "-m", "rigidswarm.agent", "--swarm", swarm, "--id", str(i), "--connect", endpoint,
         "--weights", str(design), "--mode", "async", "--rate", str(rate), "--gain", "1",
         "--health-period", "1", "--start-wait", "60", "--seed", str(i)],
        cwd=ROOT, stdout=logs, stderr=logs, env=env) for i in range(n)]
    pids = [router.pid] + [a.pid for a in agents]
    latencies: list[float] = []
    lock = threading.Lock()

    def on_pos(sample) -> None:
        now = time.time()
        try:
            m = Position.decode(sample.payload.to_bytes())
        except ValueError:
            return
        with lock:
            latencies.append(now - m.t)

    import zenoh

    health: dict[int, list[tuple[float, Health]]] = {i: [] for i in range(n)}
    try:
        with open_session(ZenohOptions(connect=(endpoint,))) as s:
            hsub = s.declare_subscriber(keys.health_all(swarm), zenoh.handlers.FifoChannel(10000))

            def drain_health() -> None:
                while (smp := hsub.try_recv()) is not None:
                    h = Health.decode(smp.payload.to_bytes())
                    health[h.id].append((time.monotonic(), h))

            deadline = time.monotonic() + 120 + n
            while time.monotonic() < deadline and not all(health.values()):
                drain_health()
                time.sleep(0.1)
            if not all(health.values()):
                raise RuntimeError(f"only {sum(map(bool, health.values()))}/{n} agents reported")
            end_warm = time.monotonic() + warmup
            while time.monotonic() < end_warm:
                drain_health()
                time.sleep(0.05)
            psub = s.declare_subscriber(keys.pos_all(swarm), on_pos)
            t0, cpu0 = time.monotonic(), sum(cpu_seconds(p) for p in pids)
            r0 = cpu_seconds(router.pid)
            while time.monotonic() < t0 + window:
                drain_health()
                time.sleep(0.05)
            t1, cpu1 = time.monotonic(), sum(cpu_seconds(p) for p in pids)
            r1 = cpu_seconds(router.pid)
            rss = float(np.mean([rss_mib(a.pid) for a in agents]))
            psub.undeclare()
            s.put(keys.ctl(swarm), Control("stop").encode())
            drain_health()
    finally:
        codes = []
        for a in agents:
            try:
                codes.append(a.wait(10))
            except subprocess.TimeoutExpired:
                a.kill()
                codes.append(a.wait())
        router.terminate()
        router.wait(10)
        logs.close()
    rec = acc = ticks = late = 0
    for snaps in health.values():
        inside = [h for t, h in snaps if t0 <= t <= t1]
        if len(inside) < 2:
            continue
        first, last = inside[0], inside[-1]
        before = {lk.neighbour: lk for lk in first.links}
        for lk in last.links:
            b = before.get(lk.neighbour)
            if b is not None:
                acc += lk.received - b.received
                rec += lk.expected - b.expected
        ticks += last.ticks - first.ticks
        late += last.late_ticks - first.late_ticks
    lat = np.array(latencies) * 1e3
    return {
        "n": n, "rate_hz": rate, "cpu_cores": (cpu1 - cpu0) / (t1 - t0),
        "router_cores": (r1 - r0) / (t1 - t0),
        "delivered": acc / rec if rec else float("nan"),
        "late_ticks": late / ticks if ticks else float("nan"),
        "latency_ms_p50": float(np.median(lat)) if lat.size else float("nan"),
        "latency_ms_p99": float(np.quantile(lat, 0.99)) if lat.size else float("nan"),
        "rss_mib": rss, "window_s": t1 - t0, "samples": int(lat.size),
        "load_1min": load, "clean_exits": sum(c == 0 for c in codes),
    }


def main(sizes: list[int], rate: float, window: float, warmup: float) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            rows.append(run_size(n, rate, window, warmup, Path(tmp)))
            print(f"  N = {n}: done", flush=True)
    print(f"{'N':>4} {'Hz':>5} {'cores':>6} {'delivered':>10} {'late':>7} {'lat p50 ms':>11} "
          f"{'lat p99 ms':>11} {'RSS MiB':>8} {'load':>5}")
    for r in rows:
        print(f"{r['n']:>4} {r['rate_hz']:>5g} {r['cpu_cores']:>6.2f} {r['delivered']:>10.4f} "
              f"{r['late_ticks']:>7.4f} {r['latency_ms_p50']:>11.2f} {r['latency_ms_p99']:>11.2f} "
              f"{r['rss_mib']:>8.1f} {r['load_1min']:>5.1f}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(rows, indent=1) + "\n")
    print(f"wrote {RESULTS.relative_to(ROOT)}")
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 30, 50, 100])
    ap.add_argument("--rate", type=float, default=20.0, help="agent tick rate in Hz")
    ap.add_argument("--window", type=float, default=10.0, help="measurement window in s")
    ap.add_argument("--warmup", type=float, default=3.0, help="s after all agents report")
    args = ap.parse_args()
    main(args.sizes, args.rate, args.window, args.warmup)
