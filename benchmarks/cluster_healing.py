"""Local healing of a cluster design (designer/cluster.py `heal`): per event, the re-design time
and the links changed, against a fresh design of the same swarm in the same run.

For N in {200, 500, 1000} (random:N:2:seed=1, 3 spread leaders): design once, then three
events, each healed from the previous design: the most strongly weighted link between
followers dies; a tile's representative dies; a tile member that is no representative dies.
The fresh design after the last event is the reference (ratio = fresh / healed time). The
1-minute load average is recorded beside each row (the machine is shared).

    .venv/bin/python benchmarks/cluster_healing.py [--max-n 1000]

Prints a table and writes benchmarks/results/cluster_healing.json. Heavy: run it once.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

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
    tile = next(c for c in design.extra["clusters"] if c["level"] == 0
                and not set(c["reps"]) & leaders)
    rep = tile["reps"][0]
    member = next(i for i in tile["members"] if i not in tile["reps"] and i not in leaders)
    return [(f"link {link[0]}-{link[1]} dead", set(), {link}),
            (f"representative {rep} dead", {rep}, {link}),
            (f"member {member} dead", {rep, member}, {link})]


def run(n: int) -> dict:
    from rigidswarm.designer.cluster import design_multicluster, heal, spread_points
    from rigidswarm.model.formations import load_formation

    f = load_formation(f"random:{n}:2:seed=1")
    f = f.with_leaders(tuple(sorted(spread_points(f.positions, range(f.n), 3))))
    row = {"n": n, "load_1min": load_1min()}
    t0 = time.perf_counter()
    design = design_multicluster(f)
    row["design_s"] = time.perf_counter() - t0
    row["n_edges"] = design.n_edges
    row["events"] = []
    for name, gone, dead in events(design):
        alive = [i for i in range(n) if i not in gone]
        healed = heal(f, design, alive, dead)
        h = healed.extra["healing"]
        sub = healed.extra.get("sub_metrics") or healed.metrics.to_dict()
        row["events"].append({"event": name, **h, "valid": sub["rank"] == len(alive) - 3
                              and sub["null_residual"] < 1e-8,
                              "convergence_ratio": sub["convergence_ratio"]})
        print(f"N = {n:>5} {name:>28}: {len(h['clusters'])} clusters ({h['agents_redesigned']} "
              f"agents) re-designed in {h['redesign_s']:.2f} s; links +{h['links_added']} "
              f"-{h['links_removed']} ~{h['links_reweighted']} of {design.n_edges}; "
              f"rate {sub['convergence_ratio']:.2e}; load {load_1min():.1f}", flush=True)
        design = healed
    t0 = time.perf_counter()
    design_multicluster(f, agents=alive, excluded=dead)
    row["fresh_s"] = time.perf_counter() - t0
    row["fresh_over_last_heal"] = row["fresh_s"] / row["events"][-1]["redesign_s"]
    print(f"N = {n:>5} fresh design after the events: {row['fresh_s']:.1f} s "
          f"({row['fresh_over_last_heal']:.0f}x the last heal); first design "
          f"{row['design_s']:.1f} s; load {load_1min():.1f}", flush=True)
    return row


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--max-n", type=int, default=max(SIZES))
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args()
    rows = [run(n) for n in SIZES if n <= args.max_n]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"rows": rows}, indent=1))
    print(f"wrote {args.out}")
