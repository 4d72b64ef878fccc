"""The sparsity/convergence trade-off of P1 that the paper discusses (Section III-D, Fig. 2–3):
a sweep of α (and of γ at fixed β, which bounds the condition number λ_max/λ_{D+2} ≤ β/γ) with
the Pareto front of (links, λ_{D+2}/λ_max).

α below 1/‖ψ‖∞ (eq. 11) keeps the L1 cone's minimum, so P1 is sparse; above it the convergence
term −αψᵀω dominates and the design densifies toward the complete graph with all nonzero
eigenvalues equal. The edge count is not monotone in α on every formation, so only the sweep
tells a user which α to pick: `pareto_front` keeps the designs that no other design beats in
both fewer links and a higher λ_{D+2}/λ_max; the recommended α = 1/‖ψ‖∞ is marked.

With leaders that span ℝ^D, a third sweep runs the leader-aware design (objective
``followers``) over γ_ff, the lower bound on the followers' rate λ_min(Ω_ff); every point also
reports λ_min(Ω_ff), so P1's points and the γ_ff sweep compare on the rate the followers see.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from rigidswarm.designer.candidates import (
    candidate_set,
    design_restricted,
    no_stress_message,
    resolve_gamma,
)
from rigidswarm.designer.p1 import design_sparse_stress
from rigidswarm.designer.problem import (
    DEFAULT_BETA,
    DEFAULT_GAMMA,
    DEFAULT_GAMMA_FRACTION,
    GAMMA_AUTO,
    DesignError,
    check_p1_size,
    p1_data,
    recommended_alpha,
    validate_hyperparameters,
)
from rigidswarm.designer.range import gamma_max
from rigidswarm.model.formations import Formation

DEFAULT_GAMMAS = (0.02, 0.05, 0.1, 0.2, 0.4)
DEFAULT_GAMMA_FRACTIONS = (0.1, 0.25, 0.5, 0.75, 0.9)  # of γ_max, the γ sweep on restricted links
# γ_ff of the followers sweep, as multiples of λ_min(Ω_ff) of the recommended P1 design
DEFAULT_GAMMA_FF_GAINS = (1.0, 2.0, 3.0, 4.0, 6.0)


@dataclass(frozen=True)
class TradeoffPoint:
    sweep: str  # "alpha" or "gamma"
    alpha: float
    beta: float
    gamma: float
    n_edges: int | None
    convergence_ratio: float | None
    max_degree: int | None
    valid: bool
    error: str | None = None
    gamma_ff: float | None = None  # the "gamma_ff" sweep: lower bound on λ_min(Ω_ff)
    follower_rate: float | None = None  # λ_min(Ω_ff)/λ_max with the formation's leaders


@dataclass(frozen=True)
class Tradeoff:
    formation: str
    alpha_recommended: float
    points: tuple[TradeoffPoint, ...]
    pareto: tuple[int, ...]  # indices into points, by increasing edge count
    recommended: int  # index of the α = 1/‖ψ‖∞, γ = default point
    gamma_max: float | None = None  # of the allowed links, when restricted (designer.range)
    restriction: dict | None = None

    def to_dict(self) -> dict:
        return {"formation": self.formation, "alpha_recommended": self.alpha_recommended,
                "points": [asdict(p) for p in self.points], "pareto": list(self.pareto),
                "recommended": self.recommended, "gamma_max": self.gamma_max,
                "restriction": self.restriction}


def default_alphas(alpha_rec: float, count: int = 13) -> list[float]:
    """``count`` (odd) log-spaced values from α*/10 to 10 α*; the middle one is α* = 1/‖ψ‖∞."""
    half = count // 2
    return [alpha_rec * 10.0 ** (k / half) for k in range(-half, half + 1)]


# One design solved at two α has λ ratios ~1e-8 apart (the solver's accuracy): closer than this
# they are the same point of the (links, rate) plane.
RATIO_TIE = 1e-6


def _tied(a: TradeoffPoint, b: TradeoffPoint) -> bool:
    """The same point of the (links, rate) plane."""
    return a.n_edges == b.n_edges and abs(a.convergence_ratio - b.convergence_ratio) <= RATIO_TIE


def pareto_front(points: Sequence[TradeoffPoint]) -> list[int]:
    """Valid points of the α and γ sweeps not dominated in (fewer links, higher
    λ_{D+2}/λ_max), by increasing links; one index per point of the plane."""
    ok = [k for k, p in enumerate(points) if p.valid and p.sweep != "gamma_ff"]
    def dominates(j: int, k: int) -> bool:
        a, b = points[j], points[k]
        return ((a.n_edges <= b.n_edges and a.convergence_ratio > b.convergence_ratio + RATIO_TIE)
                or (a.n_edges < b.n_edges and a.convergence_ratio >= b.convergence_ratio - RATIO_TIE))

    front = [k for k in ok if not any(dominates(j, k) for j in ok)]
    out: list[int] = []
    for k in sorted(front, key=lambda k: (points[k].n_edges, -points[k].convergence_ratio)):
        if not any(_tied(points[k], points[j]) for j in out):
            out.append(k)
    return out


def _point(formation: Formation, sweep: str, alpha: float, beta: float, gamma: float,
           allowed: dict, gamma_ff: float | None = None) -> TradeoffPoint:
    goal = {"objective": "formation" if gamma_ff is None else "followers", "gamma_ff": gamma_ff}
    try:
        if allowed:
            d = design_restricted(formation, alpha=alpha, beta=beta, gamma=gamma, **allowed,
                                  **goal)
        else:
            d = design_sparse_stress(formation, alpha=alpha, beta=beta, gamma=gamma, **goal)
    except DesignError as exc:
        return TradeoffPoint(sweep, alpha, beta, gamma, None, None, None, False, str(exc),
                             gamma_ff)
    m = d.metrics
    return TradeoffPoint(sweep, alpha, beta, gamma, m.n_edges, m.convergence_ratio,
                         m.max_degree, d.check().valid, None, gamma_ff, m.follower_lambda_min)


def sweep(
    formation: Formation,
    alphas: Sequence[float] | None = None,
    gammas: Sequence[float] | None = DEFAULT_GAMMAS,
    beta: float = DEFAULT_BETA,
    gamma: float | str = DEFAULT_GAMMA,
    restrictions: dict | None = None,
    gamma_fraction: float = DEFAULT_GAMMA_FRACTION,
    gamma_ffs: Sequence[float] | None = None,
) -> Tradeoff:
    """P1 over ``alphas`` at (β, γ), and over ``gammas`` at α = 1/‖ψ‖∞ and β; with leaders that
    span, the leader-aware design over ``gamma_ffs`` at α* (None: DEFAULT_GAMMA_FF_GAINS × the
    followers' rate of the recommended P1 point).

    With ``restrictions`` (keywords of `designer.candidates.candidate_set`: ``max_range``,
    ``forbidden``, ``required``, ``candidates``) every design runs on the allowed links, γ_max
    of them is solved once, ``gamma = "auto"`` is ``gamma_fraction`` · γ_max and ``gammas =
    None`` sweeps the fractions DEFAULT_GAMMA_FRACTIONS of γ_max."""
    allowed = dict(restrictions or {})
    if not allowed:  # the complete graph: refuse before listing its N(N-1)/2 links
        check_p1_size(formation.n, formation.dim, formation.n * (formation.n - 1) // 2)
    cs = candidate_set(formation, **allowed)
    gm = None
    if allowed or gamma == GAMMA_AUTO:
        gm = gamma_max(formation.positions, cs.edges, beta)
        if not gm.admits_stress:
            raise DesignError(no_stress_message(formation, cs, gm))
        gamma = resolve_gamma(gamma, gamma_fraction, gm)
        if gammas is None:
            gammas = [f * gm.gamma_max for f in DEFAULT_GAMMA_FRACTIONS]
    validate_hyperparameters(1.0, beta, gamma)  # the α sweep's (β, γ): else every row fails
    a_rec = recommended_alpha(p1_data(formation.positions, cs.edges))
    alist = default_alphas(a_rec) if alphas is None else sorted({float(a) for a in alphas})
    points = [_point(formation, "alpha", a, beta, gamma, allowed) for a in alist]
    rec = next((k for k, a in enumerate(alist) if abs(a - a_rec) <= 1e-12 * a_rec), None)
    if rec is None:
        points.append(_point(formation, "alpha", a_rec, beta, gamma, allowed))
        rec = len(points) - 1
    points += [_point(formation, "gamma", a_rec, beta, g, allowed) for g in (gammas or ())
               if g != gamma]
    base = points[rec].follower_rate
    if formation.leaders_span() and (gamma_ffs is not None or base):
        values = gamma_ffs if gamma_ffs is not None else [g * base for g in DEFAULT_GAMMA_FF_GAINS]
        points += [_point(formation, "gamma_ff", a_rec, beta, gamma, allowed, g) for g in values]
    return Tradeoff(formation.name, a_rec, tuple(points), tuple(pareto_front(points)), rec,
                    None if gm is None else gm.gamma_max,
                    cs.to_dict() if allowed else None)


def plot_tradeoff(t: Tradeoff, path: str | Path) -> Path:
    """Left: links vs λ_{D+2}/λ_max with the Pareto front and α* marked. Right: both vs α."""
    from rigidswarm.designer.plot import pyplot, save_figure

    plt = pyplot()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.3))
    pa = [p for p in t.points if p.valid and p.sweep == "alpha"]
    pg = [p for p in t.points if p.valid and p.sweep == "gamma"]
    sc = ax.scatter([p.n_edges for p in pa], [p.convergence_ratio for p in pa],
                    c=np.log10([p.alpha for p in pa]), cmap="viridis", label="α sweep", zorder=3)
    fig.colorbar(sc, ax=ax, label="log10 α")
    ax.scatter([p.n_edges for p in pg], [p.convergence_ratio for p in pg], marker="s",
               facecolors="none", edgecolors="k", label="γ sweep at α*", zorder=3)
    labels: dict[tuple[int, float], list[str]] = {}
    for p in pg:  # one label per distinct point, listing every γ that landed there
        labels.setdefault((p.n_edges, round(p.convergence_ratio, 4)), []).append(f"{p.gamma:g}")
    for (edges, ratio), gs in labels.items():
        ax.annotate("γ=" + ",".join(gs), (edges, ratio), fontsize=7, xytext=(4, -9),
                    textcoords="offset points")
    front = [t.points[k] for k in t.pareto]
    ax.step([p.n_edges for p in front], [p.convergence_ratio for p in front], where="post",
            color="grey", linestyle="--", label="Pareto front")
    r = t.points[t.recommended]
    if r.valid:
        ax.scatter([r.n_edges], [r.convergence_ratio], marker="*", s=260, color="red",
                   label=f"recommended α* = 1/‖ψ‖∞ = {t.alpha_recommended:.3g}", zorder=4)
    ax.set_xlabel("links")
    ax.set_ylabel("λ$_{D+2}$/λ$_{max}$")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(f"{t.formation}: sparsity vs convergence", fontsize=10)
    ax2.semilogx([p.alpha for p in pa], [p.n_edges for p in pa], "o-", color="C0")
    ax2.set_xlabel("α")
    ax2.set_ylabel("links", color="C0")
    ax2.axvline(t.alpha_recommended, color="red", linestyle=":", label="α*")
    ax3 = ax2.twinx()
    ax3.semilogx([p.alpha for p in pa], [p.convergence_ratio for p in pa], "s-", color="C1")
    ax3.set_ylabel("λ$_{D+2}$/λ$_{max}$", color="C1")
    ax2.set_title("links and rate against α (β, γ fixed)", fontsize=10)
    ax2.legend(fontsize=7, loc="upper left")
    return save_figure(fig, path, dpi=110)


def write_tradeoff(t: Tradeoff, out_dir: str | Path) -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "tradeoff.json").write_text(json.dumps(t.to_dict(), indent=1))
    return [out / "tradeoff.json", plot_tradeoff(t, out / "tradeoff.png")]


def format_tradeoff(t: Tradeoff) -> str:
    """One line a design; with restricted links also γ/γ_max."""
    lines = [f"{'sweep':8} {'alpha':>9} {'gamma':>9} {'links':>5} {'ratio':>7} {'maxdeg':>6} "
             f"{'follow':>8}  note"]
    if t.gamma_max is not None:
        r = t.restriction or {}
        lines.insert(0, f"gamma_max {t.gamma_max:.4g} on {r.get('n_allowed', '?')} allowed of "
                     f"{r.get('n_complete', '?')} links; gamma notes give gamma/gamma_max")
    # a design tied with a front point (same links and rate) is on the front too
    front = [t.points[k] for k in t.pareto]
    for k, p in enumerate(t.points):
        g = p.gamma if p.gamma_ff is None else p.gamma_ff
        if p.error:
            lines.append(f"{p.sweep:8} {p.alpha:9.4g} {g:9.3g}     —       —      —        —  "
                         f"error: {p.error}")
            continue
        rate = "—" if p.follower_rate is None else f"{p.follower_rate:.2e}"
        on_front = p.valid and p.sweep != "gamma_ff" and any(_tied(p, q) for q in front)
        note = ", ".join(n for n, on in (("Pareto", on_front), ("recommended α*",
                                          k == t.recommended), ("INVALID", not p.valid)) if on)
        if t.gamma_max and p.gamma_ff is None:
            note = f"γ = {p.gamma / t.gamma_max:.2f} γ_max" + (f", {note}" if note else "")
        lines.append(f"{p.sweep:8} {p.alpha:9.4g} {g:9.3g} {p.n_edges:5d} "
                     f"{p.convergence_ratio:7.4f} {p.max_degree:6d} {rate:>8}  {note}")
    return "\n".join(lines)
