"""Event-triggered frames against every-tick frames, over real processes (issue 29 point 3).

For each N: the same scenario twice, one run after the other in this process (`rigidswarm
run`: router, designer, N agent processes): ``random:N:2`` (seed 1) with leaders 0 … K−1 (K = max(4,
N / 10): λ_min(Ω_ff) ≈ 0.05 at N = 20 and 100), async at 20 Hz, dt 0.5, from the target plus
0.1·N(0, I), 10 % loss on every link from t = 1, the leaders' maneuver (scale 1.2 and a shift)
over t = 150 … 190, a cut of the design's strongest link at t = 400 (re-designed), to t = 1200
(simulated s; 120 s of wall time: at N = 100 on 2 cores, under the load of 100 agents, the
leader-aware re-design took more than 30 s after the cut); once every tick, once with ``[run] events =
{threshold = 1e-5, heartbeat = 0.25}`` (`agent.outbox.EventTrigger`; ``--threshold``,
``--heartbeat`` change them). Reported side by side:

- frames sent (the agents' reports), and the fraction of every-tick's;
- time to converge (δ below the tolerance, 1e-3 of the formation's extent, and staying there)
  from the start, after the maneuver's end and after the cut, each from the scheduled time of
  its disturbance (so a monitor clock lagging behind quiet agents does not shorten it);
- the final tracking error against the tolerance; the epochs (the cut's re-design only);
- CPU per agent per second of flight, twice: in flight (from the first step on, the
  report's ``flight_cpu_s``) and for the whole process (rusage, start-up included), each
  beside the same figure of the floor: ``FLOOR_PROCS`` bare Zenoh processes (this file's
  ``--floor`` child: a session, a publisher putting a 40-byte frame every tick on the wall
  clock's grid, four subscriptions drained every tick, no control law) at the same rate on a
  router of their own, after the runs.

    nice -n 10 .venv/bin/python benchmarks/event_frames.py [--sizes 20 100] [--threshold X]
        [--heartbeat S]


Prints a table and writes benchmarks/results/event_frames.json. The machine is shared: the
1-minute load average is recorded with each row; CPU ratios compare rows of this process only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "benchmarks" / "results" / "event_frames.json"
RATE = 20.0
T_MANEUVER = (150.0, 190.0)
T_CUT = 400.0
DURATION = 1200.0
HEARTBEAT = 0.25  # s, the agents' default (--heartbeat)
THRESHOLD = 1e-5  # of the formation's extent
FLOOR_PROCS = 20
SCENARIO = """
name = "{name}"
[formation]
shape = "random:{n}:2:seed=1"
leaders = {leaders}
[design]
stale_after = 0.5
[run]
mode = "async"
rate = {rate}
dt = 0.5
gain = 1.0
duration = {duration}
seed = 1
spread = 0.1
{events}
[[maneuver.via]]
t = {m0}
[[maneuver.via]]
t = {m1}
A = [[1.2, 0], [0, 1.2]]
b = [0.5, 0]
[[faults]]
t = 1
loss = {{p = 0.1}}
[[faults]]
t = {t_cut}
cut = [{i}, {j}]
"""


def leaders(n: int) -> list[int]:
    return list(range(max(4, n // 10)))


def strongest_link(n: int) -> tuple[int, int]:
    """The most positively stressed link of the design the service makes (`designer.api`)."""
    from rigidswarm.designer.api import design
    from rigidswarm.model.formations import load_formation

    d = design(load_formation(f"random:{n}:2:seed=1", leaders(n)))
    (i, j), _ = max(zip(d.edges, d.weights, strict=True), key=lambda e: e[1])
    return int(i), int(j)


def converged_at(summary: dict, after: float, before: float) -> float | None:
    """The simulated time δ fell below the tolerance for good in the window [after, before)
    (the first event in it that converges: t + its time to converge), None if it did not."""
    for e in summary["after_events"]:
        if after - 1e-9 <= e["t"] < before and e["time_to_converge"] is not None:
            t = e["t"] + e["time_to_converge"]
            return t if t < before else None
    return None


def events_spec(threshold: float, heartbeat: float) -> str:
    return f"{{threshold = {threshold:g}, heartbeat = {heartbeat:g}}}"


def run_case(tmp: Path, n: int, events: str | None, link: tuple[int, int]) -> dict[str, Any]:
    name = f"ev{n}{'on' if events else 'off'}{os.getpid()}"
    sc = tmp / f"{name}.toml"
    sc.write_text(SCENARIO.format(name=name, n=n, leaders=leaders(n), rate=RATE, duration=DURATION,
                                  events=f"events = {events}" if events else "",
                                  m0=T_MANEUVER[0], m1=T_MANEUVER[1], t_cut=T_CUT,
                                  i=link[0], j=link[1]))
    out = tmp / name
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(sc),
                           "--out", str(out), "--no-progress"], cwd=ROOT, capture_output=True,
                          text=True, timeout=1800)
    wall = time.monotonic() - t0
    if not (out / "summary.json").exists():
        raise RuntimeError(f"{name}: no summary (exit {proc.returncode}): {proc.stderr[-800:]}")
    s = json.loads((out / "summary.json").read_text())
    reports = [json.loads(p.read_text()) for p in sorted((out / "agents").glob("agent-*.json"))]
    sent = sum(r["sent"] for r in reports)
    ticks = sum(r["ticks"] for r in reports)
    cpu = [r["cpu_s"] / r["elapsed_s"] for r in reports if r["elapsed_s"] > 0]
    flight = [r["flight_cpu_s"] / r["elapsed_s"] for r in reports
              if r["elapsed_s"] > 0 and r.get("flight_cpu_s") is not None]
    designer_log = (out / "logs" / "designer.log").read_text()
    start, man, cut = (converged_at(s, t0, t1) for t0, t1 in (
        (0.0, T_MANEUVER[0]), (T_MANEUVER[1], T_CUT), (T_CUT, math.inf)))
    return {
        "n": n, "events": events, "converged": s["converged"],
        "final_error": s["final_tracking_error"], "tolerance": s["tolerance"],
        "converge_from_start": start,
        "converge_after_maneuver": None if man is None else man - T_MANEUVER[1],
        "converge_after_cut": None if cut is None else cut - T_CUT,
        "epochs": len(s["epochs"]),
        "cut_removed": bool(len(s["epochs"]) > 1
                            and list(link) in s["epochs"][1]["removed_links"]),
        "stale_dead_links": designer_log.count("stale on both ends"),
        "frames_sent": sent, "ticks": ticks, "agents": len(reports),
        "late_ticks": sum(r["late_ticks"] for r in reports),
        "missed_terms": sum(sum(r["missed"].values()) for r in reports),
        "used_terms": sum(sum(r["used"].values()) for r in reports),
        "cpu_per_agent": sum(cpu) / len(cpu) if cpu else None,
        "flight_cpu_per_agent": sum(flight) / len(flight) if flight else None,
        "elapsed_s": max((r["elapsed_s"] for r in reports), default=None),
        "wall_s": wall, "exit": proc.returncode, "load": os.getloadavg()[0],
    }


def floor_child(endpoint: str, i: int, count: int, seconds: float, rate: float) -> None:
    """A bare Zenoh process: put a frame every tick, drain four neighbours' subscriptions."""
    import zenoh

    from rigidswarm.wire.session import ZenohOptions, open_session

    with open_session(ZenohOptions(connect=(endpoint,)), wait_s=30.0) as s:
        pub = s.declare_publisher(f"rs/floor/pos/{i}")
        subs = [s.declare_subscriber(f"rs/floor/pos/{(i + d) % count}",
                                     zenoh.handlers.RingChannel(64)) for d in (-2, -1, 1, 2)]
        period, payload = 1.0 / rate, bytes(40)
        t0, cpu0 = time.monotonic(), time.process_time()
        tick = t0 + (-time.time()) % period
        while (now := time.monotonic()) < t0 + seconds:
            for sub in subs:
                while sub.try_recv() is not None:
                    pass
            pub.put(payload)
            tick += period
            if tick > now:
                time.sleep(tick - now)
        elapsed = time.monotonic() - t0
        flight = time.process_time() - cpu0
    ru = resource.getrusage(resource.RUSAGE_SELF)
    print(json.dumps({"cpu_per_s": (ru.ru_utime + ru.ru_stime) / elapsed,
                      "flight_cpu_per_s": flight / elapsed}))


