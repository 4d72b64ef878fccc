"""Reliability sweep: does the formation re-converge under message loss and single-link cuts?

Every case is a real run (`rigidswarm run`: router, designer and N agent processes) of a
mid-size formation (the paper's polygon-10 by default, leaderless, async at 50 Hz):

- loss: a fraction p ∈ {0, 10, …, 50} % of the messages on *every* link is dropped from t = 1 on
  (seeded per link); converged at the end or not, time to converge from the start;
- cut: one link of the epoch-0 design, drawn at random per seed, is cut at t = T_CUT (without a
  re-design the formation distorts, and diverges when the link carries positive stress); the
  designer re-designs without it; time to re-converge after the new epoch;
- cut under 30 % loss: the same with loss on every link.

Messages lost are the links' dropped samples over the samples sent (from the agents' reports).
Prints a table, writes benchmarks/results/faults.json and benchmarks/results/faults.png.

    .venv/bin/python benchmarks/faults.py [--seeds 6] [--formation polygon-10]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
LOSSES = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
T_CUT = 40.0
BASE = """
name = "{name}"
swarm = "{name}"
[formation]
shape = "{formation}"
[design]
stale_after = 0.3
[run]
mode = "async"
rate = 50
dt = 0.5
gain = 1.0
duration = {duration}
seed = {seed}
spread = 0.5
{faults}
"""


def _fault(t: float, body: str) -> str:
    return f"[[faults]]\nt = {t}\n{body}\n"


def run_case(tmp: Path, name: str, formation: str, seed: int, faults: str,
             duration: float) -> dict:
    """One real run; returns its summary.json (plus the wall time)."""
    sc = tmp / f"{name}.toml"
    sc.write_text(BASE.format(name=name, formation=formation, seed=seed, faults=faults,
                              duration=duration))
    out = tmp / name
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "orchestrator.cli", "run", str(sc), "--out",
                           str(out), "--no-progress"], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    summary_file = out / "summary.json"
    if not summary_file.exists():
        raise RuntimeError(f"{name}: no summary (exit {proc.returncode}): {proc.stderr[-800:]}")
    summary = json.loads(summary_file.read_text())
    summary["bench_wall_s"] = time.monotonic() - t0
    return summary


def _lost(summary: dict) -> tuple[int, int]:
    links = summary.get("links", {}).values()
    return sum(v["dropped"] for v in links), sum(v["sent"] for v in links)


def _row(case: str, p: float, seed: int, summary: dict, link: list[int] | None) -> dict:
    dropped, sent = _lost(summary)
    marks = summary["after_events"]
    # time to converge after the last event before the cut (epoch 0, or the loss switched on)
    early = [e for e in marks if e["t"] < T_CUT]
    converge = early[-1]["time_to_converge"] if early else None
    reconverge = None
    if link is not None:  # time to re-converge after the first epoch following the cut
        after = [e for e in marks if e["kind"] == "epoch" and e["t"] >= T_CUT]
        reconverge = after[0]["time_to_converge"] if after else None
    return {"case": case, "loss": p, "seed": seed, "link": link,
            "converged": bool(summary["converged"]),
            "final_error": summary["final_tracking_error"],
            "max_error": summary["max_tracking_error"],
            "time_to_converge": converge,
            "time_to_reconverge": reconverge,
            "epochs": len(summary["epochs"]),
            "messages_sent": sent, "messages_lost": dropped,
            "lost_fraction": dropped / sent if sent else None,
            "wall_s": summary["bench_wall_s"]}


def design_edges(formation: str) -> list[tuple[int, int, float]]:
    """The links of the epoch-0 design (what the designer service will publish)."""
    from designer.formations import load_formation
    from designer.p1 import design_sparse_stress

    d = design_sparse_stress(load_formation(formation))
    return [(int(i), int(j), float(w)) for (i, j), w in zip(d.edges, d.weights, strict=True)]


def main(formation: str, seeds: int, duration: float) -> dict:
    rng = np.random.default_rng(2026)
    edges = design_edges(formation)
    rows = []
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        for p in LOSSES:
            for seed in range(2):
                faults = _fault(1.0, f"loss = {{p = {p}}}") if p > 0 else ""
                s = run_case(tmp, f"loss{int(p * 100)}-s{seed}", formation, seed, faults,
                             duration)
                rows.append(_row("loss", p, seed, s, None))
                print(_fmt(rows[-1]), flush=True)
        for p in (0.0, 0.3):
            for seed in range(seeds):
                i, j, _ = edges[int(rng.integers(len(edges)))]
                faults = _fault(T_CUT, f"cut = [{i}, {j}]")
                if p > 0:
                    faults = _fault(1.0, f"loss = {{p = {p}}}") + faults
                s = run_case(tmp, f"cut{i}-{j}-p{int(p * 100)}-s{seed}", formation, seed,
                             faults, duration)
                rows.append(_row("cut", p, seed, s, [i, j]))
                print(_fmt(rows[-1]), flush=True)
    result = {"benchmark": "faults", "formation": formation, "mode": "async", "rate_hz": 50,
              "dt": 0.5, "gain": 1.0, "duration": duration, "t_cut": T_CUT,
              "design_edges": [[i, j, w] for i, j, w in edges], "rows": rows}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "faults.json").write_text(json.dumps(result, indent=1) + "\n")
    plot(result, RESULTS / "faults.png")
    print(f"wrote {(RESULTS / 'faults.json').relative_to(ROOT)} and faults.png")
    return result


def _fmt(r: dict) -> str:
    link = "-" if r["link"] is None else f"{r['link'][0]}-{r['link'][1]}"
    ttc = r["time_to_reconverge"] if r["case"] == "cut" else r["time_to_converge"]
    lost = "-" if r["lost_fraction"] is None else f"{100 * r['lost_fraction']:.1f} %"
    return (f"{r['case']:<5} loss {100 * r['loss']:>3.0f} %  seed {r['seed']}  link {link:<5} "
            f"converged {r['converged']!s:<5}  final {r['final_error']:.2e}  "
            f"t_conv {ttc if ttc is not None else '-':>6}  lost {lost}")


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    loss = [r for r in rows if r["case"] == "loss"]
    for r in loss:
        ttc = r["time_to_converge"]
        a.scatter(100 * r["loss"], ttc if ttc is not None else 0.0, marker="o" if ttc else "x",
                  c="tab:green" if r["converged"] else "tab:red")
    a.set_ylim(bottom=0)
    a.set_xlabel("messages dropped on every link (%)")
    a.set_ylabel("time to converge below 1e-3 (sim. s)")
    a.set_title(f"{result['formation']}: loss (green = converged at the end)")
    cuts = [r for r in rows if r["case"] == "cut"]
    labels = [f"{r['link'][0]}-{r['link'][1]}\n{100 * r['loss']:.0f}%" for r in cuts]
    values = [r["time_to_reconverge"] if r["time_to_reconverge"] is not None else 0.0
              for r in cuts]
    colours = ["tab:green" if r["converged"] else "tab:red" for r in cuts]
    b.bar(range(len(cuts)), values, color=colours)
    b.set_xticks(range(len(cuts)), labels, fontsize=7)
    b.set_ylabel("time to re-converge after re-design (sim. s)")
    b.set_title("single-link cut, re-designed (red = not converged)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--formation", default="polygon-10")
    ap.add_argument("--seeds", type=int, default=6, help="random cuts per loss level")
    ap.add_argument("--duration", type=float, default=200.0, help="simulated seconds per run")
    ap.add_argument("--plot-only", action="store_true", help="redraw the PNG from the JSON")
    a = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    if a.plot_only:
        plot(json.loads((RESULTS / "faults.json").read_text()), RESULTS / "faults.png")
    else:
        main(a.formation, a.seeds, a.duration)
