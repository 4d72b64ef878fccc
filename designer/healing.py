"""Minimal-change re-design: heal a stress after a link or an agent is lost by keeping the
surviving links and changing as few as it must.

Every changed link is a new subscription and a transient for the whole swarm, so a re-design
should touch as little as possible. With S the links of the current design that survive (both
ends present, not dead), the heal is, in order:

1. **Re-weight S.** The fixed-support rate SDP

       max t   s.t.   tI ⪯ Ψ_S diag(ω) Ψ_Sᵀ ⪯ βI,   ω ∈ ker E_S          (eq. 9b–d on S)

   gives the fastest stress on S; S heals alone when its rate reaches the floor, HEAL_RATE_SHARE
   (80 %) of the reference rate: the rate of the design from scratch this epoch descends from
   (carried through heals as ``extra["rate_reference"]``; γ/β, what P1 guarantees, when none
   is given). A heal so keeps most of what a re-design from scratch would fly, and adds no link
   that neither validity nor that rate needs. Up to K = N − D − 1 = DIRECT_MAX_DIM it is
   handed to Clarabel directly as an SDP in ω = B z, B a basis of ker E_S
   (`designer.small_sdp`, ~1 ms; cvxpy's canonicalisation made it 6–17 ms); above, the
   rank-one interior-point method of designer/conic.py solves it (`_rate_on`). No link
   changes. For a leader-aware epoch, a re-weighting that holds the followers' rate
   (λ_min(Ω_ff)/λ_max ≥ `follower_floor_of`, the objective the epoch was designed for) is
   tried first.
2. **Add the fewest links.** Otherwise P1 (eq. 9) on S ∪ C (C: the other allowed pairs) with
   the sparsity costs c_e = 0 on S (surviving links are free), c_e = 1 on C, α at
   HEAL_ALPHA_SHARE of P1's (its −αψᵀω term pays for links: at P1's own α one cut of
   random:20:2 kept 7 new links, at 0.3 α 2) and γ raised to the floor's (γ/β ≥ floor: P1's
   support then reaches it), solved by Clarabel directly up to K = DIRECT_MAX_DIM
   (`designer.small_sdp.costed_p1`, 2–8 ms where the IPM takes 13–30), by the fast path above;
   then P1's new links, strongest first, until the fixed-support SDP reaches the floor, and
   every one the others do not need dropped again, weakest first: each link left is needed.
   A subset is solved once, none that fails the cheap necessary tests (every agent's
   neighbour directions dependent; the stress space reaching rank N − D − 1), and no prefix
   whose last link no equilibrium stress weighs (`carries_stress`: its stress space, hence its
   failed rate, is the prefix's before).

Feasibility on a support only grows with the support (a new link may carry ω_e = 0), so an
exhaustive search over added sets of growing size (`fewest_additions_exhaustive`) gives the
exact minimum; it is the test oracle for small N.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from rigidswarm.designer.p1 import designer_threads, drop_zeroed, project_to_equilibrium, prune_mask
from rigidswarm.designer.p1_fast import solve_p1_fast, solve_subset
from rigidswarm.designer.problem import (
    DEFAULT_GAMMA_FF_GAIN,
    GAMMA_AUTO,
    DesignError,
    DesignParams,
    FollowerBlock,
    P1Data,
    p1_data,
    recommended_alpha,
    validate_hyperparameters,
)
from rigidswarm.designer.small_sdp import costed_p1, max_rate
from rigidswarm.model.formations import Formation, FormationError, affine_rank
from rigidswarm.model.stress import (
    StressDesign,
    check_stress,
    design_from_weights,
    follower_lambda_min,
    stress_matrix,
)
from rigidswarm.wire.edges import Edge, normalise_edge

RATE_COST = 1e-6  # c_e of the rate SDP: keeps |ω| ≤ t bounded, negligible against the rate t
RATE_TOL = 1e-9
# Up to this K = N − D − 1 Clarabel on the rate SDP in ker E_S (`designer.small_sdp`) is faster
# than the rank-one IPM (ms, load 5–7: 0.7–1.1 vs 6–9 at K = 5–7; 22 vs 27 at K = 17; 133 vs 36
# at K = 27, 8100 vs 85 at K = 47: its cone data is dense, r × K²)
DIRECT_MAX_DIM = 12
HEAL_ALPHA_SHARE = 0.3  # α of the costed P1, as a share of α (fewer new links, module doc)
HEAL_RATE_SHARE = 0.8  # a heal's floor: this share of the reference rate (module doc)
STRESS_TOL = 1e-8  # relative residual below which a link's equilibrium column is in range E_S
RANK_TOL = 1e-9  # relative eigenvalue tolerance of the generic-rank test (`stress_rank_reachable`)


@dataclass(frozen=True)
class SupportRate:
    """The fastest stress on a fixed set of links: weights (None when none is valid) and its
    rate t = λ_{D+2}/λ_max (0 when none)."""

    edges: tuple[Edge, ...]
    weights: np.ndarray | None
    ratio: float


@dataclass(frozen=True, eq=False)
class _RateSolve:
    """The rate SDP on ``mask`` of a candidate pool."""

    rate: SupportRate
    solved: bool = True  # False: a cheap necessary test rejected the support, no SDP was solved


def _stress_space(data: P1Data, mask: np.ndarray) -> np.ndarray | None:
    """An orthonormal basis B of ker E_S (the equilibrium stresses on the links ``mask``), or
    None when a cheap necessary test (`can_carry_stress`, `stress_rank_reachable`) shows that
    no valid stress lives there."""
    edges = [e for e, k in zip(data.edges, mask, strict=True) if k]
    if not edges or not can_carry_stress(data.positions, edges):
        return None
    basis = scipy.linalg.null_space(data.e[:, mask], rcond=1e-10)
    return basis if stress_rank_reachable(data, mask, basis) else None


def _grams(vectors: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """G_r = V diag(b_r) Vᵀ for every column b_r of ``basis`` (V: the links' vectors ψ_e or φ_e)."""
    return np.einsum("ke,er,le->rkl", vectors, basis, vectors)


def _checked(data: P1Data, mask: np.ndarray, w: np.ndarray) -> tuple[SupportRate, np.ndarray] | None:
    """The weights ``w`` on ``mask`` as a SupportRate with Ω, when they are a valid stress."""
    edges = tuple(e for e, k in zip(data.edges, mask, strict=True) if k)
    omega = stress_matrix(data.n, edges, w)
    verdict = check_stress(omega, data.positions, edges)
    if not verdict.valid:
        return None
    return SupportRate(edges, w, float(verdict.metrics.convergence_ratio)), omega


def _rate_on(data: P1Data, mask: np.ndarray) -> _RateSolve:
    """The fixed-support rate SDP (module doc, step 1) on the links ``mask`` of ``data``. Up to
    K = N − D − 1 = DIRECT_MAX_DIM it is the SDP in ω = B z, B a basis of ker E_S, solved by
    Clarabel (`designer.small_sdp.max_rate`). Above, the rank-one interior-point method
    (designer/conic.py) solves it as the elastic problem

        min s  s.t.  Ψ_S diag(ω) Ψ_Sᵀ ⪰ (1 − s) I,  Ψ_S diag(ω) Ψ_Sᵀ ⪯ I,  E_S ω = 0

    (t = 1 − s, β = 1; P1's restricted problem with α = 0, γ = β, ρ = 1 and a negligible L1
    cost). A support that fails a cheap necessary test (`_stress_space`) is not solved."""
    edges = tuple(e for e, k in zip(data.edges, mask, strict=True) if k)
    none = SupportRate(edges, None, 0.0)
    basis = _stress_space(data, mask)
    if basis is None:
        return _RateSolve(none, solved=False)
    if data.q.shape[1] <= DIRECT_MAX_DIM:
        sol = max_rate(_grams(data.psi_matrix[:, mask], basis), 1.0)
        if sol is None:
            return _RateSolve(none)
        w = basis @ sol.z  # in ker E_S by construction
    else:
        res, _ = solve_subset(data, mask, 0.0, 1.0, 1.0, np.full(data.m, RATE_COST), 1.0, RATE_TOL)
        if 1.0 - res.s <= RATE_TOL:
            return _RateSolve(none)
        w = project_to_equilibrium(data.e[:, mask], res.w)
    checked = _checked(data, mask, w)
    return _RateSolve(none if checked is None else checked[0])


def carries_stress(data: P1Data, mask: np.ndarray, k: int) -> bool:
    """Whether some equilibrium stress on the links ``mask`` ∪ {k} weighs link k: E_k ∈ range E_S
    (then E_S ω = −E_k ω_k has a solution). Otherwise every stress there has ω_k = 0: the stress
    space, and so the rate SDP's answer, is that of ``mask`` alone.

    >>> from rigidswarm.model.formations import load_formation
    >>> p = load_formation("polygon-10").positions
    >>> cycle = [(i, (i + 1) % 10) for i in range(10)]
    >>> data = p1_data(p, sorted([*cycle, (0, 5)]))
    >>> carries_stress(data, np.arange(data.m) != data.edges.index((0, 5)), data.edges.index((0, 5)))
    False
    """
    e_s, e_k = data.e[:, mask], data.e[:, k]
    x, *_ = np.linalg.lstsq(e_s, e_k, rcond=None)
    return bool(np.linalg.norm(e_s @ x - e_k) <= STRESS_TOL * np.linalg.norm(e_k))


def stress_rank_reachable(data: P1Data, mask: np.ndarray, basis: np.ndarray | None = None) -> bool:
    """A cheap necessary condition for a stress of rank N − D − 1 on the links ``mask``: the
    largest rank of Ψ_S diag(ω) Ψ_Sᵀ over the stress space ω ∈ ker E_S is K = N − D − 1.

    The rank of a matrix pencil Σ_r z_r G_r is, for almost every z, its largest over all z, so
    one seeded random ω of ker E_S decides it (an eigen-decomposition of size K instead of an
    SDP). False also when ker E_S = {0} (no equilibrium stress at all). ``basis``: an
    orthonormal basis of ker E_S, when the caller has one."""
    if basis is None:
        basis = scipy.linalg.null_space(data.e[:, mask], rcond=1e-10)
    if basis.shape[1] == 0:
        return False
    omega = basis @ np.random.default_rng(0).standard_normal(basis.shape[1])
    psi = data.psi_matrix[:, mask]
    eig = np.abs(np.linalg.eigvalsh((psi * omega) @ psi.T))
    return bool(eig.min() > RANK_TOL * eig.max())


def _follower_rate_on(data: P1Data, mask: np.ndarray, followers: Sequence[int],
                      leaders: Sequence[int]) -> tuple[SupportRate, float]:
    """The leader-aware rate SDP on the links ``mask``: max t s.t. tI ⪯ Ω_ff, 0 ⪯ Ψ_S diag(ω) Ψ_Sᵀ
    ⪯ I, ω ∈ ker E_S, checked as a stress. Returns the support's rate λ_{D+2}/λ_max and its
    followers' λ_min(Ω_ff)/λ_max (both 0 when no valid stress, or not solved). Up to K =
    DIRECT_MAX_DIM it is `designer.small_sdp.max_rate` with the followers' rows of B̄; above,
    with D + 1 leaders, the rank-one IPM's elastic problem t = 1 − s (as `_rate_on`; Ω_ff ≻ 0
    then keeps Ω a stress, designer/conic.py). With more leaders above K = DIRECT_MAX_DIM it is
    not solved: the dense SDP took 238 s at N = 100 (K = 97, a swarm's heal after a cut), and
    the heal goes on by the rate alone."""
    edges = tuple(e for e, k in zip(data.edges, mask, strict=True) if k)
    none = SupportRate(edges, None, 0.0), 0.0
    basis = _stress_space(data, mask)
    if basis is None:
        return none
    if data.q.shape[1] <= DIRECT_MAX_DIM:
        sol = max_rate(_grams(data.psi_matrix[:, mask], basis), 1.0,
                       _grams(data.incidence[np.ix_(list(followers), np.flatnonzero(mask))],
                              basis))
        w = None if sol is None else basis @ sol.z
    elif len(leaders) == data.dim + 1:
        res, _ = solve_subset(data, mask, 0.0, 1.0, 0.0, np.full(data.m, RATE_COST), 1.0,
                              RATE_TOL, FollowerBlock(tuple(followers), 1.0))
        w = None if 1.0 - res.s <= RATE_TOL else project_to_equilibrium(data.e[:, mask], res.w)
    else:
        return none
    checked = None if w is None else _checked(data, mask, w)
    if checked is None:
        return none
    rate, omega = checked
    return rate, follower_lambda_min(omega, leaders) / float(np.linalg.eigvalsh(omega)[-1])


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
    with designer_threads():
        return _rate_on(p1_data(positions, list(edges)), np.ones(len(edges), dtype=bool)).rate


@dataclass(frozen=True)
class HealPlan:
    """A healed support on the (sub-)formation's own indices: the surviving links (all kept),
    the added ones, its weights and rate, how it was found and how many SDPs that took."""

    kept: tuple[Edge, ...]
    added: tuple[Edge, ...]
    weights: np.ndarray
    ratio: float
    strategy: str  # "re-weight" | "re-weight (followers)" | "add links"
    time_s: float
    sdps: int  # rate SDPs and P1 solves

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


def require_numeric_gamma(params: DesignParams, caller: str) -> None:
    """DesignError for γ = "auto": a heal's floor γ/β needs a number (the service designs
    afresh at "auto")."""
    if params.gamma == GAMMA_AUTO:
        raise DesignError(f"{caller} needs a numeric gamma, not 'auto': give the γ the "
                          "previous design used (its params['gamma'])")


def plan_heal(formation: Formation, surviving: Sequence[Edge], candidates: Sequence[Edge],
              params: DesignParams, floor: float | None = None,
              follower_floor: float | None = None) -> HealPlan:
    """Heal on ``formation`` keeping ``surviving`` and adding the fewest of ``candidates``
    (module doc). ``floor``: the least rate λ_{D+2}/λ_max a heal must reach (default
    HEAL_RATE_SHARE × γ/β). ``follower_floor`` (a leader-aware epoch, `follower_floor_of`): a
    re-weighting of ``surviving`` is accepted first when its followers' λ_min(Ω_ff)/λ_max
    reaches it. Raises DesignError when even all candidates carry no valid stress."""
    require_numeric_gamma(params, "plan_heal")
    with designer_threads():
        return _plan_heal(formation, surviving, candidates, params,
                          HEAL_RATE_SHARE * params.gamma / params.beta if floor is None
                          else floor, follower_floor)


def _costed_strengths(data: P1Data, n_kept: int, alpha: float, params: DesignParams,
                      floor: float) -> np.ndarray:
    """|ω_e| of the costed P1 of step 2 on every candidate of ``data`` (0 off its support): P1
    (eq. 9) at sparsity weight ``alpha``, γ/β at least ``floor`` (so that its support reaches
    the floor), with c_e = 0 on the first ``n_kept`` links (the
    surviving ones, never pruned) and 1 on the others, solved on the fast path
    (`designer.p1_fast.solve_p1_fast`) on the pool's own data; then pruned and projected onto
    ker E_S as `designer.p1.finish_design` does (the order of the strengths decides the forward
    pass). Only the support and the order are used, so the rest of a full design (its check
    and metrics) is not computed: every support tried is solved and checked by the rate SDP."""
    gamma = max(params.gamma / params.beta, floor)
    validate_hyperparameters(alpha, 1.0, gamma)
    costs = np.r_[np.zeros(n_kept), np.ones(data.m - n_kept)]
    # solved at β = 1 (P1 is homogeneous, and only the support and order are used): the
    # solvers' tolerances are absolute (`designer.p1._design_sparse_stress`)
    raw = costed_p1(data.psi_matrix, data.psi, data.e, alpha, 1.0, gamma, costs) \
        if data.q.shape[1] <= DIRECT_MAX_DIM else None
    if raw is None:  # above DIRECT_MAX_DIM, or Clarabel ended without a solution
        sol = solve_p1_fast(data, alpha, 1.0, gamma, costs)
        raw = sol.weights if sol.status in ("optimal", "optimal_inaccurate") else None
    if raw is None or not np.all(np.isfinite(raw)):
        raise DesignError(f"the heal's costed P1 at rate >= {gamma:.3g} found no answer (the "
                          "surviving and allowed links may reach no such rate); re-design from "
                          "scratch")
    kept = np.arange(data.m) < n_kept
    mask = prune_mask(raw) | kept
    keep, w = drop_zeroed(data.e[:, mask], project_to_equilibrium(data.e[:, mask], raw[mask]),
                          kept[mask])
    mask[np.flatnonzero(mask)[~keep]] = False
    strength = np.zeros(data.m)
    strength[mask] = np.abs(w)
    return strength


@dataclass
class _Search:
    """The rate SDP on subsets of one candidate pool (the first ``n_kept`` links always in),
    counting the solves. A subset already solved is not solved again (the backward pruning
    would otherwise re-try the forward pass's last failing prefix)."""

    data: P1Data
    n_kept: int
    sdps: int = 0
    solved: dict[bytes, _RateSolve] = field(default_factory=dict)

    def rate(self, mask: np.ndarray) -> _RateSolve:
        known = self.solved.get(mask.tobytes())
        if known is not None:
            return known
        self.solved[mask.tobytes()] = result = _rate_on(self.data, mask)
        self.sdps += result.solved
        return result

    def fewest(self, params: DesignParams, alpha: float,
               floor: float) -> tuple[np.ndarray, _RateSolve]:
        """Step 2 of the module doc at sparsity weight ``alpha``: the costed P1 on the pool, then
        every added link the others do not need dropped, weakest first."""
        pool = self.data.edges
        strength = dict(zip(pool, _costed_strengths(self.data, self.n_kept, alpha, params,
                                                    floor), strict=True))
        self.sdps += 1
        added = [k for k in range(self.n_kept, len(pool)) if strength[pool[k]] > 0]
        mask = np.zeros(len(pool), dtype=bool)
        mask[:self.n_kept] = True
        # Forward: P1's new links, strongest first, until they heal (a link no stress weighs
        # leaves the failed SDP of the prefix before as it was); then backward: drop every one
        # the others do not need, weakest first (S alone failed, so one stays).
        best = None
        for count, k in enumerate(sorted(added, key=lambda k: -strength[pool[k]]), start=1):
            weighed = carries_stress(self.data, mask, k)
            mask[k] = True
            if count < len(added) and weighed and (trial := self.rate(mask)).rate.ratio >= floor:
                best = trial
                break
        chosen = np.flatnonzero(mask[self.n_kept:]) + self.n_kept
        for k in sorted(chosen, key=lambda k: strength[pool[k]]):
            if mask[self.n_kept:].sum() == 1:
                break
            mask[k] = False
            trial = self.rate(mask)
            if trial.rate.ratio >= floor:
                best = trial
            else:
                mask[k] = True
        best = best or self.rate(mask)
        if best.rate.ratio < floor:
            raise DesignError(f"no valid stress with rate >= {floor:g} on the surviving and "
                              "allowed links; allow more links")
        return mask, best


def _plan_heal(formation: Formation, surviving: Sequence[Edge], candidates: Sequence[Edge],
               params: DesignParams, floor: float, follower_floor: float | None) -> HealPlan:
    t0 = time.perf_counter()
    kept = tuple(sorted({normalise_edge(i, j) for i, j in surviving}))
    new = tuple(sorted({normalise_edge(i, j) for i, j in candidates} - set(kept)))
    search = _Search(p1_data(formation.positions, [*kept, *new]), len(kept))
    mask = np.zeros(len(kept) + len(new), dtype=bool)
    mask[:len(kept)] = True
    if follower_floor is not None and formation.leaders_span():
        held, rate_ff = _follower_rate_on(search.data, mask, formation.followers,
                                          formation.leaders)
        search.sdps += 1
        if held.weights is not None and rate_ff >= follower_floor:
            return HealPlan(kept, (), _weights_on(held, kept), held.ratio, "re-weight (followers)",
                            time.perf_counter() - t0, search.sdps)
    best = search.rate(mask)
    strategy = "re-weight"
    if best.rate.ratio < floor:
        alpha = recommended_alpha(search.data) if params.alpha is None else params.alpha
        mask, best = search.fewest(params, HEAL_ALPHA_SHARE * alpha, floor)
        strategy = "add links"
    edges = tuple(e for e, k in zip(search.data.edges, mask, strict=True) if k)
    return HealPlan(kept, tuple(sorted(edges[len(kept):])), _weights_on(best.rate, sorted(edges)),
                    best.rate.ratio, strategy, time.perf_counter() - t0, search.sdps)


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


def heal_or_scratch(formation: Formation, agents: Sequence[int], dead_links: set[Edge],
                    previous: StressDesign, params: DesignParams,
                    scratch: Callable[[], StressDesign]) -> tuple[StressDesign, str]:
    """The minimal-change re-design of ``previous`` (`heal_design` at its `rate_reference` and
    `follower_floor_of`), else the design from scratch ``scratch()``. When the floor of the
    reference before the change is out of reach (e.g. a symmetric formation whose cut leaves
    far less than it had: cube 0.9 → 0.19), the heal is tried again at the scratch design's own
    rate, the one HEAL_RATE_SHARE is of, and taken when it changes fewer links. Returns the
    design and a note on how it was found ("" for a heal at the first try)."""
    try:
        return heal_design(formation, agents, dead_links, previous.edges, params,
                           rate_reference(previous), follower_floor_of(previous)), ""
    except DesignError as exc:
        first = str(exc)
    fresh = scratch()
    try:
        healed = heal_design(formation, agents, dead_links, previous.edges, params,
                             rate_reference(fresh), follower_floor_of(previous))
    except DesignError:
        return fresh, f"minimal-change re-design failed ({first}); designed from scratch"
    kept = set(previous.edges)
    if len(kept ^ set(healed.edges)) <= len(kept ^ set(fresh.edges)):
        return healed, (f"minimal-change re-design at the scratch design's rate "
                        f"{rate_reference(fresh):.3g} (the previous floor was out of reach)")
    return fresh, f"minimal-change re-design changes more links than from scratch ({first})"


def rate_reference(design: StressDesign) -> float:
    """The reference rate a heal of ``design`` keeps HEAL_RATE_SHARE of: the one its own heal
    kept (``extra["rate_reference"]``), else its own λ_{D+2}/λ_max (a design from scratch), so
    that heals upon heals do not drift down by 0.8 each."""
    if "rate_reference" in design.extra:
        return float(design.extra["rate_reference"])
    return float(design.extra.get("sub_metrics", design.metrics.to_dict())["convergence_ratio"])


def follower_floor_of(design: StressDesign) -> float | None:
    """The followers' floor a heal of the leader-aware ``design`` must hold (None for a design
    of the formation objective): λ_min(Ω_ff)/λ_max ≥ γ_ff / DEFAULT_GAMMA_FF_GAIN, the followers'
    rate of the plain P1 that the leader-aware design multiplied by the gain (`designer.p1`,
    objective "followers"; below it when γ_ff fell back to less), or the design's own when
    lower. Carried on by every heal."""
    if design.params.get("objective") != "followers" or "gamma_ff" not in design.params:
        return None
    m = design.extra.get("sub_metrics", design.metrics.to_dict())
    own = (m.get("follower_lambda_min") or 0.0) / m["lambda_max"]
    target = float(design.params["gamma_ff"]) / DEFAULT_GAMMA_FF_GAIN
    return min(target, own) if own > 0 else target


def heal_design(formation: Formation, agents: Sequence[int], dead_links: set[Edge],
                previous: Sequence[Edge], params: DesignParams,
                reference_rate: float | None = None,
                follower_floor: float | None = None) -> StressDesign:
    """Minimal-change re-design over ``agents`` (global ids) without ``dead_links``, keeping the
    links of ``previous`` that survive (module doc). The heal reaches λ_{D+2}/λ_max ≥
    HEAL_RATE_SHARE × ``reference_rate``: the rate of the design from scratch ``previous``
    descends from (`rate_reference`; default γ/β, what P1 guarantees), and adds no link that
    neither validity nor that floor needs. With ``follower_floor`` (that of a leader-aware
    ``previous``, `follower_floor_of`) a re-weighting that holds the followers' rate
    λ_min(Ω_ff)/λ_max ≥ ``follower_floor`` is accepted first. ``extra`` of the result holds
    ``added``, ``removed`` (the links of ``previous`` lost with a dead link or a gone agent; no
    surviving link is removed), ``strategy`` and ``rate_reference`` (for the next heal).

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
    require_numeric_gamma(params, "heal_design")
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
    reference = params.gamma / params.beta if reference_rate is None else reference_rate
    plan = plan_heal(sub, surviving, allowed, params, HEAL_RATE_SHARE * reference,
                     follower_floor)
    carried = {} if follower_floor is None else \
        {"objective": "followers", "gamma_ff": follower_floor * DEFAULT_GAMMA_FF_GAIN}
    design = design_from_weights(sub, plan.edges, plan.weights, method="p1-heal",
                                 params={"gamma": params.gamma, "beta": params.beta, **carried},
                                 solve_time_s=plan.time_s,
                                 solver={"name": "fixed-support rate SDP (rank-one IPM)",
                                         "sdps": plan.sdps})
    return lift_design(formation, agents, design, {
        "strategy": plan.strategy, "rate_reference": reference,
        "removed": [list(e) for e in lost],
        "added": [[agents[a], agents[b]] for a, b in plan.added],
        "excluded": sorted(dead)})


def promote_leader(omega: np.ndarray, positions: np.ndarray,
                   leaders: Sequence[int]) -> int | None:
    """The follower to promote when ``leaders`` no longer affinely span ℝ^D: among the followers
    whose promotion raises the affine rank of the leaders, the one that leaves the largest
    λ_min(Ω_ff) (the leader–follower rate) for the remaining followers. None when the leaders
    already span ℝ^D or no follower raises the rank. Call it again until they span.

    Parameters
    ----------
    omega : (N, N) array
        The stress over the agents still alive (rows and columns of the dead ones removed).
    positions : (N, D) array
        Their target positions, in the same order.
    leaders : sequence of int
        The leaders left, as indices into ``positions``.

    Examples
    --------
    >>> import numpy as np
    >>> from rigidswarm.model.formations import load_formation
    >>> from rigidswarm.designer.p1 import design_sparse_stress
    >>> d = design_sparse_stress(load_formation("xiao-6"))
    >>> promote_leader(d.omega, d.formation.positions, [0, 1]) in (2, 3, 4, 5)
    True
    """
    positions = np.asarray(positions, dtype=float)
    n, dim = positions.shape

    def rank_of(idx: Sequence[int]) -> int:
        return affine_rank(positions[list(idx)])

    leaders = list(leaders)
    rank = rank_of(leaders)
    if rank == dim + 1:
        return None
    best, best_rate = None, -np.inf
    for f in range(n):
        if f in leaders or rank_of([*leaders, f]) <= rank:
            continue
        rest = [i for i in range(n) if i not in leaders and i != f]
        rate = float(np.linalg.eigvalsh(omega[np.ix_(rest, rest)])[0]) if rest else 0.0
        if rate > best_rate:
            best, best_rate = f, rate
    return best
