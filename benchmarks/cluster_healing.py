"""Local healing of a cluster design (designer/cluster.py `heal`): per event, the re-design time
and the links changed, against a fresh design of the same swarm in the same run.

For N in {200, 500, 1000} (random:N:2:seed=1, 3 spread leaders): design once, then three
events, each healed from the previous design: the most strongly weighted link between
followers dies; a tile's representative dies; a tile member that is no representative dies.
The fresh design after the last event is the reference (ratio = fresh / healed time). The
1-minute load average is recorded beside each row (the machine is shared).

    .venv/bin/python benchmarks/cluster_healing.py [--max-n 1000] [--neighbours K]

``--neighbours K`` designs and heals within a radio range R that holds about K agents on average
(R = sqrt(K · area / (π N)) for the [-1, 1]^2 square, or 1.1 × the range every agent needs when
that is longer); the cover is then range balls, which have no representatives, so the second
event kills a member of two balls instead, and every healed link is checked against R.

Prints a table and writes benchmarks/results/cluster_healing.json (cluster_healing_range.json
with a range). Heavy: run it once.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "benchmarks" / "results" / "cluster_healing.json"
SIZES = (200, 500, 1000)


def load_1min() -> float:
    return float(Path("/proc/loadavg").read_text().split()[0])


def events(design) -> list[tuple[str, set, set]]:
    """(name, agents gone, links dead) of the three events, cumulative."""
    leaders = set(design.formation.leaders)
    link = max((e for e in design.edges if not set(e) & leaders),
               key=lambda e: dict(zip(design.edges, design.weights, strict=True))[e])
    clusters = design.extra["clusters"]
    tile = next(c for c in clusters if c["level"] == 0 and not set(c["reps"]) & leaders)
    if tile["reps"]:
        rep, what = tile["reps"][0], "representative"
    else:  # range balls: a member of two balls
        rep, what = next(i for i in tile["members"] if i not in leaders
                         and sum(i in c["members"] for c in clusters) == 2), "member of 2 balls"
    member = next(i for i in tile["members"] if i not in tile["reps"] and i not in leaders
                  and i != rep)
    return [(f"link {link[0]}-{link[1]} dead", set(), {link}),
            (f"{what} {rep} dead", {rep}, {link}),
            (f"member {member} dead", {rep, member}, {link})]


def range_for(n: int, neighbours: float | None) -> float | None:
    """R holding about ``neighbours`` agents of random:n:2 (area 4), or the range every agent
    needs (`range_verdict`'s floor) when that is longer."""
    if neighbours is None:
        return None
    from rigidswarm.designer.range_cover import range_verdict
    from rigidswarm.model.formations import load_formation

    radius = float(np.sqrt(neighbours * 4.0 / (np.pi * n)))
    p = load_formation(f"random:{n}:2:seed=1").positions
    verdict = range_verdict([p], range(n), radius)
    return radius if verdict.ok else 1.1 * verdict.floor  # at 1.01: agents no ball holds (N = 200)


def run(n: int, neighbours: float | None = None) -> dict:
    from rigidswarm.designer.cluster import design_multicluster, heal, spread_points
    from rigidswarm.model.formations import load_formation

    f = load_formation(f"random:{n}:2:seed=1")
    f = f.with_leaders(tuple(sorted(spread_points(f.positions, range(f.n), 3))))
    max_range = range_for(n, neighbours)
    row = {"n": n, "load_1min": load_1min(), "max_range": max_range}
    t0 = time.perf_counter()
    design = design_multicluster(f, max_range=max_range)
    row["design_s"] = time.perf_counter() - t0
    row["n_edges"] = design.n_edges
    if max_range is not None:
        print(f"N = {n:>5} within R = {max_range:.4g}: {len(design.extra['clusters'])} range "
              f"balls, {design.n_edges} links, designed in {row['design_s']:.1f} s", flush=True)
    row["events"] = []
    for name, gone, dead in events(design):
        alive = [i for i in range(n) if i not in gone]
        healed = heal(f, design, alive, dead)
        h = healed.extra["healing"]
        sub = healed.extra.get("sub_metrics") or healed.metrics.to_dict()
        longest = max(healed.extra.get("link_lengths") or [0.0])
        row["events"].append({"event": name, **h, "valid": sub["rank"] == len(alive) - 3
                              and sub["null_residual"] < 1e-8
                              and (max_range is None or longest <= max_range),
                              "convergence_ratio": sub["convergence_ratio"],
                              "longest_link": longest})
        print(f"N = {n:>5} {name:>28}: {len(h['clusters'])} clusters ({h['agents_redesigned']} "
              f"agents) re-designed in {h['redesign_s']:.2f} s; links +{h['links_added']} "
              f"-{h['links_removed']} ~{h['links_reweighted']} of {design.n_edges}; "
              f"rate {sub['convergence_ratio']:.2e}; load {load_1min():.1f}", flush=True)
        design = healed
    t0 = time.perf_counter()
    design_multicluster(f, agents=alive, excluded=dead, max_range=max_range)
    row["fresh_s"] = time.perf_counter() - t0
    row["fresh_over_last_heal"] = row["fresh_s"] / row["events"][-1]["redesign_s"]
    print(f"N = {n:>5} fresh design after the events: {row['fresh_s']:.1f} s "
          f"({row['fresh_over_last_heal']:.0f}x the last heal); first design "
          f"{row['design_s']:.1f} s; load {load_1min():.1f}", flush=True)
    return row


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--max-n", type=int, default=max(SIZES))
    p.add_argument("--neighbours", type=float, default=None,
                   help="design within a radio range holding about this many agents")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    args.out = args.out or (RESULTS if args.neighbours is None
                            else RESULTS.with_name("cluster_healing_range.json"))
    rows = [run(n, args.neighbours) for n in SIZES if n <= args.max_n]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"rows": rows}, indent=1))
    print(f"wrote {args.out}")
