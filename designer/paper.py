"""Regenerate the paper's comparison (Section IV, Fig. 2–4) for polygon-10 and xiao-6 and write
a short markdown report: the tables of `designer.compare`, the figures, and each of the paper's
claims checked against the measured numbers (agree / disagree, with the numbers).

Methods as in the paper: polygon-10 — Yang et al., Lin et al. on the wheel ("Grünbaum")
structure, P1 at α = 0.5, 1.5, 5 (Fig. 2) — plus Lin on the chord structure, P1 at the
recommended α*, reweighted L1 and the exact Xiao B&B; xiao-6 — Yang, Lin on the Connelly
structure, Xiao's printed stress, P1 at α = 0.8 (the paper's code) — plus Zhao, the exact Xiao
B&B, P1 at α* and reweighted L1.

Symmetry (the paper: "the proposed framework gives symmetric solutions"), measured for the
regular polygon as the number of the 2N dihedral symmetries i ↦ ±i + r (mod N) that map the
weighted graph onto itself.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rigidswarm.designer.compare import (
    DEFAULT_SIMULATION,
    CompareRow,
    Comparison,
    SimulationSettings,
    compare,
    markdown_table,
    write_outputs,
)
from rigidswarm.model.formations import load_formation
from rigidswarm.model.stress import StressDesign
from rigidswarm.wire.edges import normalise_edge

POLYGON_METHODS = ("yang", "lin", "lin:chords", "p1:0.5", "p1:1.5", "p1:5", "p1", "reweighted",
                   "xiao")
XIAO_METHODS = ("yang", "lin", "zhao", "xiao-published", "xiao", "p1:0.8", "p1", "reweighted")


def dihedral_symmetries(design: StressDesign, rel_tol: float = 1e-6) -> int:
    """How many of the 2N maps i ↦ s·i + r (mod N), s = ±1, preserve the weighted graph."""
    n = design.formation.n
    w = {e: x for e, x in zip(design.edges, design.weights, strict=True)}
    tol = rel_tol * max(float(np.abs(design.weights).max(initial=0.0)), 1e-300)
    count = 0
    for s in (1, -1):
        for r in range(n):
            def image(e: tuple[int, int], s: int = s, r: int = r) -> tuple[int, int]:
                a, b = (s * e[0] + r) % n, (s * e[1] + r) % n
                return normalise_edge(a, b)
            if all(abs(w.get(image(e), np.inf) - x) <= tol for e, x in w.items()):
                count += 1
    return count


@dataclass(frozen=True, eq=False)
class PaperRun:
    polygon: Comparison
    xiao: Comparison

    def row(self, comp: Comparison, label: str) -> CompareRow:
        return next(r for r in comp.rows if r.label == label)


def run_paper(xiao_time_limit_s: float = 20.0,
              simulation: SimulationSettings | None = DEFAULT_SIMULATION,
              progress: Callable[[str], None] | None = None) -> PaperRun:
    poly = compare(load_formation("polygon-10"), POLYGON_METHODS,
                   xiao_time_limit_s=xiao_time_limit_s, simulation=simulation, progress=progress)
    xiao = compare(load_formation("xiao-6"), XIAO_METHODS, xiao_time_limit_s=xiao_time_limit_s,
                   simulation=simulation, progress=progress)
    return PaperRun(poly, xiao)


def _m(run: PaperRun, comp: Comparison, label: str) -> tuple[int, float]:
    d = run.row(comp, label).design
    return d.n_edges, d.metrics.convergence_ratio


def claims(run: PaperRun) -> list[str]:
    """The paper's claims, each followed by the measured numbers and a verdict."""
    p, x = run.polygon, run.xiao
    e05, r05 = _m(run, p, "P1 α=0.5")
    base = {lab: _m(run, p, lab) for lab in ("yang", "lin")}
    fewest = all(e05 < e for e, _ in base.values())
    faster = all(r05 > r for _, r in base.values())
    xiao_p = run.row(p, "xiao").design
    out = [
        "**Fewest edges (polygon-10, Fig. 2).** Paper: P1 at α = 0.5 needs the fewest links "
        f"(15). Measured: P1 α=0.5 {e05} links, Lin (wheel) {base['lin'][0]}, Yang "
        f"{base['yang'][0]} → {'agree' if fewest else 'DISAGREE'}. Every agent of a regular "
        "polygon needs ≥ 3 neighbours (no three vertices are collinear), so 15 is the minimum for "
        "any valid stress; the exact B&B "
        + (f"proves it ({xiao_p.n_edges} links, gap {xiao_p.extra['gap']})."
           if xiao_p is not None else "did not run.")
        + f" Reweighted L1 stays at {_m(run, p, 'reweighted')[0]}.",
        "**Highest λ (polygon-10, Fig. 3).** Paper: the sparsest P1 (α = 0.5) still converges "
        f"faster than the existing works. Measured λ₄/λmax: P1 α=0.5 {r05:.3f}, Lin "
        f"{base['lin'][1]:.3f}, Yang {base['yang'][1]:.4f} → {'agree' if faster else 'DISAGREE'}."
        f" Denser P1 is faster still: α=1.5 {_m(run, p, 'P1 α=1.5')[1]:.3f} "
        f"({_m(run, p, 'P1 α=1.5')[0]} links), α=5 {_m(run, p, 'P1 α=5')[1]:.3f} "
        f"({_m(run, p, 'P1 α=5')[0]} links, all nonzero eigenvalues 1).",
    ]
    sym = {r.label: dihedral_symmetries(r.design) for r in p.rows if r.design is not None}
    p1_sym = [sym[k] for k in ("P1 α=0.5", "P1 α=1.5", "P1 α=5")]
    others = [sym[k] for k in ("yang", "lin")]
    out.append(
        "**Symmetric solutions (polygon-10).** Paper: P1 gives symmetric graphs, unlike Yang and "
        f"Lin. Measured dihedral symmetries (of 20): P1 α=0.5/1.5/5 {'/'.join(map(str, p1_sym))},"
        f" Lin {sym['lin']}, Yang {sym['yang']} → "
        f"{'agree' if min(p1_sym) > max(others) else 'DISAGREE'}.")
    e08, r08 = _m(run, x, "P1 α=0.8")
    edef, rdef = _m(run, x, "P1 α=default")
    pub = run.row(x, "xiao-published")
    xb = run.row(x, "xiao").design
    lin_x, yang_x = _m(run, x, "lin"), _m(run, x, "yang")
    out.append(
        "**Lower bound (xiao-6, Fig. 4).** Paper: P1 reaches 2N − 2 = 10 links. Measured: P1 "
        f"α=0.8 {e08} links → {'agree' if e08 == 10 else 'DISAGREE'}; at the recommended "
        f"α* = 1/‖ψ‖∞ it gives {edef} (λ₄/λmax {rdef:.3f}): α = 0.8 is outside the paper's "
        "sparse range 0 < α < 1/‖ψ‖∞ yet sparser. Reweighted L1 from α* reaches "
        f"{_m(run, x, 'reweighted')[0]}; the exact B&B proves "
        f"{xb.n_edges if xb is not None else '—'} is the minimum.")
    highest = r08 > max(pub.design.metrics.convergence_ratio, lin_x[1], yang_x[1])
    text = ("**Highest λ₄ (xiao-6).** Paper: P1 has the highest λ₄. Measured λ₄/λmax: P1 α=0.8 "
            f"{r08:.3f}, Xiao printed {pub.design.metrics.convergence_ratio:.3f} (paper: 0.385; "
            + ("valid" if pub.valid else "fails check as printed: " + pub.reasons[0])
            + f"), Lin {lin_x[1]:.3f}, Yang {yang_x[1]:.3f} → "
            + ("agree" if highest else "DISAGREE") + ".")
    if xb is not None:
        same = set(xb.edges) == set(run.row(x, "P1 α=0.8").design.edges)
        text += (" Caveat: our exact MISDP with the fastest weights on its minimal support "
                 f"reaches {xb.metrics.convergence_ratio:.3f}"
                 + (" on the same links as P1 α=0.8" if same else "")
                 + ", so P1's advantage is over Xiao's published weights, not over the "
                 "minimum-link problem itself.")
    out.append(text)
    return out