def floor(seconds: float) -> dict[str, Any]:
    """``FLOOR_PROCS`` floor children at `RATE` on a router of their own: CPU per process."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen([sys.executable, "-m", "rigidswarm.wire.router", "--listen",
                               endpoint], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and "router ready" not in router.stdout.readline():
            pass
        kids = [subprocess.Popen([sys.executable, __file__, "--floor", endpoint, str(i),
                                  str(FLOOR_PROCS), str(seconds)], cwd=ROOT,
                                 stdout=subprocess.PIPE, text=True)
                for i in range(FLOOR_PROCS)]
        done = []
        for k in kids:
            out, _ = k.communicate(timeout=seconds + 120)
            done.append(json.loads(out.strip().splitlines()[-1]))
    finally:
        router.terminate()
        router.wait(timeout=10)
    return {"procs": FLOOR_PROCS, "seconds": seconds, "rate": RATE,
            "cpu_per_proc": sum(d["cpu_per_s"] for d in done) / len(done),
            "flight_cpu_per_proc": sum(d["flight_cpu_per_s"] for d in done) / len(done),
            "load": os.getloadavg()[0]}


def table(rows: list[dict[str, Any]], fl: dict[str, Any]) -> None:
    def f(x: Any, spec: str = ".1f") -> str:
        return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)

    print(f"{'N':>4} {'frames':>7} {'sent':>8} {'x every':>7} {'conv s':>6} {'man s':>6} "
          f"{'cut s':>6} {'final δ':>8} {'ok':>3} {'epochs':>6} {'flight':>7} {'x floor':>7}"
          f" {'process':>7} {'x floor':>7} {'load':>5}")
    for r in rows:
        base = next(b for b in rows if b["n"] == r["n"] and b["events"] is None)
        cpu, fly = r["cpu_per_agent"], r.get("flight_cpu_per_agent")
        print(f"{r['n']:>4} {'events' if r['events'] else 'every':>7} {r['frames_sent']:>8} "
              f"{r['frames_sent'] / base['frames_sent']:>7.3f} {f(r['converge_from_start']):>6} "
              f"{f(r['converge_after_maneuver']):>6} {f(r['converge_after_cut']):>6} "
              f"{f(r['final_error'], '.1e'):>8} {'yes' if r['converged'] else 'no':>3} "
              f"{r['epochs']:>6} {f(fly, '.4f'):>7} "
              f"{f(None if fly is None else fly / fl['flight_cpu_per_proc'], '.2f'):>7} "
              f"{f(cpu, '.4f'):>7} "
              f"{f(None if cpu is None else cpu / fl['cpu_per_proc'], '.2f'):>7} "
              f"{r['load']:>5.1f}")
    print(f"floor: {fl['procs']} bare Zenoh processes at {fl['rate']:g} Hz: "
          f"{fl['flight_cpu_per_proc']:.4f} CPU s per s each in flight, "
          f"{fl['cpu_per_proc']:.4f} for the whole process")


def main(sizes: list[int], threshold: float = THRESHOLD,
         heartbeat: float = HEARTBEAT) -> dict[str, Any]:
    rows, spec = [], events_spec(threshold, heartbeat)
    with tempfile.TemporaryDirectory(prefix="event-frames-") as tmp:
        for n in sizes:
            link = strongest_link(n)
            for events in (None, spec):
                rows.append(run_case(Path(tmp), n, events, link))
                print(json.dumps(rows[-1]), flush=True)
    fl = floor(DURATION / (0.5 * RATE))
    table(rows, fl)
    result = {"rate": RATE, "events": spec, "duration": DURATION, "maneuver": T_MANEUVER,
              "cut_at": T_CUT, "rows": rows, "floor": fl}
    RESULTS.write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--floor":
        floor_child(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5]), RATE)
        sys.exit(0)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 100])
    ap.add_argument("--threshold", type=float, default=THRESHOLD, metavar="X",
                    help=f"the event runs' threshold (default {THRESHOLD:g})")
    ap.add_argument("--heartbeat", type=float, default=HEARTBEAT, metavar="S",
                    help=f"the event runs' heartbeat (default {HEARTBEAT:g} s)")
    args = ap.parse_args()
    main(args.sizes, args.threshold, args.heartbeat)
