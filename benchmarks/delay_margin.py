"""The delay margin, predicted and measured over real processes.

For each formation and gain, real runs (`rigidswarm run`: router, designer and N agent
processes, async at RATE Hz, dt = 0.5) with a ``delay`` fault of d ticks (`hold_ms`, no
jitter) on every link from t = 0; bisection on d finds the largest d under which the swarm
still converges. A run counts as stable when it converged, or when its error still fell at the
end (``decay_rate_at_end`` > 0) and the monitor did not flag it ``unstable``; bisection assumes
stability is monotone in d; a delay is stable when `REPEATS` runs all are. A run in which
the agents held fewer than half their frames (``held_fraction``, from their reports: the fault
message was missed) is run again. Beside it, the predictions of `model.delay`:

- ``kuruklis``: the margin of x(k+1) = x(k) − hλ x(k − d) over the design's modes (the whole
  term late, own state included), what `rigidswarm design`/`simulate` and the run print;
- ``neighbours``: the exact margin of the agents' law (own state current, neighbours late),
  `neighbour_delay_margin`, up to MAX_D.

The injected delay comes on top of the loop's own (a frame published in the same grid instant
as the neighbour's poll is read then or a tick later). A delay near the edge can fall either
way from one run to the next (a d = 16 run of prism at g·dt = 1 converged once with
whole-period holds, a d = 4 one with these, where the agents' law predicts growth beyond 2):
hence the repeats. The likely cause: undelayed, prism at g·dt = 1 converges in one tick, so a
run whose agents flew a few ticks before the fault reached them starts its growth at
round-off, which a 400-tick run may not show.
Prints a table, writes benchmarks/results/delay_margin.json.

    nice -n 10 .venv/bin/python benchmarks/delay_margin.py [--max-d 16] [--formations prism]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
RATE = 50.0
DT = 0.5
# with their files' leaders (xiao-6: 0, 1, 2); polygon-10 and xiao-6 tolerate more than MAX_D by
# the agents' law at both gains, the last three a finite delay within it
FORMATIONS = ("polygon-10", "xiao-6", "prism", "polygon:8", "octahedron")
GAINS = (1.0, 2.0)
RETRIES = 2  # runs again when fewer than half the frames were held (the fault was missed)
REPEATS = 2  # runs per delay: a delay is stable only if every one is (one prism run at g·dt = 1
# converged at d = 4, which the next two runs and the agents' law both put beyond the margin, 2)
MAX_D = 16  # ticks: the largest injected delay tried (320 ms at 50 Hz)
BASE = """
name = "{name}"
swarm = "{name}"
[formation]
shape = "{formation}"
[design]
stale_after = 0.5
[run]
mode = "async"
rate = {rate}
dt = {dt}
gain = {gain}
duration = {duration}
seed = 3
spread = 0.5
"""


def hold_ms(d: int) -> float:
    """The hold that delays a frame by d ticks: (d − ½) periods. A frame is held from the poll
    that drained it, and released at the first poll after its release time; a hold of whole
    periods would end on a poll and flip between d and d + 1 ticks with the clocks' jitter."""
    return 1e3 * (d - 0.5) / RATE


def run_case(tmp: Path, name: str, formation: str, gain: float, d: int, duration: float) -> dict:
    """One `rigidswarm run` with a delay of d ticks on every link; its summary.json."""
    sc = tmp / f"{name}.toml"
    faults = f"[[faults]]\nt = 0\ndelay = {{ms = {hold_ms(d):g}}}\n" if d > 0 else ""
    sc.write_text(BASE.format(name=name, formation=formation, rate=RATE, dt=DT, gain=gain,
                              duration=duration) + faults)
    out = tmp / name
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(sc),
                           "--out", str(out), "--no-progress"], cwd=ROOT, capture_output=True,
                          text=True, timeout=900)
    path = out / "summary.json"
    if not path.exists():
        raise RuntimeError(f"{name}: no summary (exit {proc.returncode}): {proc.stderr[-800:]}")
    summary = json.loads(path.read_text())
    summary["bench_wall_s"] = time.monotonic() - t0
    reports = [json.loads(f.read_text()) for f in sorted((out / "agents").glob("agent-*.json"))]
    received = sum(sum(r["received"].values()) for r in reports)
    summary["held_fraction"] = sum(sum(r.get("delayed", {}).values()) for r in reports) / \
        max(received, 1)
    return summary


def stable(summary: dict) -> bool:
    """Converged, or still falling at the end and not flagged unstable."""
    if summary.get("unstable"):
        return False
    return bool(summary["converged"]) or (summary.get("decay_rate_at_end") or 0.0) > 0.0


