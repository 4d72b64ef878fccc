"""How many agent processes fit on this machine, and what one agent costs: N agents at a rate.

For each N: a real router process (``python -m rigidswarm.wire.router``) and N real agent
processes (``python -m rigidswarm.agent --mode async``) on a random generic 2-D formation with
the Yang et al. banded stress (no solver needed; max degree 6, so each agent listens to up to 6
neighbours), each started with ``--initial`` as `rigidswarm run` starts them. After all agents
report and a warm-up, a window of ``--window`` seconds gives

- ``cores_per_agent``: CPU seconds of the agents (/proc/<pid>/stat) per wall second, over N
  (``router_cores``: the router's own);
- ``delivered``: accepted / expected neighbour samples over the window (the agents' own
  ``health/<i>`` link counters: expected = the neighbour's sequence-number span);
- ``late_ticks``: fraction of control ticks that overran their period (health counters);
- ``latency_ms_p50/p99``: one-way publication → delivery latency of ``pos/<i>`` samples of up to
  ``LATENCY_AGENTS`` agents, stamped on arrival by a process of its own that does nothing else
  (``benchmarks/latency_probe.py``; sender's ``time.time()`` in the frame);
- ``to_router_ms_p50/p99`` and ``from_router_ms_p50/p99``: that latency split where the router
  stamped the sample (a Zenoh router stamps by default, ``timestamping``): the sender's ``put``
  to the router's routing (the sender's Zenoh thread, the router's receive), then the routing
  to this process's callback;
- ``rss_mib`` / ``hwm_mib``: mean resident memory per agent (VmRSS) and the largest peak
  (VmHWM) of any agent.

The reference row: the agent of ``--reference-rev`` (default: the commit before the light
agents, whose agent polled one RingChannel per neighbour with numpy arrays per tick) at
``--reference-n`` agents, run *at the same time* as the same number of current agents, each
swarm with its own router, so both see the same machine load; ``cores_ratio`` = current /
reference. The machine is shared: the 1-minute load average before and after each row is
recorded (``load_1min``, ``load_1min_after``).

    .venv/bin/python benchmarks/swarm_scaling.py                      # reference + 50..200
    .venv/bin/python benchmarks/swarm_scaling.py --sizes 200 --no-reference   # the N=200 row
    .venv/bin/python benchmarks/swarm_scaling.py --agent-args=--own-phase      # ticks unaligned

Every process it starts is stopped on exit, Ctrl-C or SIGTERM (and the agents and routers get
SIGKILL from the kernel if this process is killed: ``RIGIDSWARM_PARENT_PID``).
Prints a table and writes benchmarks/results/swarm_scaling.json (a list of rows).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rigidswarm.orchestrator.launch import free_port

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "benchmarks" / "results" / "swarm_scaling.json"
CLK_TCK = os.sysconf("SC_CLK_TCK")
REFERENCE_REV = "ce6e348"  # main before the light agents (agent/process.py of issue 14, point 3)
LATENCY_AGENTS = 20  # agents whose frames this process timestamps (each costs a callback)
PACKAGES = ("wire", "model", "agent", "designer", "orchestrator")


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime + stime


def status_mib(pid: int, key: str) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def write_design(n: int, path: Path) -> list[list[float]]:
    """The benchmark design for N agents; returns the formation's positions."""
    from rigidswarm.designer.baselines.yang import yang_design
    from rigidswarm.model.formations import load_formation

    design = yang_design(load_formation(f"random:{n}:2:seed=1"))
    if not design.check().valid:
        raise RuntimeError(f"the benchmark design for N = {n} is invalid: {design.check()}")
    path.write_text(design.to_json())
    return design.formation.positions.tolist()


def reference_tree(rev: str, tmp: Path) -> Path:
    """An importable copy of the repository at ``rev`` (for PYTHONPATH): ``git archive`` into
    tmp, with the layer folders linked under ``rigidswarm/`` as the installed layout has them."""
    src, pkg = tmp / "ref-src", tmp / "ref-pkg"
    src.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True,
                             check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(src)], input=archive, check=True)
    shutil.copytree(src / "rigidswarm", pkg / "rigidswarm")
    for d in PACKAGES:
        (pkg / "rigidswarm" / d).symlink_to(src / d)
    return pkg


