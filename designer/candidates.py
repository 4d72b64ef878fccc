"""Restricted candidate sets for P1 — the paper's future work ("additional constraints, such as
distance constraints"): a maximum communication range R, forbidden links and required links.

The complete graph of P1 (the paper's B̄) becomes the allowed set

    A = {(i, j) : ‖p_i − p_j‖ ≤ R} ∖ F,      required links K ⊆ A,

and P1 is solved on A (B̄, Ψ, ψ and E restricted to A). Required links are forced into the
support honestly: they are exempt from the L1 term (c_e = 0 in Σ c_e|ω_e| − αψᵀω, so only the
convergence term −αψ_e ω_e acts on them) and pruning never drops them; their final weights are
reported (``extra["required_weights"]``; a required link can still end with a tiny weight when
the constraints leave no room for it).

Before solving, a necessary condition is checked per agent: in any valid stress, Ω_ii > 0 and
the equilibrium Σ_j ω_ij (p_i − p_j) = 0 make p_i an affine combination of its neighbours, so
agent i needs at least d_i allowed links, d_i the fewest other agents whose affine hull contains
p_i (2 if p_i is collinear with two others, 3 in 3-D if coplanar with three, else D+1; 0 only
when all other agents lie on a hyperplane missing p_i). A DesignError names the agent and the fix;
if the check passes but P1 is infeasible on A, the DesignError says so.

γ is chosen from A by default (``gamma = "auto"``): γ = fraction · γ_max(A), the largest γ any
valid stress on A reaches (`designer.range`); γ_max ≤ 0 means no valid stress exists on A, and
the error then gives the shortest range R* that admits one.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

from rigidswarm.designer.p1 import design_sparse_stress
from rigidswarm.designer.problem import (
    DEFAULT_BETA,
    DEFAULT_GAMMA_FRACTION,
    DEFAULT_PRUNE_TOL,
    GAMMA_AUTO,
    DesignError,
    edge_list,
    real_number,
)
from rigidswarm.designer.range import GammaMax, gamma_max, poor_agents, range_up, smallest_range
from rigidswarm.model.formations import Formation, augmented_configuration
from rigidswarm.model.stress import StressDesign, complete_graph_edges
from rigidswarm.wire.edges import Edge


@dataclass(frozen=True)
class CandidateSet:
    """The allowed links A and the required links K ⊆ A (both sorted, i < j)."""

    edges: tuple[Edge, ...]
    required: tuple[Edge, ...]
    max_range: float | None
    forbidden: tuple[Edge, ...]
    n_complete: int
    base: tuple[Edge, ...] | None = None  # the candidate links given (None: the complete graph)

    def to_dict(self) -> dict:
        return {"n_allowed": len(self.edges), "n_complete": self.n_complete,
                "max_range": self.max_range, "forbidden": [list(e) for e in self.forbidden],
                "required": [list(e) for e in self.required],
                "n_candidates_given": None if self.base is None else len(self.base)}


def _edge_list(edges: list | tuple, n: int, what: str) -> tuple[Edge, ...]:
    return tuple(sorted(set(edge_list(edges, n, what))))


def candidate_set(
    formation: Formation,
    max_range: float | None = None,
    forbidden: list | tuple = (),
    required: list | tuple = (),
    candidates: list | tuple | None = None,
) -> CandidateSet:
    """A = {``candidates`` (default: all pairs) no longer than ``max_range``} minus
    ``forbidden``; ``required`` must lie in A."""
    n, pos = formation.n, formation.positions
    if max_range is not None and not real_number("max range R", max_range) > 0:
        raise DesignError(f"max range R = {max_range} must be a positive distance")
    forb = _edge_list(forbidden, n, "forbidden")
    req = _edge_list(required, n, "required")
    clash = sorted(set(forb) & set(req))
    if clash:
        raise DesignError(f"link {clash[0]} is both required and forbidden; drop one of the two")
    base = None if candidates is None else _edge_list(candidates, n, "candidate")
    pool = complete_graph_edges(n) if base is None else base
    missing = sorted(set(req) - set(pool))
    if missing:
        raise DesignError(f"required link {missing[0]} is not among the candidate links; add it "
                          "to the candidate file or drop the requirement")
    allowed = []
    for i, j in pool:
        length = float(np.linalg.norm(pos[i] - pos[j]))
        if (i, j) in forb:
            continue
        if max_range is not None and length > max_range * (1 + 1e-12):
            if (i, j) in req:
                raise DesignError(
                    f"required link ({i}, {j}) is {length:.4g} long, beyond the range R = "
                    f"{max_range:g}; raise R to at least {range_up(length)} or drop the requirement"
                )
            continue
        allowed.append((i, j))
    return CandidateSet(tuple(allowed), req, max_range, forb, n * (n - 1) // 2, base)


def min_degrees(positions: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """d_i of the module doc: the fewest other agents whose affine hull contains p_i."""
    pos = np.asarray(positions, dtype=float)
    n, dim = pos.shape
    scale = max(1.0, float(np.ptp(pos, axis=0).max()))
    out = np.full(n, dim + 1, dtype=int)
    for i in range(n):
        others = [j for j in range(n) if j != i]
        if np.linalg.matrix_rank(augmented_configuration(pos[others]), tol * scale * n) < dim + 1:
            out[i] = 0
            continue
        for k in range(2, dim + 1):
            if any(_in_affine_hull(pos[i], pos[list(s)], tol * scale)
                   for s in itertools.combinations(others, k)):
                out[i] = k
                break
    return out


def _in_affine_hull(p: np.ndarray, pts: np.ndarray, tol: float) -> bool:
    base = pts[1:] - pts[0]
    coef, *_ = np.linalg.lstsq(base.T, p - pts[0], rcond=None)
    return float(np.linalg.norm(base.T @ coef - (p - pts[0]))) <= tol


def check_degrees(formation: Formation, edges: tuple[Edge, ...]) -> None:
    """Raise DesignError naming the agents whose allowed links cannot hold them: fewer than any
    valid stress needs (`min_degrees`), or links that `designer.range.holds` rejects."""
    need = min_degrees(formation.positions)
    have = np.zeros(formation.n, dtype=int)
    for i, j in edges:
        have[i] += 1
        have[j] += 1
    short = [i for i in range(formation.n) if have[i] < need[i]]
    poor = [i for i in poor_agents(formation.positions, edges) if i not in short]
    if not short and not poor:
        return
    named = ", ".join(f"{i} ({have[i]} of at least {need[i]})" for i in short[:8])
    text = "no valid stress exists on the allowed links: "
    if short:
        i = short[0]
        text += (f"agent {i} has {have[i]} allowed link(s) but needs at least {need[i]} (p_{i} "
                 f"must be an affine combination of its neighbours; {len(short)} agent(s) "
                 f"short: {named}{', …' if len(short) > 8 else ''})")
    if poor:
        text += ("; " if short else "") + (
            f"the allowed links of agent(s) {', '.join(map(str, poor[:8]))} cannot hold them "
            "(p_i is not an affine combination of its allowed neighbours)")
    raise DesignError(text + "; raise the range or allow more links at these agents")


def resolve_gamma(gamma: float | str, gamma_fraction: float, gm: GammaMax) -> float:
    """γ for P1: a number as given, or ``gamma_fraction`` · γ_max for ``"auto"``."""
    if gamma != GAMMA_AUTO:
        return real_number("gamma", gamma)
    if not 0 < real_number("gamma fraction", gamma_fraction) < 1:
        raise DesignError(f"gamma fraction {gamma_fraction:g} must lie strictly between 0 and 1 "
                          f"(of gamma_max); e.g. {DEFAULT_GAMMA_FRACTION}")
    return gamma_fraction * gm.gamma_max


def range_hint(formation: Formation, cs: CandidateSet, beta: float) -> str:
    """"; no valid stress within R = …; the smallest range that admits one is R*" (or that no
    range does); empty without a range."""
    if cs.max_range is None:
        return ""
    v = smallest_range(formation.positions, cs.forbidden, cs.base, beta)
    if v.smallest_range is None:
        return "; no range admits one with these forbidden/candidate links"
    return (f"; no valid stress within R = {cs.max_range:g}; the smallest range that admits one "
            f"is {range_up(v.smallest_range)} (gamma_max there {v.gamma_max:.2g}; a longer range gives a "
            "faster stress)")


def no_stress_message(formation: Formation, cs: CandidateSet, gm: GammaMax) -> str:
    """Why no valid stress exists on A, and what would change that (R*, the weak agents)."""
    where = (f"{len(cs.edges)} of {cs.n_complete} links"
             + (f", range R = {cs.max_range:g}" if cs.max_range is not None else "")
             + (f", {len(cs.forbidden)} forbidden" if cs.forbidden else ""))
    text = (f"no valid stress exists on the allowed links ({where}): the largest gamma any "
            f"stress there reaches is {gm.gamma_max:.1e}, zero to solver precision, so no smaller "
            "gamma helps; only more links do") + range_hint(formation, cs, gm.beta)
    weak = gm.weak_agents()
    if weak and (cs.forbidden or cs.base is not None or cs.max_range is None):
        text += (f"; the motion no allowed link resists moves mostly agent(s) "
                 f"{', '.join(map(str, weak))}: allow more links at them")
    return text


def design_restricted(
    formation: Formation,
    max_range: float | None = None,
    forbidden: list | tuple = (),
    required: list | tuple = (),
    candidates: list | tuple | None = None,
    alpha: float | None = None,
    beta: float = DEFAULT_BETA,
    gamma: float | str = GAMMA_AUTO,
    gamma_fraction: float = DEFAULT_GAMMA_FRACTION,
    polish: str = "project",
    prune_tol: float = DEFAULT_PRUNE_TOL,
    **p1_options: Any,
) -> StressDesign:
    """P1 on the allowed set A with required links forced into the support (module doc).

    ``gamma = "auto"`` (default) solves γ_max of A first (`designer.range.gamma_max`) and designs
    with γ = ``gamma_fraction`` · γ_max; when γ_max ≤ 0 the DesignError says so, with the
    smallest range R* that admits a stress (when a range is given) and the agents the unresisted
    motion moves. ``p1_options`` go to `design_sparse_stress` (``solver_path``, ``progress``).

    Examples
    --------
    >>> from rigidswarm.model.formations import load_formation
    >>> d = design_restricted(load_formation("polygon-10"), max_range=2.4)
    >>> round(d.extra["gamma_max"], 4), d.params["gamma"] == d.extra["gamma_max"] / 2
    (0.0955, True)
    """
    cs = candidate_set(formation, max_range, forbidden, required, candidates)
    try:
        check_degrees(formation, cs.edges)
    except DesignError as exc:
        raise DesignError(f"{exc}{range_hint(formation, cs, beta)}") from None
    gm = None
    if gamma == GAMMA_AUTO:
        gm = gamma_max(formation.positions, cs.edges, beta)
        if not gm.admits_stress:
            raise DesignError(no_stress_message(formation, cs, gm))
    gamma_used = resolve_gamma(gamma, gamma_fraction, gm) if gm else float(gamma)
    c = np.array([0.0 if e in set(cs.required) else 1.0 for e in cs.edges])
    try:
        design = design_sparse_stress(
            formation, alpha=alpha, beta=beta, gamma=gamma_used, candidates=cs.edges,
            polish=polish, prune_tol=prune_tol, l1_weights=c, keep_edges=cs.required,
            **p1_options,
        )
    except DesignError as exc:
        gm = gm or gamma_max(formation.positions, cs.edges, beta)
        if not gm.admits_stress:
            raise DesignError(no_stress_message(formation, cs, gm)) from exc
        if gamma_used > gm.gamma_max:
            raise DesignError(
                f"gamma = {gamma_used:g} is more than any stress on the allowed links reaches "
                f"(gamma_max = {gm.gamma_max:.4g}, {len(cs.edges)} of {cs.n_complete} links"
                + (f", range R = {max_range:g}" if max_range is not None else "")
                + f"): use gamma <= {gm.gamma_max:.3g}, or gamma auto") from exc
        raise DesignError(
            f"P1 on the allowed set ({len(cs.edges)} of {cs.n_complete} links"
            + (f", range R = {max_range:g}" if max_range is not None else "")
            + f", {len(cs.forbidden)} forbidden, {len(cs.required)} required) failed: {exc}"
        ) from exc
    lookup = dict(zip(design.edges, design.weights, strict=True))
    extra = {**design.extra, "restriction": cs.to_dict(),
             "required_weights": [[i, j, float(lookup[(i, j)])] for i, j in cs.required],
             "longest_link": max(float(np.linalg.norm(formation.positions[i]
                                                       - formation.positions[j]))
                                 for i, j in design.edges)}
    if gm is not None:
        extra.update(gamma_max=gm.gamma_max,
                     gamma_fraction=gamma_fraction if gamma == GAMMA_AUTO else None)
    return dataclasses.replace(design, method="p1-restricted",
                               params={**design.params, **cs.to_dict()}, extra=extra)