def predictions(formation: str, gain: float) -> dict:
    """`model.delay`'s margins for the design the designer service publishes (`designer.api`
    with the scenario's default parameters; the runs print its h·λ_max, ``run_h_lambda_max``)."""
    from rigidswarm.designer.api import design as designed
    from rigidswarm.model.delay import delay_margin, neighbour_delay_margin
    from rigidswarm.model.formations import load_formation

    form = load_formation(formation)
    design = designed(form)
    k = delay_margin(design.omega, form.dim, gain, DT, form.leaders, RATE)
    return {"leaders": list(form.leaders), "n": form.n, "h_lambda_max": k.h_lambda_max,
            "kuruklis_steps": k.steps,
            "neighbours_steps": neighbour_delay_margin(design.omega, form.dim, gain, DT,
                                                       form.leaders, max_steps=40)}


def measure(tmp: Path, formation: str, gain: float, max_d: int, duration: float) -> dict:
    """Bisection on the injected delay d in [0, max_d]: the largest stable d (max_d when even
    that is stable: the margin is at least max_d; −1 when d = 0 is not)."""
    runs: dict[int, dict] = {}
    tag = "".join(c if c.isalnum() else "_" for c in formation)  # a plain swarm name

    def one_run(d: int, repeat: int) -> tuple[dict, int]:
        for attempt in range(RETRIES + 1):  # a run whose agents missed the fault is not one
            s = run_case(tmp, f"dm-{tag}-{gain:g}-{d}-{repeat}-{attempt}", formation,
                         gain, d, duration)
            if d == 0 or s["held_fraction"] > 0.5:
                break
        return s, attempt + 1

    def probe(d: int) -> bool:
        for repeat in range(REPEATS):  # stops at the first unstable run
            s, attempts = one_run(d, repeat)
            if not stable(s):
                break
        runs[d] = {"d": d, "stable": stable(s), "runs": repeat + 1, "converged": s["converged"],
                   "unstable": s.get("unstable"), "final_error": s["final_tracking_error"],
                   "decay_rate_at_end": s.get("decay_rate_at_end"), "wall_s": s["bench_wall_s"],
                   "run_h_lambda_max": (s.get("delay_margin") or {}).get("h_lambda_max"),
                   "held_fraction": s["held_fraction"], "attempts": attempts}
        print(f"  {formation} g={gain:g} d={d}: {'stable' if runs[d]['stable'] else 'UNSTABLE'}"
              f" in run {repeat + 1} (final {s['final_tracking_error']}, "
              f"{s['bench_wall_s']:.0f} s)", flush=True)
        return runs[d]["stable"]

    if probe(max_d):
        measured = max_d
    elif not probe(0):
        measured = -1
    else:
        lo, hi = 0, max_d
        while hi - lo > 1:
            mid = (lo + hi) // 2
            lo, hi = (mid, hi) if probe(mid) else (lo, mid)
        measured = lo
    return {"measured_steps": measured, "at_least": measured == max_d,
            "runs": [runs[d] for d in sorted(runs)]}


def main(max_d: int, duration: float, predict_only: bool = False,
         formations: tuple[str, ...] = FORMATIONS) -> dict:
    """Measure every case of ``formations`` (the JSON's rows of other formations are kept) or,
    ``predict_only``, keep the measured rows and compute the predictions again; write the JSON,
    print the table."""
    path = RESULTS / "delay_margin.json"
    kept = json.loads(path.read_text())["rows"] if path.exists() else []
    if predict_only:
        rows = [{**r, **predictions(r["formation"], r["gain"])} for r in kept]
    else:
        rows = [r for r in kept if r["formation"] not in formations]
        with tempfile.TemporaryDirectory(prefix="delay-margin-") as tmpdir:
            for formation in formations:
                for gain in GAINS:
                    rows.append({"formation": formation, "gain": gain, "dt": DT, "rate": RATE,
                                 **predictions(formation, gain),
                                 **measure(Path(tmpdir), formation, gain, max_d, duration)})
        rows.sort(key=lambda r: (FORMATIONS.index(r["formation"])
                                 if r["formation"] in FORMATIONS else len(FORMATIONS)))
    out = {"rate": RATE, "dt": DT, "max_d": max_d, "duration": duration, "rows": rows}
    RESULTS.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print(f"\n{'formation':<12}{'g·dt':>6}{'kuruklis':>10}{'neighbours':>12}{'measured':>10}")
    for r in rows:
        meas = f"{'≥' if r['at_least'] else ''}{r['measured_steps']}"
        print(f"{r['formation']:<12}{r['gain'] * DT:>6g}{r['kuruklis_steps']:>10}"
              f"{r['neighbours_steps']:>12}{meas:>10}")
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--max-d", type=int, default=MAX_D, help="largest injected delay, ticks")
    ap.add_argument("--duration", type=float, default=200.0, help="simulated s per run")
    ap.add_argument("--predict-only", action="store_true",
                    help="keep the measured rows of the JSON, compute the predictions again")
    ap.add_argument("--formations", nargs="+", default=list(FORMATIONS), metavar="SHAPE",
                    help="measure only these (the JSON keeps the other formations' rows)")
    args = ap.parse_args()
    main(args.max_d, args.duration, args.predict_only, tuple(args.formations))
