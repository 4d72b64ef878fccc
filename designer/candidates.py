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
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass

import numpy as np

from rigidswarm.designer.p1 import design_sparse_stress
from rigidswarm.designer.problem import DEFAULT_BETA, DEFAULT_GAMMA, DEFAULT_PRUNE_TOL, DesignError
from rigidswarm.model.formations import Formation, augmented_configuration
from rigidswarm.model.stress import StressDesign, complete_graph_edges
from rigidswarm.wire.edges import Edge, normalise_edge


@dataclass(frozen=True)
class CandidateSet:
    """The allowed links A and the required links K ⊆ A (both sorted, i < j)."""

    edges: tuple[Edge, ...]
    required: tuple[Edge, ...]
    max_range: float | None
    forbidden: tuple[Edge, ...]
    n_complete: int

    def to_dict(self) -> dict:
        return {"n_allowed": len(self.edges), "n_complete": self.n_complete,
                "max_range": self.max_range, "forbidden": [list(e) for e in self.forbidden],
                "required": [list(e) for e in self.required]}


def _edge_list(edges: list | tuple, n: int, what: str) -> tuple[Edge, ...]:
    out = set()
    for e in edges:
        try:
            i, j = (int(v) for v in e)
        except (TypeError, ValueError):
            raise DesignError(f"{what} link {e!r} is not a pair of agent indices, e.g. (0, 3)"
                              ) from None
        if i == j or not (0 <= i < n and 0 <= j < n):
            raise DesignError(f"{what} link ({i}, {j}) must join two of the agents 0..{n - 1}")
        out.add(normalise_edge(i, j))
    return tuple(sorted(out))


def candidate_set(
    formation: Formation,
    max_range: float | None = None,
    forbidden: list | tuple = (),
    required: list | tuple = (),
) -> CandidateSet:
    """A = {links no longer than ``max_range``} minus ``forbidden``; ``required`` must lie in A."""
    n, pos = formation.n, formation.positions
    if max_range is not None and not (np.isfinite(max_range) and max_range > 0):
        raise DesignError(f"max range R = {max_range} must be a positive distance")
    forb = _edge_list(forbidden, n, "forbidden")
    req = _edge_list(required, n, "required")
    clash = sorted(set(forb) & set(req))
    if clash:
        raise DesignError(f"link {clash[0]} is both required and forbidden; drop one of the two")
    allowed = []
    for i, j in complete_graph_edges(n):
        length = float(np.linalg.norm(pos[i] - pos[j]))
        if (i, j) in forb:
            continue
        if max_range is not None and length > max_range * (1 + 1e-12):
            if (i, j) in req:
                raise DesignError(
                    f"required link ({i}, {j}) is {length:.4g} long, beyond the range R = "
                    f"{max_range:g}; raise R to at least {length:.4g} or drop the requirement"
                )
            continue
        allowed.append((i, j))
    return CandidateSet(tuple(allowed), req, max_range, forb, n * (n - 1) // 2)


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
    """Raise DesignError if some agent has fewer allowed links than any valid stress needs."""
    need = min_degrees(formation.positions)
    have = np.zeros(formation.n, dtype=int)
    for i, j in edges:
        have[i] += 1
        have[j] += 1
    short = [i for i in range(formation.n) if have[i] < need[i]]
    if short:
        i = short[0]
        raise DesignError(
            f"no valid stress exists on the allowed links: agent {i} has {have[i]} allowed "
            f"link(s) but needs at least {need[i]} (p_{i} must be an affine combination of its "
            f"neighbours; {len(short)} agent(s) short); raise the range or allow more links"
        )


def design_restricted(
    formation: Formation,
    max_range: float | None = None,
    forbidden: list | tuple = (),
    required: list | tuple = (),
    alpha: float | None = None,
    beta: float = DEFAULT_BETA,
    gamma: float = DEFAULT_GAMMA,
    polish: str = "project",
    prune_tol: float = DEFAULT_PRUNE_TOL,
) -> StressDesign:
    """P1 on the allowed set A with required links forced into the support (module doc)."""
    cs = candidate_set(formation, max_range, forbidden, required)
    check_degrees(formation, cs.edges)
    c = np.array([0.0 if e in set(cs.required) else 1.0 for e in cs.edges])
    try:
        design = design_sparse_stress(
            formation, alpha=alpha, beta=beta, gamma=gamma, candidates=cs.edges, polish=polish,
            prune_tol=prune_tol, l1_weights=c, keep_edges=cs.required,
        )
    except DesignError as exc:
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
    return dataclasses.replace(design, method="p1-restricted",
                               params={**design.params, **cs.to_dict()}, extra=extra)
