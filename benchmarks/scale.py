"""Designs at drone-show scale (issue 30): the multicluster design to N = 10,000 (2-D) and
N = 5,000 (3-D), the design before it beside it, leaders chosen at any size, a flight of
10,000 agents. Run through ``benchmarks/designer_scaling.py --scale`` (each design in its own
child process: its wall and CPU time, the CPU of its forked workers included, and its peak
memory), or ``--flight`` for the CLI end to end.

For each formation ``random:N:D:seed=1``:

- ``now``: `design_multicluster` as it is (each cluster's P1 then `SPARSIFY` reweighted-L1 rounds
  on its own links, the hierarchy's scalars re-chosen, `designer.cluster_scales`), and
  ``before``: the same cover with plain P1 per cluster and equal scalars (``sparsify=0,
  rescale=False``, the design of docs/scale.md before this issue), both certified by the sparse
  certificate (`model.sparse_stress`: PSD, rank N − D − 1, equilibrium residual, the bound δ on
  ‖Ω − Ω''‖) — no dense N × N anywhere;
- links against the floor D N − D(D+1)/2 + 1 (`model.stress.link_floor`) and λ_{D+2}/λ_max;
- on ``now``: ``auto:(D+1)`` leaders (`designer.leaders.select_for_design`, the sparse search
  from N = 300) against the best of `RANDOM_SETS` random leader sets on the same Ω (each
  λ_min(Ω_ff) by a sparse factorisation);
- the growth of the cost, fitted as CPU time ∝ N^k over the sizes of a row set.

The machine is shared: the 1-minute load average is recorded before and after every child.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

SIZES = {2: (1000, 2000, 5000, 10000), 3: (1000, 2000, 5000)}
RANDOM_SETS = 300
METHODS = ("scale_now", "scale_before")
FLIGHT_SPEC = "random:10000:2:seed=1"
FLIGHT_CUT = 20
# 1 % of the drones lead: three leaders hold 10,000 followers at λ_min(Ω_ff) 5.4e-5, which no
# flight of a few thousand steps converges at; dt 1 is g·dt·λ_max = 1 (stable below 2)
FLIGHT_LEADERS = "auto:100"
# λ_min(Ω_ff) 4-5e-4 at g·dt = 1: the followers' time constant is ~2,000-2,400 steps, so the quarter
# turn flies early (t = 1000-5000) and the cut (at half the run) has 15,000 steps to heal in
FLIGHT_STEPS, FLIGHT_DT = 30000, 1.0
FLIGHT_MANEUVER_START, FLIGHT_MANEUVER_S = 1000, 4000


def load_1min() -> float:
    return float(Path("/proc/loadavg").read_text().split()[0])


def child(method: str, spec: str, out: Path) -> None:
    """One design of ``spec`` (``scale_now`` or ``scale_before``), its sparse certificate and,
    for ``now``, the leader selection beside random sets; JSON to ``out``."""
    from rigidswarm.designer.cluster import design_multicluster
    from rigidswarm.model.formations import load_formation
    from rigidswarm.model.stress import link_floor

    formation = load_formation(spec)
    t0, c0 = time.perf_counter(), time.process_time()
    kwargs = {} if method == "scale_now" else {"sparsify": 0, "rescale": False}
    design = design_multicluster(formation, **kwargs)
    solve = time.perf_counter() - t0
    t1 = time.perf_counter()
    verdict = design.check()
    m = verdict.metrics
    floor = link_floor(formation.n, formation.dim)
    row = {"status": "valid" if verdict.valid else f"INVALID: {verdict.explain()}",
           "solve_s": solve, "main_cpu_s": time.process_time() - c0,
           "check_s": time.perf_counter() - t1, "spectrum": m.spectrum,
           "n_edges": m.n_edges, "links_per_agent": m.n_edges / m.n_agents, "floor": floor,
           "x_floor": m.n_edges / floor, "convergence_ratio": m.convergence_ratio,
           "rank": m.rank, "expected_rank": m.expected_rank, "null_residual": m.null_residual,
           "lambda_min": m.lambda_min, "clusters": len(design.extra["clusters"]),
           "rescale": design.extra.get("rescale")}
    if method == "scale_now":
        row["leaders"] = leader_row(design)
    out.write_text(json.dumps(row))


def leader_row(design: Any) -> dict[str, Any]:
    """``auto:(D+1)`` on the design (wall and CPU) beside `RANDOM_SETS` random sets."""
    from rigidswarm.designer.leaders import select_for_design
    from rigidswarm.model.stress import follower_lambda_min

    k = design.formation.dim + 1
    load = load_1min()
    t0, c0 = time.perf_counter(), time.process_time()
    _, choice = select_for_design(design, k)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    omega = design.sparse_omega
    rng = np.random.default_rng(1)
    rates = [follower_lambda_min(omega, rng.choice(design.formation.n, size=k, replace=False))
             for _ in range(RANDOM_SETS)]
    return {"k": k, "leaders": list(choice.leaders), "rate": choice.rate,
            "evaluations": choice.evaluations, "select_s": wall, "select_cpu_s": cpu,
            "load_1min": load, "random_best": float(max(rates)),
            "random_median": float(np.median(rates)), "gain_vs_random": choice.rate / max(rates)}


def fit_growth(sizes: list[int], costs: list[float]) -> float | None:
    """k of cost ∝ N^k (least squares in log-log), None below three sizes."""
    pts = [(n, c) for n, c in zip(sizes, costs, strict=True) if c and c > 0]
    if len(pts) < 3:
        return None
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


def rows(run_child: Callable[[str, str, float, int], dict], timeout: float,
         max_n: int) -> dict[str, Any]:
    """Every size of `SIZES` up to ``max_n``, both methods (children), and the fitted growth."""
    out: dict[str, Any] = {"rows": [], "growth": {}}
    print(HEADER, flush=True)
    for dim, sizes in SIZES.items():
        for n in (n for n in sizes if n <= max_n):
            spec = f"random:{n}:{dim}:seed=1"
            row = {"formation": spec, "n": n, "dim": dim}
            for method in METHODS:
                print(f"{spec}: {method} ...", file=sys.stderr, flush=True)
                load = load_1min()
                row[method] = {**run_child(method, spec, timeout, 1), "load_1min": load,
                               "load_1min_after": load_1min()}
            out["rows"].append(row)
            print_row(row)
        for method in METHODS:
            done = [r for r in out["rows"] if r["dim"] == dim and "solve_s" in r[method]]
            ns = [r["n"] for r in done]
            out["growth"][f"{dim}d_{method}"] = {
                "cpu_exponent": fit_growth(ns, [r[method]["cpu_s"] for r in done]),
                "wall_exponent": fit_growth(ns, [r[method]["wall_s"] for r in done]),
                "sizes": ns}
    for key, g in out["growth"].items():
        if g["cpu_exponent"] is not None:
            print(f"growth {key}: CPU time ~ N^{g['cpu_exponent']:.2f}, wall ~ "
                  f"N^{g['wall_exponent']:.2f} (N = {g['sizes']})", flush=True)
    return out


HEADER = (f"{'formation':>22} {'method':>7} {'wall s':>7} {'cpu s':>7} {'MiB':>5} {'links/N':>7} "
          f"{'x floor':>7} {'l_D+2/l_max':>11} {'check':>6} {'cert s':>6} {'load':>9} | "
          f"{'auto:K s':>8} {'cpu':>5} {'l_min(ff)':>9} {'best of 300':>11} {'gain':>6}")


def print_row(row: dict[str, Any]) -> None:
    for method in METHODS:
        r = row[method]
        if "solve_s" not in r:
            print(f"{row['formation']:>22} {method[6:]:>7} {r.get('status')}", flush=True)
            continue
        lead = r.get("leaders")
        tail = (f"{lead['select_s']:>8.1f} {lead['select_cpu_s']:>5.1f} {lead['rate']:>9.2e} "
                f"{lead['random_best']:>11.2e} {lead['gain_vs_random']:>5.1f}x" if lead else "")
        ok = "valid" if r["status"] == "valid" else "FAIL"
        print(f"{row['formation']:>22} {method[6:]:>7} {r['wall_s']:>7.1f} {r['cpu_s']:>7.1f} "
              f"{r['peak_mib']:>5.0f} {r['links_per_agent']:>7.3f} {r['x_floor']:>7.3f} "
              f"{r['convergence_ratio']:>11.3e} {ok:>6} {r['check_s']:>6.2f} "
              f"{r['load_1min']:>4.1f}-{r['load_1min_after']:<4.1f} | {tail}", flush=True)


def flight(root: Path) -> dict[str, Any]:
    """``rigidswarm design FLIGHT_SPEC --leaders FLIGHT_LEADERS --out`` then ``rigidswarm
    simulate --maneuver rotate --maneuver-start .. --maneuver-duration .. --steps FLIGHT_STEPS
    --dt FLIGHT_DT --cut FLIGHT_CUT --record``,
    as a user runs them: wall times, the lines the CLI prints, the recording's size and frames."""
    result: dict[str, Any] = {"formation": FLIGHT_SPEC, "cut": FLIGHT_CUT,
                              "leaders": FLIGHT_LEADERS, "steps": FLIGHT_STEPS, "dt": FLIGHT_DT,
                              "maneuver": ["rotate", FLIGHT_MANEUVER_START, FLIGHT_MANEUVER_S]}
    with tempfile.TemporaryDirectory() as tmp:
        design, rrd = Path(tmp) / "design.json", Path(tmp) / "flight.rrd"
        for name, argv in (("design", ["design", FLIGHT_SPEC, "--leaders", FLIGHT_LEADERS,
                                       "--out", str(design)]),
                           ("simulate", ["simulate", str(design), "--maneuver", "rotate",
                                         "--maneuver-start", str(FLIGHT_MANEUVER_START),
                                         "--maneuver-duration", str(FLIGHT_MANEUVER_S),
                                         "--steps", str(FLIGHT_STEPS), "--dt", f"{FLIGHT_DT:g}",
                                         "--cut", str(FLIGHT_CUT), "--record", str(rrd)])):
            load = load_1min()
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", *argv],
                                  cwd=root, capture_output=True, text=True, timeout=3600)
            result[name] = {"wall_s": time.perf_counter() - t0, "exit": proc.returncode,
                            "load_1min": load, "load_1min_after": load_1min(),
                            "healed": "healed by the local re-design" in proc.stdout,
                            "stdout": proc.stdout.splitlines()[-14:],
                            "stderr": proc.stderr.splitlines()[-3:]}
            print(f"{name}: {result[name]['wall_s']:.1f} s wall, exit {proc.returncode}, load "
                  f"{load:.1f}-{result[name]['load_1min_after']:.1f}", flush=True)
            print("\n".join(f"    {line}" for line in result[name]["stdout"]), flush=True)
        if rrd.exists():
            from rigidswarm.orchestrator.recorder import rrd_contents

            rows = rrd_contents(rrd).rows
            result["recording"] = {"bytes": rrd.stat().st_size,
                                   "frames": rows.get("/swarm/agents", 0)}
            print(f"recording: {rrd.stat().st_size / 2**20:.1f} MiB, "
                  f"{result['recording']['frames']} frames", flush=True)
    result["healed"] = result["simulate"]["healed"]
    step = next((line for line in result["simulate"]["stdout"] if line.startswith("flight")), "")
    result["ms_per_step"] = float(step.split(" ms per step")[0].rsplit(" ", 1)[-1]) \
        if "ms per step" in step else None
    return result