def write_report(run: PaperRun, out_dir: str | Path) -> Path:
    out = Path(out_dir)
    parts = ["# Reproduction of the paper's comparison", "",
             "Generated by `rigidswarm paper`. All stresses normalised to λmax = 1; every row "
             "went through the same `check` (PSD, rank N − D − 1, ΩP̄ᵀ = 0, Ω_ff ≻ 0 with the "
             "formation's leaders). δ(t) from the reference simulator (agents' Euler scheme, "
             f"gain {run.polygon.simulation.gain:g}, dt {run.polygon.simulation.dt:g}, one random "
             "start shared by all methods).", ""]
    for title, comp in (("polygon-10 (regular 10-gon, radius 2, leaderless)", run.polygon),
                        ("xiao-6 (generic, leaders 0, 1, 2)", run.xiao)):
        name = comp.formation.name
        files = write_outputs(comp, out / name)
        parts += [f"## {title}", "", markdown_table(comp), ""]
        parts += [f"![{f.stem}]({name}/{f.name})" for f in files if f.suffix == ".png"]
        parts.append("")
    parts += ["## The paper's claims against our numbers", ""]
    parts += [f"- {c}" for c in claims(run)]
    report = out / "report.md"
    report.write_text("\n".join(parts) + "\n")
    return report
