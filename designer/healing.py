"""Minimal-change re-design: heal a stress after a link or an agent is lost by keeping the
surviving links and changing as few as it must.

Every changed link is a new subscription and a transient for the whole swarm, so a re-design
should touch as little as possible. With S the links of the current design that survive (both
ends present, not dead), the heal is, in order:

1. **Re-weight S.** The fixed-support rate SDP (`designer.p1.maximise_rate_on_support`)

       max t   s.t.   tI ⪯ Ψ_S diag(ω) Ψ_Sᵀ ⪯ βI,   ω ∈ ker E_S          (eq. 10b–d on S)

   gives the fastest stress on S; S heals alone when t/β ≥ γ/β, the floor P1 itself
   guarantees (λ_{D+2} ≥ γ with λ_max ≤ β). No link changes.
2. **Add the fewest links.** Otherwise P1 (eq. 10) on S ∪ C (C: the other allowed pairs) with
   the sparsity costs c_e = 0 on S (surviving links are free) and c_e = 1 on C (one solve:
   re-weighting the costs as in `designer.reweighted` found no smaller sets on polygon-10 and
   cube and took 3× as long); then every added link whose removal keeps the fixed-support
   SDP above γ/β is dropped again (weakest first), and the rate SDP on the final support gives the weights.

Feasibility on a support only grows with the support (a new link may carry ω_e = 0), so an
exhaustive search over added sets of growing size (`fewest_additions_exhaustive`) gives the
exact minimum; it is the test oracle for small N.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rigidswarm.designer.p1 import design_sparse_stress, maximise_rate_on_support
from rigidswarm.designer.problem import DesignError, DesignParams, p1_data
from rigidswarm.model.formations import Formation, FormationError
from rigidswarm.model.stress import StressDesign, check_stress, design_from_weights, stress_matrix
from rigidswarm.wire.edges import Edge, normalise_edge


@dataclass(frozen=True)
class SupportRate:
    """The fastest stress on a fixed set of links: weights (None when none is valid) and its
    rate t = λ_{D+2}/λ_max (0 when none)."""

    edges: tuple[Edge, ...]
    weights: np.ndarray | None
    ratio: float


def support_rate(positions: np.ndarray, edges: Sequence[Edge]) -> SupportRate:
    """The fixed-support rate SDP (module doc, step 1) on ``edges``, checked as a stress.

    >>> from rigidswarm.model.formations import load_formation
    >>> p = load_formation("polygon-10").positions
    >>> support_rate(p, [(k, (k + 1) % 10) for k in range(10)]).ratio   # a cycle: no stress
    0.0
    """
    edges = tuple(normalise_edge(i, j) for i, j in edges)
    if not edges:
        return SupportRate(edges, None, 0.0)
    data = p1_data(positions, list(edges))
    w = maximise_rate_on_support(data, beta=1.0)
    if w is None:
        return SupportRate(edges, None, 0.0)
    verdict = check_stress(stress_matrix(data.n, edges, w), positions, edges)
    if not verdict.valid:
        return SupportRate(edges, None, 0.0)
    return SupportRate(edges, w, float(verdict.metrics.convergence_ratio))


@dataclass(frozen=True)
class HealPlan:
    """A healed support on the (sub-)formation's own indices: the surviving links (all kept),
    the added ones, its weights and rate, and how it was found."""

    kept: tuple[Edge, ...]
    added: tuple[Edge, ...]
    weights: np.ndarray
    ratio: float
    strategy: str  # "re-weight" | "add links"
    time_s: float

    @property
    def edges(self) -> tuple[Edge, ...]:
        return tuple(sorted((*self.kept, *self.added)))


def _weights_on(sr: SupportRate, edges: Sequence[Edge]) -> np.ndarray:
    assert sr.weights is not None
    lookup = dict(zip(sr.edges, sr.weights, strict=True))
    return np.array([lookup[e] for e in edges])


def can_carry_stress(positions: np.ndarray, edges: Sequence[Edge]) -> bool:
    """A cheap necessary condition for a valid stress on ``edges``: every agent i has a
    nonzero equilibrium Σ_j ω_ij (p_i − p_j) = 0 (eq. 4 at row i), i.e. its neighbour
    directions are linearly dependent. (Otherwise ω_ij = 0 on all of i's links: row i of Ω is
    zero and the rank is short.) In general position this is degree ≥ D + 1."""
    positions = np.asarray(positions, dtype=float)
    nbrs: dict[int, list[int]] = {i: [] for i in range(len(positions))}
    for i, j in edges:
        nbrs[i].append(j)
        nbrs[j].append(i)
    for i, js in nbrs.items():
        diffs = positions[js] - positions[i]
        if len(js) == 0 or np.linalg.matrix_rank(diffs, tol=1e-9) == len(js):
            return False
    return True


def plan_heal(formation: Formation, surviving: Sequence[Edge], candidates: Sequence[Edge],
              params: DesignParams) -> HealPlan:
    """Heal on ``formation`` keeping ``surviving`` and adding the fewest of ``candidates``
    (module doc). Raises DesignError when even all candidates carry no valid stress."""
    t0 = time.perf_counter()
    floor = params.gamma / params.beta
    kept = tuple(sorted({normalise_edge(i, j) for i, j in surviving}))
    sr = support_rate(formation.positions, kept) if can_carry_stress(formation.positions, kept) \
        else SupportRate(kept, None, 0.0)
    if sr.ratio >= floor:
        return HealPlan(kept, (), _weights_on(sr, kept), sr.ratio, "re-weight",
                        time.perf_counter() - t0)
    new = tuple(sorted({normalise_edge(i, j) for i, j in candidates} - set(kept)))
    pool = (*kept, *new)
    costs = np.array([0.0 if e in set(kept) else 1.0 for e in pool])
    design = design_sparse_stress(formation, alpha=params.alpha, beta=params.beta,
                                  gamma=params.gamma, candidates=pool, l1_weights=costs,
                                  keep_edges=kept)
    added = tuple(e for e in design.edges if e not in set(kept))
    # Drop every added link the others do not need (weakest first).
    strength = dict(zip(design.edges, np.abs(design.weights), strict=True))
    best = support_rate(formation.positions, (*kept, *added))
    if best.ratio < floor:
        raise DesignError(f"no valid stress with rate >= {floor:g} on the surviving and allowed "
                          "links; allow more links")
    # (One added link is needed: S alone failed.)
    for e in sorted(added, key=lambda e: strength.get(e, 0.0)) if len(added) > 1 else ():
        trial = tuple(a for a in added if a != e)
        if not can_carry_stress(formation.positions, (*kept, *trial)):
            continue
        sr = support_rate(formation.positions, (*kept, *trial))
        if sr.ratio >= floor:
            added, best = trial, sr
    edges = tuple(sorted((*kept, *added)))
    return HealPlan(kept, tuple(sorted(added)), _weights_on(best, edges), best.ratio,
                    "add links", time.perf_counter() - t0)


def fewest_additions_exhaustive(positions: np.ndarray, kept: Sequence[Edge],
                                candidates: Sequence[Edge], floor: float,
                                max_added: int) -> int | None:
    """The exact fewest links of ``candidates`` to add to ``kept`` so that the fixed-support
    SDP reaches ``floor`` (searching sets of size 0, 1, …, ``max_added``); None above that.
    Exponential: a test oracle for N ≤ 12."""
    kept = tuple(kept)
    new = [e for e in candidates if e not in set(kept)]
    for k in range(max_added + 1):
        for extra in itertools.combinations(new, k):
            if can_carry_stress(positions, (*kept, *extra)) and \
                    support_rate(positions, (*kept, *extra)).ratio >= floor:
                return k
    return None


def sub_formation(formation: Formation, agents: Sequence[int]) -> Formation:
    """The formation of ``agents`` (rows in ascending id order) with the leaders that remain.
    Raises DesignError saying why it is not a valid formation."""
    agents = sorted(int(i) for i in agents)
    index = {g: k for k, g in enumerate(agents)}
    leaders = tuple(index[g] for g in formation.leaders if g in index)
    if formation.leaders and not leaders:
        raise DesignError("every leader is gone: the maneuver has nobody to carry it")
    try:
        return Formation(f"{formation.name}[{len(agents)}]", formation.positions[agents], leaders)
    except FormationError as exc:
        raise DesignError(f"the remaining agents {agents} are not a valid formation: {exc}") \
            from None


def lift_design(formation: Formation, agents: Sequence[int], sub: StressDesign,
                extra: dict) -> StressDesign:
    """A design on `sub_formation` mapped back to global ids: an N×N stress with zero rows for
    absent agents (not re-normalised: λ_max of the sub-design is kept)."""
    agents = sorted(int(i) for i in agents)
    edges = [(agents[a], agents[b]) for a, b in sub.edges]
    return design_from_weights(
        formation, edges, sub.weights, method=sub.method, params=sub.params,
        solve_time_s=sub.solve_time_s, solver=sub.solver, normalise=False,
        extra={**sub.extra, **extra, "agents": agents, "sub_metrics": sub.metrics.to_dict()},
    )


def heal_design(formation: Formation, agents: Sequence[int], dead_links: set[Edge],
                previous: Sequence[Edge], params: DesignParams) -> StressDesign:
    """Minimal-change re-design over ``agents`` (global ids) without ``dead_links``, keeping the
    links of ``previous`` that survive (module doc). ``extra`` of the result holds ``added``,
    ``removed`` (the links of ``previous`` lost with a dead link or a gone agent; no surviving
    link is removed) and ``strategy``.

    Examples
    --------
    >>> from rigidswarm.model.formations import load_formation
    >>> from rigidswarm.designer.p1 import design_sparse_stress
    >>> f = load_formation("xiao-6")
    >>> d = design_sparse_stress(f)
    >>> healed = heal_design(f, range(6), {(0, 2)}, d.edges, DesignParams())
    >>> healed.check().valid, healed.extra["added"], healed.extra["removed"]
    (True, [], [[0, 2]])
    """
    agents = sorted(int(i) for i in agents)
    index = {g: k for k, g in enumerate(agents)}
    sub = sub_formation(formation, agents)
    dead = {normalise_edge(i, j) for i, j in dead_links}
    previous = [normalise_edge(i, j) for i, j in previous]
    surviving = [(index[i], index[j]) for i, j in previous
                 if i in index and j in index and (i, j) not in dead]
    lost = sorted(e for e in previous if e not in {(agents[a], agents[b]) for a, b in surviving})
    allowed = [(a, b) for a, b in itertools.combinations(range(len(agents)), 2)
               if (agents[a], agents[b]) not in dead]
    plan = plan_heal(sub, surviving, allowed, params)
    design = design_from_weights(sub, plan.edges, plan.weights, method="p1-heal",
                                 params={"gamma": params.gamma, "beta": params.beta},
                                 solve_time_s=plan.time_s,
                                 solver={"name": "fixed-support rate SDP via cvxpy"})
    return lift_design(formation, agents, design, {
        "strategy": plan.strategy, "removed": [list(e) for e in lost],
        "added": [[agents[a], agents[b]] for a, b in plan.added],
        "excluded": sorted(dead)})


def promote_leader(omega: np.ndarray, positions: np.ndarray,
                   leaders: Sequence[int]) -> int | None:
    """The follower to promote when ``leaders`` no longer affinely span ℝ^D: among the followers
    whose promotion raises the affine rank of the leaders, the one that leaves the largest
    λ_min(Ω_ff) (the leader–follower rate) for the remaining followers. None when the leaders
    already span ℝ^D or no follower raises the rank. Call it again until they span.

    >>> import numpy as np
    >>> from rigidswarm.model.formations import load_formation
    >>> from rigidswarm.designer.p1 import design_sparse_stress
    >>> d = design_sparse_stress(load_formation("xiao-6"))
    >>> promote_leader(d.omega, d.formation.positions, [0, 1]) in (2, 3, 4, 5)
    True
    """
    positions = np.asarray(positions, dtype=float)
    n, dim = positions.shape

    def affine_rank(idx: Sequence[int]) -> int:
        if not idx:
            return 0
        pbar = np.vstack([positions[list(idx)].T, np.ones(len(idx))])
        return int(np.linalg.matrix_rank(pbar, tol=1e-9 * max(1.0, float(np.abs(pbar).max()))))

    leaders = list(leaders)
    rank = affine_rank(leaders)
    if rank == dim + 1:
        return None
    best, best_rate = None, -np.inf
    for f in range(n):
        if f in leaders or affine_rank([*leaders, f]) <= rank:
            continue
        rest = [i for i in range(n) if i not in leaders and i != f]
        rate = float(np.linalg.eigvalsh(omega[np.ix_(rest, rest)])[0]) if rest else 0.0
        if rate > best_rate:
            best, best_rate = f, rate
    return best