class Swarm:
    """A router and N agent processes; `stop` ends them all (idempotent)."""

    def __init__(self, n: int, label: str, logs: Path) -> None:
        self.n, self.label = n, label
        self.swarm = f"scale{label}{n}"
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.log = open(logs / f"{self.swarm}.log", "wb")  # noqa: SIM115 - closed in stop()
        self.router: subprocess.Popen | None = None
        self.agents: list[subprocess.Popen] = []

    def start(self, rate: float, design: Path, positions: list[list[float]],
              source: Path | None = None, extra: tuple[str, ...] = ()) -> None:
        """The router, then the agents (``source``: an importable tree of another revision)."""
        from rigidswarm.wire.supervise import ENV_PARENT_PID

        env = {**os.environ, "PYTHONUNBUFFERED": "1", ENV_PARENT_PID: str(os.getpid())}
        cwd = ROOT
        if source is not None:  # the reference agent: its own tree first on the path
            env["PYTHONPATH"] = str(source)
            cwd = source
        self.router = subprocess.Popen(
            [sys.executable, "-m", "rigidswarm.wire.router", "--listen", self.endpoint],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=self.log, env={**env, "PYTHONPATH": ""})
        line = self.router.stdout.readline().decode()
        if "router ready" not in line:
            raise RuntimeError(f"the router did not start: {line!r}")
        rng = random.Random(self.n)
        for i in range(self.n):
            z0 = ",".join(f"{v + rng.gauss(0.0, 0.5):.6f}" for v in positions[i])
            self.agents.append(subprocess.Popen(
                [sys.executable, "-m", "rigidswarm.agent", "--swarm", self.swarm, "--id", str(i),
                 "--connect", self.endpoint, "--weights", str(design), "--mode", "async",
                 "--rate", str(rate), "--gain", "1", "--health-period", "1",
                 "--start-wait", "60", f"--initial={z0}", *extra],
                cwd=cwd, stdout=self.log, stderr=self.log, env=env))

    def stop(self, grace: float = 0.0) -> list[int | None]:
        """Wait up to ``grace`` s for the agents to exit (after a ctl stop), then SIGTERM,
        then SIGKILL; then the router."""
        codes: list[int | None] = []
        deadline = time.monotonic() + grace
        for a in self.agents:
            with contextlib.suppress(subprocess.TimeoutExpired):
                a.wait(max(0.0, deadline - time.monotonic()))
        for a in self.agents:
            if a.poll() is None:
                a.terminate()
        for a in self.agents:
            try:
                codes.append(a.wait(15))
            except subprocess.TimeoutExpired:
                a.kill()
                codes.append(a.wait())
        self.agents = []
        if self.router is not None and self.router.poll() is None:
            self.router.terminate()
            try:
                self.router.wait(10)
            except subprocess.TimeoutExpired:
                self.router.kill()
                self.router.wait()
        self.log.close()
        return codes


