"""Leaders, first class: the followers' rate λ_min(Ω_ff) and the links of three designs.

For generic random formations (``random:N:D:seed=S``) of N = 20, 50, 100 agents in 2-D and 3-D,
with the formation's leaders taken as agents 0..D (D + 1 of them):

- ``p1``: the paper's P1 (``objective="formation"``), α = 1/‖ψ‖∞, β = 1, γ = 0.1;
- ``followers``: the leader-aware design for the same leaders (``objective="followers"``, the
  default γ_ff = 3 × P1's follower rate, settled lower where out of reach);
- ``fixed``: the leader-aware objective alone, its γ_ff given (``followers``' settled value, as
  ``--gamma-ff`` gives it): no P1 solve behind it;
- ``auto``: K = D + 1 leaders chosen by `select_leaders` on P1's Ω, then the leader-aware design
  for them (the first round of `choose_leaders`, reusing the P1 design).

Rates are λ_min(Ω_ff)/λ_max (every design is normalised to λ_max = 1). The selection is compared
with the best of 300 random leader sets on the same P1 Ω (a different random stream from the
one the selection starts from). Times are wall seconds in this process, each design's the least
of ``--repeats`` runs taken in turns; the machine is shared, so the 1-minute load average is
recorded with each row, and the designs' time ratio
(``time_ratio`` = followers / p1, same process, the P1 solve behind the default γ_ff included;
``fixed_time_ratio`` = fixed / p1) says more than either time; ``cpu_ratio`` is the same in CPU
seconds and ``work_ratio`` the load-free IPM work (Σ iterations × links³ over every master,
that P1 solve's included).

    .venv/bin/python benchmarks/leaders.py [--sizes 20,50,100] [--dims 2,3] [--seeds 1]
        [--spread 100:2,3] [--repeats 3] [--out benchmarks/results/leaders.json]

``--spread N:S,...`` adds those seeds at size N (the time ratios vary with the formation more
than with the load: the summary's ``by_size`` gives each size's median and max).

Prints a table and writes benchmarks/results/leaders.json (after every formation).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "benchmarks" / "results" / "leaders.json"
RANDOM_SETS = 300


def measure(n: int, dim: int, seed: int, repeats: int) -> dict:
    from rigidswarm.designer.leaders import choose_leaders, select_leaders
    from rigidswarm.designer.p1 import design_sparse_stress
    from rigidswarm.model.formations import load_formation
    from rigidswarm.model.stress import follower_lambda_min

    spec = f"random:{n}:{dim}:seed={seed}"
    form = load_formation(spec, list(range(dim + 1)))
    load = os.getloadavg()[0]

    def p1_design() -> Any:
        return design_sparse_stress(form, objective="formation")

    (p1, t_p1, c_p1), (ff, t_ff, c_ff) = timed_in_turns(
        [p1_design, lambda: design_sparse_stress(form, objective="followers")], repeats)
    # its own pair: each ratio is of two designs timed in the same turns, as many runs each
    (_, t_p1b, c_p1b), (fixed, t_fixed, c_fixed) = timed_in_turns(
        [p1_design, lambda: design_sparse_stress(form, objective="followers",
                                                 gamma_ff=ff.params["gamma_ff"])], repeats)
    t = time.perf_counter()
    choice = select_leaders(p1.omega, form.positions, dim + 1)
    t_sel = time.perf_counter() - t
    rng = np.random.default_rng(1000 + seed)
    best_random = max(follower_lambda_min(p1.omega, rng.choice(n, dim + 1, replace=False))
                      for _ in range(RANDOM_SETS))
    t = time.perf_counter()
    auto, auto_choice = choose_leaders(form, dim + 1, "followers", base=p1, rounds=1)
    t_auto = time.perf_counter() - t
    row = {
        "formation": spec, "n": n, "dim": dim, "leaders": list(form.leaders), "load": load,
        "repeats": repeats,
        "p1": {"links": p1.n_edges, "rate": p1.metrics.follower_lambda_min, "time_s": t_p1,
               "valid": p1.check().valid, "rounds": p1.solver.get("rounds"),
               "master_links": [r["links"] for r in p1.solver["round_log"]]},
        "followers": {"links": ff.n_edges, "rate": ff.metrics.follower_lambda_min,
                      "time_s": t_ff, "valid": ff.check().valid,
                      "gamma_ff": ff.params.get("gamma_ff"), "status": ff.solver["status"],
                      "rounds": ff.solver.get("rounds"),
                      "preceding_rounds": len(ff.solver.get("preceding_round_log", [])),
                      "master_links": [r["links"] for r in ff.solver["round_log"]],
                      "certificate": ff.solver.get("certificate")},
        "fixed": {"links": fixed.n_edges, "rate": fixed.metrics.follower_lambda_min,
                  "time_s": t_fixed, "cpu_s": c_fixed, "valid": fixed.check().valid,
                  "status": fixed.solver["status"], "rounds": fixed.solver.get("rounds")},
        "selection_on_p1": {"leaders": list(choice.leaders), "rate": choice.rate,
                            "best_of_random": best_random, "random_sets": RANDOM_SETS,
                            "evaluations": choice.evaluations, "time_s": t_sel},
        "auto": {"leaders": list(auto_choice.leaders), "links": auto.n_edges,
                 "rate": auto.metrics.follower_lambda_min, "time_s": t_auto,
                 "valid": auto.check().valid},
    }
    row["followers_gain"] = row["followers"]["rate"] / row["p1"]["rate"]
    row["time_ratio"] = t_ff / t_p1  # the leader-aware design (its P1 solve included) / P1
    row["cpu_ratio"] = c_ff / c_p1  # the same in CPU seconds (less sensitive to the load)
    row["fixed_time_ratio"] = t_fixed / t_p1b  # the objective alone (γ_ff given) / P1
    row["fixed_cpu_ratio"] = c_fixed / c_p1b
    # a load-free proxy of the IPM work: Σ over the master solves of iterations × links³ (the
    # m × m Cholesky), the leader-aware design's own P1 solve (and any failed try) included
    row["work_ratio"] = ipm_work(ff) / ipm_work(p1)
    row["auto_gain"] = row["auto"]["rate"] / row["p1"]["rate"]
    return row


def timed_in_turns(calls: Sequence[Callable[[], Any]], repeats: int
                   ) -> list[tuple[Any, float, float]]:
    """(result, wall s, CPU s) of each call, each the least of ``repeats`` runs taken in turns
    (first, second, ..., first, ...): on a shared machine one run's CPU time varied by ±30 %
    (P1 at random:100:2: 3.3–4.3 CPU s), the least of a few is the solve's own; the results
    are those of the first runs (the designs are deterministic)."""
    out: list[list[Any]] = [[None, math.inf, math.inf] for _ in calls]
    for _ in range(repeats):
        for slot, call in zip(out, calls, strict=True):
            t, c = time.perf_counter(), time.process_time()
            result = call()
            slot[1] = min(slot[1], time.perf_counter() - t)
            slot[2] = min(slot[2], time.process_time() - c)
            slot[0] = result if slot[0] is None else slot[0]
    return [(r, t, c) for r, t, c in out]


def ipm_work(design) -> float:
    """Σ iterations × links³ over the column-generation rounds of a fast-path design, with those
    of the solves before its answer's (``preceding_round_log``: the leader-aware design's P1)."""
    logs = design.solver["round_log"] + design.solver.get("preceding_round_log", [])
    return float(sum(r["iterations"] * r["links"] ** 3 for r in logs))


def summarise(rows: list[dict]) -> dict:
    if not rows:
        return {}
    return {
        "median_followers_gain": statistics.median(r["followers_gain"] for r in rows),
        "median_links_ratio": statistics.median(r["followers"]["links"] / r["p1"]["links"]
                                                for r in rows),
        "selection_at_least_best_random": all(
            r["selection_on_p1"]["rate"] >= r["selection_on_p1"]["best_of_random"] - 1e-12
            for r in rows),
        "median_auto_gain": statistics.median(r["auto_gain"] for r in rows),
        "median_time_ratio": statistics.median(r["time_ratio"] for r in rows),
        "max_time_ratio": max(r["time_ratio"] for r in rows),
        "median_cpu_ratio": statistics.median(r["cpu_ratio"] for r in rows),
        "median_fixed_time_ratio": statistics.median(r["fixed_time_ratio"] for r in rows),
        "max_fixed_time_ratio": max(r["fixed_time_ratio"] for r in rows),
        "median_work_ratio": statistics.median(r["work_ratio"] for r in rows),
        "max_work_ratio": max(r["work_ratio"] for r in rows),
        "max_selection_s": max(r["selection_on_p1"]["time_s"] for r in rows),
        "all_followers_certified": all(r["followers"]["status"] == "optimal" for r in rows),
        "median_rounds_p1": statistics.median(r["p1"]["rounds"] for r in rows),
        "median_rounds_followers": statistics.median(r["followers"]["rounds"] for r in rows),
        "load_range": [min(r["load"] for r in rows), max(r["load"] for r in rows)],
        "by_size": {str(n): {f"{stat.__name__}_{key}": stat(r[key] for r in rows if r["n"] == n)
                             for key in ("time_ratio", "fixed_time_ratio")
                             for stat in (statistics.median, max)}
                    for n in sorted({r["n"] for r in rows})},
    }


def line(r: dict) -> str:
    s = r["selection_on_p1"]
    return (f"{r['formation']:22} {r['p1']['links']:5d} {r['p1']['rate']:9.2e} "
            f"{r['followers']['links']:5d} {r['followers']['rate']:9.2e} {r['followers_gain']:5.1f}x "
            f"{s['rate']:9.2e} {s['best_of_random']:9.2e} {s['time_s']:6.1f} "
            f"{r['auto']['links']:5d} {r['auto']['rate']:9.2e} {r['auto_gain']:6.1f}x "
            f"{r['p1']['time_s']:6.1f} {r['followers']['time_s']:6.1f} {r['time_ratio']:5.2f} "
            f"{r['cpu_ratio']:5.2f} {r['fixed_time_ratio']:5.2f} "
            f"{r['work_ratio']:5.2f} {r['p1']['rounds']:3d} {r['followers']['rounds']:3d} "
            f"{r['followers']['status'][:9]:9} {r['load']:5.1f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="20,50,100")
    ap.add_argument("--dims", default="2,3")
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--spread", default="100:2,3",
                    help="N:S,S,...: more seeds at size N (default 100:2,3; '' for none)")
    ap.add_argument("--repeats", type=int, default=3,
                    help="runs of each design whose least time is kept (default 3)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args()
    sizes = [int(v) for v in args.sizes.split(",")]
    dims = [int(v) for v in args.dims.split(",")]
    seeds = [int(v) for v in args.seeds.split(",")]
    spread_n, _, spread_seeds = args.spread.partition(":")
    extra = {int(spread_n): [int(v) for v in spread_seeds.split(",")]} if args.spread else {}
    print(f"{'formation':22} {'P1':>5} {'rate':>9} {'lead':>5} {'rate':>9} {'gain':>6} "
          f"{'select':>9} {'rand300':>9} {'sel s':>6} {'auto':>5} {'rate':>9} {'gain':>7} "
          f"{'P1 s':>6} {'lead s':>6} {'ratio':>5} {'cpu':>5} {'fixed':>5} {'work':>5} {'rP1':>3} {'rLA':>3} "
          f"{'status':9} {'load':>5}", flush=True)
    rows: list[dict] = []
    for n in sizes:
        for dim in dims:
            for seed in seeds + [s for s in extra.get(n, []) if s not in seeds]:
                rows.append(measure(n, dim, seed, args.repeats))
                print(line(rows[-1]), flush=True)
                args.out.parent.mkdir(parents=True, exist_ok=True)
                args.out.write_text(json.dumps({"rows": rows, "summary": summarise(rows)},
                                               indent=1))
    print(json.dumps(summarise(rows), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
