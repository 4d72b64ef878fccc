"""Radio range on one formation: γ_max against the range R, the smallest range R* that admits a
valid stress, and the trade-off behind the default γ fraction (docs/radio-range.md).

For random:30:2 (30 generic points in [-1, 1]², leaders 0, 1, 2 by default) and each R: the
allowed links, γ_max (`designer.range.gamma_max`) and its solve time; R* by bisection; then P1 at
γ = f · γ_max for f in DEFAULT_GAMMA_FRACTIONS at α = 1/‖ψ‖∞: links, λ_{D+2}/λ_max,
λ_min(Ω_ff), max degree and solve time. Prints tables, writes
benchmarks/results/radio_range.json.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/radio_range.py
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"


def main() -> None:
    from rigidswarm.designer.candidates import candidate_set, design_restricted
    from rigidswarm.designer.problem import DesignError
    from rigidswarm.designer.range import gamma_max, smallest_range
    from rigidswarm.designer.tradeoff import DEFAULT_GAMMA_FRACTIONS
    from rigidswarm.model.formations import load_formation, parse_leaders

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--formation", default="random:30:2")
    ap.add_argument("--leaders", default="0,1,2")
    ap.add_argument("--ranges", default="0.9,1.0,1.2,1.5,2.0")
    ap.add_argument("--design-ranges", default="1.0,1.2,1.5")
    args = ap.parse_args()
    form = load_formation(args.formation, parse_leaders(args.leaders))
    out: dict = {"formation": args.formation, "leaders": list(form.leaders),
                 "load": os.getloadavg(), "gamma_max": [], "tradeoff": []}
    print(f"{'R':>5} {'links':>5} {'gamma_max':>10} {'time_s':>7}")
    for r in map(float, args.ranges.split(",")):
        cs = candidate_set(form, r)
        t0 = time.perf_counter()
        g = gamma_max(form.positions, cs.edges)
        row = {"R": r, "links": len(cs.edges), "gamma_max": g.gamma_max,
               "time_s": time.perf_counter() - t0}
        out["gamma_max"].append(row)
        print(f"{r:5.2f} {row['links']:5d} {g.gamma_max:10.3g} {row['time_s']:7.2f}")
    t0 = time.perf_counter()
    v = smallest_range(form.positions)
    out["smallest_range"] = {**v.to_dict(), "time_s": time.perf_counter() - t0}
    print(f"R* = {v.smallest_range:.4f} (gamma_max there {v.gamma_max:.3g}, {v.solves} solves, "
          f"{out['smallest_range']['time_s']:.1f} s)")
    print(f"{'R':>5} {'f':>5} {'gamma':>9} {'links':>5} {'ratio':>8} {'lam_ff':>8} {'maxdeg':>6} "
          f"{'time_s':>7}")
    for r in map(float, args.design_ranges.split(",")):
        for f in DEFAULT_GAMMA_FRACTIONS:
            t0 = time.perf_counter()
            try:
                d = design_restricted(form, max_range=r, gamma_fraction=f)
            except DesignError as exc:
                out["tradeoff"].append({"R": r, "fraction": f, "error": str(exc)})
                print(f"{r:5.2f} {f:5.2f} error: {exc}")
                continue
            m = d.metrics
            row = {"R": r, "fraction": f, "gamma": d.params["gamma"], "links": m.n_edges,
                   "convergence_ratio": m.convergence_ratio,
                   "follower_lambda_min": m.follower_lambda_min, "max_degree": m.max_degree,
                   "valid": d.check().valid, "time_s": time.perf_counter() - t0}
            out["tradeoff"].append(row)
            print(f"{r:5.2f} {f:5.2f} {row['gamma']:9.3g} {m.n_edges:5d} "
                  f"{m.convergence_ratio:8.4f} {m.follower_lambda_min:8.4f} {m.max_degree:6d} "
                  f"{row['time_s']:7.2f}" + ("" if row["valid"] else "  INVALID"))
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "radio_range.json").write_text(json.dumps(out, indent=1))
    print(f"wrote {RESULTS / 'radio_range.json'}")


if __name__ == "__main__":
    main()