class Probe:
    """This process's view of one swarm: health reports; and a `latency_probe.py` process of
    its own that stamps the arrival of sampled agents' frames (in this process, the callbacks
    waited for the GIL whenever the thread decoding health reports was preempted holding it:
    20–40 % of the p99 at N = 200, docs/scale.md)."""

    def __init__(self, swarm: Swarm) -> None:
        import zenoh

        from rigidswarm.wire import keys
        from rigidswarm.wire.session import ZenohOptions, open_session
        from rigidswarm.wire.supervise import ENV_PARENT_PID

        self.swarm = swarm
        self.session = open_session(ZenohOptions(connect=(swarm.endpoint,)))
        self.health: dict[int, list[tuple[float, object]]] = {i: [] for i in range(swarm.n)}
        self.hsub = self.session.declare_subscriber(keys.health_all(swarm.swarm),
                                                    zenoh.handlers.FifoChannel(100000))
        step = max(1, swarm.n // LATENCY_AGENTS)
        ids = list(range(0, swarm.n, step))[:LATENCY_AGENTS]
        self.frames_file = Path(swarm.log.name).with_name(f"{swarm.swarm}-latency.json")
        self.latency = subprocess.Popen(
            [sys.executable, str(ROOT / "benchmarks" / "latency_probe.py"), "--connect",
             swarm.endpoint, "--swarm", swarm.swarm, "--ids", ",".join(map(str, ids)),
             "--out", str(self.frames_file)], cwd=ROOT, stdout=subprocess.PIPE,
            env={**os.environ, ENV_PARENT_PID: str(os.getpid())})
        line = self.latency.stdout.readline().decode()
        if "probe ready" not in line:
            self.close()  # the probe and our session, before the caller ever holds this Probe
            raise RuntimeError(f"the latency probe did not start: {line!r}")

    def frames(self, t0: float, t1: float) -> np.ndarray:
        """Stop the latency probe; its frames received in [t0, t1] (wall clock) as rows
        (arrival, sent, routed), routed NaN where the router did not stamp."""
        self.latency.terminate()
        self.latency.wait(30)
        rows = [[a, s, float("nan") if r is None else r]
                for a, s, r in json.loads(self.frames_file.read_text()) if t0 <= a <= t1]
        return np.array(rows, dtype=float).reshape(-1, 3)

    def drain(self) -> None:
        from rigidswarm.wire.messages import Health

        while (smp := self.hsub.try_recv()) is not None:
            h = Health.decode(smp.payload.to_bytes())
            self.health[h.id].append((time.monotonic(), h))

    def all_reported(self) -> bool:
        return all(self.health.values())

    def stop_swarm(self) -> None:
        from rigidswarm.wire import keys
        from rigidswarm.wire.messages import Control

        self.session.put(keys.ctl(self.swarm.swarm), Control("stop").encode())

    def close(self) -> None:
        if self.latency.poll() is None:
            self.latency.kill()
            self.latency.wait()
        self.session.close()

    def delivery(self, t0: float, t1: float) -> tuple[float, float]:
        """(delivered, late-tick fraction) over [t0, t1] from the health counters."""
        rec = acc = ticks = late = 0
        for snaps in self.health.values():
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
        return (acc / rec if rec else float("nan"), late / ticks if ticks else float("nan"))


def measure(swarms: list[Swarm], window: float, warmup: float) -> list[dict]:
    """Run ``swarms`` side by side: wait for every agent's report, warm up, measure."""
    probes = [Probe(s) for s in swarms]
    try:
        deadline = time.monotonic() + 120 + sum(s.n for s in swarms)
        while time.monotonic() < deadline and not all(p.all_reported() for p in probes):
            for p in probes:
                p.drain()
            time.sleep(0.1)
        for p in probes:
            if not p.all_reported():
                raise RuntimeError(f"{p.swarm.label or 'current'} N = {p.swarm.n}: only "
                                   f"{sum(map(bool, p.health.values()))} agents reported")
        end_warm = time.monotonic() + warmup
        while time.monotonic() < end_warm:
            for p in probes:
                p.drain()
            time.sleep(0.05)
        load = os.getloadavg()[0]
        pids = {s.label: [a.pid for a in s.agents] for s in swarms}
        t0, wall0 = time.monotonic(), time.time()
        c0 = {s.label: (sum(map(cpu_seconds, pids[s.label])), cpu_seconds(s.router.pid))
              for s in swarms}
        while time.monotonic() < t0 + window:
            for p in probes:
                p.drain()
            time.sleep(0.05)
        t1, wall1 = time.monotonic(), time.time()
        c1 = {s.label: (sum(map(cpu_seconds, pids[s.label])), cpu_seconds(s.router.pid))
              for s in swarms}
        rows = []
        for s, p in zip(swarms, probes, strict=True):
            delivered, late = p.delivery(t0, t1)
            arrival, sent, routed = p.frames(wall0, wall1).T
            lat = (arrival - sent) * 1e3
            stamped = np.isfinite(routed)
            legs = {"to_router": (routed - sent)[stamped] * 1e3,
                    "from_router": (arrival - routed)[stamped] * 1e3}
            split = {f"{leg}_ms_{name}": float(np.quantile(v, q)) for leg, v in legs.items()
                     for name, q in (("p50", 0.5), ("p99", 0.99))} if stamped.any() else {}
            rows.append({
                "agent": s.label or "current", "n": s.n,
                "cores_per_agent": (c1[s.label][0] - c0[s.label][0]) / (t1 - t0) / s.n,
                "agents_cores": (c1[s.label][0] - c0[s.label][0]) / (t1 - t0),
                "router_cores": (c1[s.label][1] - c0[s.label][1]) / (t1 - t0),
                "delivered": delivered, "late_ticks": late,
                "latency_ms_p50": float(np.median(lat)) if lat.size else float("nan"),
                "latency_ms_p99": float(np.quantile(lat, 0.99)) if lat.size else float("nan"),
                "rss_mib": float(np.mean([status_mib(pid, "VmRSS") for pid in pids[s.label]])),
                "hwm_mib": float(max(status_mib(pid, "VmHWM") for pid in pids[s.label])),
                "window_s": t1 - t0, "samples": int(lat.size), "load_1min": load,
                "load_1min_after": os.getloadavg()[0], **split,
            })
        for p in probes:
            p.stop_swarm()
        return rows
    finally:
        for p in probes:
            p.close()


def run_row(n: int, rate: float, window: float, warmup: float, tmp: Path,
            reference: Path | None = None, extra: tuple[str, ...] = ()) -> list[dict]:
    design = tmp / f"design-{n}.json"
    positions = write_design(n, design)
    swarms: list[Swarm] = []
    try:
        for label, source in ([("reference", reference)] if reference is not None else []) + [
                ("", None)]:
            swarms.append(Swarm(n, label, tmp))
            swarms[-1].start(rate, design, positions, source, () if source else extra)
        rows = measure(swarms, window, warmup)  # ends with a ctl stop to every swarm
    finally:
        codes = [s.stop(grace=30.0 if sys.exc_info()[0] is None else 0.0) for s in swarms]
    for r, c in zip(rows, codes, strict=True):
        r["rate_hz"], r["clean_exits"] = rate, sum(x == 0 for x in c)
        r["agent_args"] = list(extra) if r["agent"] == "current" else []
    if reference is not None:
        rows[1]["cores_ratio"] = rows[1]["cores_per_agent"] / rows[0]["cores_per_agent"]
    return rows


def main(sizes: list[int], rate: float, window: float, warmup: float,
         reference_rev: str | None, reference_n: int, extra: tuple[str, ...] = ()) -> list[dict]:
    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        if reference_rev is not None:
            ref = reference_tree(reference_rev, Path(tmp))
            rows += run_row(reference_n, rate, window, warmup, Path(tmp), ref, extra)
            print(f"  reference (agent of {reference_rev}) vs current, N = {reference_n} each, "
                  "side by side: done", flush=True)
        for n in sizes:
            rows += run_row(n, rate, window, warmup, Path(tmp), extra=extra)
            print(f"  N = {n}: done", flush=True)
    print(f"{'agent':>9} {'N':>4} {'Hz':>4} {'cores/agent':>11} {'router':>6} {'delivered':>9} "
          f"{'late':>6} {'p50 ms':>7} {'p99 ms':>7} {'RSS':>5} {'HWM':>5} {'load':>5}")
    for r in rows:
        print(f"{r['agent']:>9} {r['n']:>4} {r['rate_hz']:>4g} {r['cores_per_agent']:>11.5f} "
              f"{r['router_cores']:>6.2f} {r['delivered']:>9.4f} {r['late_ticks']:>6.3f} "
              f"{r['latency_ms_p50']:>7.2f} {r['latency_ms_p99']:>7.2f} {r['rss_mib']:>5.1f} "
              f"{r['hwm_mib']:>5.1f} {r['load_1min']:>5.1f}"
              + (f"  ratio {r['cores_ratio']:.2f}" if "cores_ratio" in r else "")
              + (f"  to/from router p99 {r['to_router_ms_p99']:.1f}/{r['from_router_ms_p99']:.1f}"
                 if "to_router_ms_p99" in r else ""))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(rows, indent=1) + "\n")
    print(f"wrote {RESULTS.relative_to(ROOT)}")
    return rows


def _interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt  # SIGTERM: leave through the same clean-up as Ctrl-C


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[50, 100, 150, 200])
    ap.add_argument("--rate", type=float, default=20.0, help="agent tick rate in Hz")
    ap.add_argument("--window", type=float, default=15.0, help="measurement window in s")
    ap.add_argument("--warmup", type=float, default=5.0, help="s after all agents report")
    ap.add_argument("--reference-rev", default=REFERENCE_REV,
                    help=f"git revision of the reference agent (default {REFERENCE_REV})")
    ap.add_argument("--reference-n", type=int, default=50,
                    help="agents in each swarm of the side-by-side reference row")
    ap.add_argument("--no-reference", action="store_true", help="skip the reference row")
    ap.add_argument("--agent-args", default="", metavar="ARGS",
                    help="extra arguments for the current agents, e.g. '--own-phase'")
    args = ap.parse_args()
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        main(args.sizes, args.rate, args.window, args.warmup,
             None if args.no_reference else args.reference_rev, args.reference_n,
             tuple(args.agent_args.split()))
    except KeyboardInterrupt:
        print("interrupted: every process stopped", file=sys.stderr)
        sys.exit(130)
