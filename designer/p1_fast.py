"""The fast path for P1: column generation over the candidate links with a certified optimum.

P1 (designer/p1.py, paper eq. 9) in its two-small-LMI form

    minimise   Σ_e c_e |ω_e| − α ψᵀω   s.t.   γI ⪯ Ψ diag(ω) Ψᵀ ⪯ βI,   E ω = 0

has the Lagrange dual (X₁, X₂ ⪰ 0 of size N−D−1, y for E ω = 0)

    maximise   γ tr X₁ − β tr X₂   s.t.   |g_e| ≤ c_e  for every candidate e,
    g_e = α ψ_e + ψ_eᵀ (X₁ − X₂) ψ_e − (Eᵀ y)_e                          (reduced cost of e).

Column generation: solve P1 on a subset S of the candidates (designer/conic.py, an interior-point
method on the rank-one structure, with an elastic variable so that every S is feasible); read
(X₁, X₂, y) off the restricted dual; compute g_e for *every* candidate; add the links with
|g_e| ≥ c_e (violated or tight) to S; repeat. When no link is added, (ω, X₁, X₂, y) is a
primal–dual pair of the full problem: ω is feasible (zero off S), the dual is feasible on every
candidate, so the duality gap bounds the sub-optimality: the answer is certified optimal on the
complete graph (or the given candidate set). The leader-aware design (``FollowerBlock``: γ_ff I ⪯ Ω_ff
instead of P1's γ, which becomes a floor) has the same structure with one more rank-one cone, so
the same column generation and certificate apply with g_e gaining φ_eᵀ X_ff φ_e. Tight links
are added as well as violated ones, so S ends up holding every link of the optimal face and the
interior-point answer has the same (maximal) support as a solve on all candidates.

Practicalities (measured on random and symmetric formations, N ≤ 200): the first S joins every
agent to its 6·D nearest and 3 farthest candidates (optimal supports are mostly short links plus
a few of the longest; at N = 200 the support holds links up to the ~37th nearest); intermediate
masters are solved to 1e-5, the last to 1e-9; after every round, links with no weight and
|g_e| < (1 − 1e-5) c_e leave S (at most 3 times each). Many zero-weight links are nearly tight
(at N = 200, ~1000 with 0.998 ≤ |g_e| < 1): keeping them (a 0.998 threshold) made S 1.8× the
support and each late iteration about 2× slower, while dropping them cost no extra rounds. At
most |S| (and at least 2N) links enter per round, the most violated first. Warm-starting a master
from an early iterate of the previous one did not save iterations, nor did solving the early
masters (many links entering) to 1e-3.

The leader-aware design (docs/leaders.md) starts from the final S of the P1 solve behind its
default γ_ff (``initial``, P1's ``master``), or with γ_ff given from the nearest and farthest
links, and in both cases from the links at the leaders too (`leader_links`: over random:50/100,
2-D and 3-D, seeds 1–3, the time with γ_ff given fell from a median 1.78× P1's to 1.26×, and
the default's from 2.23× to 2.05×, its P1 solve included). It lets at most half of |S| enter a
round, and counts a link as carrying no weight below DROP_WEIGHT·γ_ff/β of max|ω|: its rates are
10⁻⁴–10⁻² of λ_max, so links with 10⁻⁴ of the largest weight can carry the followers' rate;
dropping them (the P1 rule) emptied S of any rate (ω = 0, s = γ_ff) and 8–23 rounds followed;
only links far from tight (FAR_SLACK) leave by P1's DROP_WEIGHT.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rigidswarm.designer.conic import ConicResult, Links, follower_links, solve_restricted
from rigidswarm.designer.problem import FollowerBlock, P1Data, P1Solution, l1_costs

SOLVER_NAME = "rigidswarm column generation + rank-one IPM"
FULL_SOLVE_MAX_EDGES = 400  # up to this many candidates solve on all at once (a 26-agent 3-D tile,
# 325 candidates: 0.46 s in one solve against 0.70 s by column generation)
ELASTIC_PENALTY = 1e3  # ρ: price of relaxing γ; exact once ρ > tr X₁ at the optimum
ELASTIC_PENALTY_MAX = 1e7  # s > 0 at this price (with no link entering): P1 is infeasible
PENALTY_REFERENCE_GAMMA = 0.1  # ρ is for bounds of this size; a smaller γ_ff scales it up
TIGHT_TOL = 1e-6  # a link with |g_e| ≥ (1 − TIGHT_TOL) c_e joins S
CERT_TOL = 1e-7  # certificate: relative dual infeasibility and gap below this → "optimal"
ROW_RANK_TOL = 1e-10
INITIAL_NEAR = 6  # the first candidate set: 6·D nearest ...
INITIAL_FAR = 3  # ... and 3 farthest candidate neighbours of every agent
ROUND_TOL = 1e-5  # accuracy of the intermediate master solves (enough to rank the links)
FINAL_TOL = 1e-9  # accuracy of the last master solve
# A feasible answer whose duality gap and dual infeasibility are within this is usable
# (``optimal_inaccurate``) even where the interior-point method stalled short of ROUND_TOL:
# Clarabel's reduced accuracy (its reduced_tol_feas). A 120-agent heart outline (points on one
# curve) ended its leader-aware masters feasible at gaps of 2–6e-5, was called failed three times
# and fell back to P1 after 72 s
REDUCED_TOL = 1e-4
FEW_ENTERING = 0.01  # when fewer links than this fraction of |S| enter, solve to FINAL_TOL next
# ``stop_entering`` also waits until at most this many times its fraction of |S| would leave: a
# first master of 494 links, 6 entering and 304 leaving, had 10.7 % less than P1's follower rate
# (random:50:2:seed=2, support 190); at 1x, N = 100 masters ran one more round for nothing (14 of
# 540 leaving at random:100:2, rate −0.07 % either way; the default's time 1.8x → 2.2x P1's)
STOP_LEAVING_FACTOR = 5.0
DROP_WEIGHT = 1e-4  # a link with |ω_e| below this fraction of max|ω| ...
DROP_SLACK = 1e-5  # ... and |g_e| < (1 − DROP_SLACK) c_e leaves S
# A link far from tight (|g_e| < (1 − FAR_SLACK) c_e) with |ω_e| below DROP_WEIGHT of max|ω|
# leaves the leader-aware masters too: at the optimum a link that carries weight is tight, and in
# the ROUND_TOL masters of random:100:3:seed=3 the links this far off carried at most 2.75e-5 of
# max|ω| (500–650 of ~1000 per master); dropping them cut that design's IPM work by 34 %
# (2e-2…5e-2 alike; 1e-2 cost rounds). For P1 (scale 1) the DROP_SLACK rule already covers them
FAR_SLACK = 3e-2
MAX_DROPS = 3
SETTLE_ELASTIC = 1e-2  # settle only an elastic s above this fraction of γ_ff (else raise ρ)
ENTER_FRACTION = 1.0  # per round at most this fraction of |S| (and at least 2N) links enter
# ... half of it for the leader-aware design: its early masters price with an elastic dual
# (s > 0, tr X_ff = ρ) under which thousands of links look violated; taking all the masters
# grew to ~2x the support (measured: 12–20 % less IPM work at random:50–100 with half)
FOLLOWER_ENTER_FRACTION = 0.5


@dataclass(frozen=True)
class Certificate:
    """Optimality certificate of a P1 answer on all candidates of its P1Data (JSON-friendly)."""

    primal_objective: float
    dual_objective: float  # γ tr X₁ − β tr X₂: a lower bound when the dual is feasible
    duality_gap: float  # primal − dual, relative to 1 + |primal|
    dual_infeasibility: float  # max_e (|g_e| − c_e)₊ / (1 + max c) over every candidate
    dual_psd_min_eig: float  # min(λ_min X₁, λ_min X₂) (≥ 0 by construction)
    lambda_min_minus_gamma: float  # λ_min(Ψ diag ω Ψᵀ) − γ (≥ 0: feasible)
    beta_minus_lambda_max: float  # β − λ_max(Ψ diag ω Ψᵀ) (≥ 0: feasible)
    equilibrium_residual: float  # ‖E ω‖ / (‖E‖_F ‖ω‖)
    elastic: float  # s of the relaxation (0: the γ bound holds unrelaxed)
    follower_lambda_min_minus_gamma_ff: float = 0.0  # λ_min(Ω_ff) − γ_ff (leader-aware design)

    @property
    def primal_feasible(self) -> bool:
        """ω meets every constraint of P1 (to CERT_TOL), whatever the dual."""
        return bool(
            self.lambda_min_minus_gamma >= -CERT_TOL and self.beta_minus_lambda_max >= -CERT_TOL
            and self.equilibrium_residual <= CERT_TOL and self.elastic <= CERT_TOL
            and self.follower_lambda_min_minus_gamma_ff >= -CERT_TOL
        )

    def within(self, tol: float) -> bool:
        """Feasible, with duality gap and dual infeasibility at most ``tol``."""
        return self.primal_feasible and self.duality_gap <= tol and self.dual_infeasibility <= tol

    @property
    def optimal(self) -> bool:
        return self.within(CERT_TOL)

    def to_dict(self) -> dict[str, Any]:
        return {**self.__dict__, "optimal": self.optimal}


@dataclass(frozen=True, eq=False)
class FastP1Solution(P1Solution):
    """P1Solution plus the dual (X₁, X₂, y of E ω = 0 on all candidates) behind the certificate."""

    x1: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    x2: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    y: np.ndarray = field(default_factory=lambda: np.zeros(0))
    x_ff: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # of Ω_ff ⪰ γ_ff I
    master: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))  # the final S


def reduced_costs(data: P1Data, alpha: float, x1: np.ndarray, x2: np.ndarray,
                  y: np.ndarray, block: FollowerBlock | None = None,
                  x_ff: np.ndarray | None = None) -> np.ndarray:
    """g_e = α ψ_e + ψ_eᵀ (X₁ − X₂) ψ_e − (Eᵀ y)_e for every candidate e of ``data``, plus
    φ_eᵀ X_ff φ_e for the leader-aware design (``block``)."""
    links = _links(data)
    g = alpha * data.psi + links.quad_diag(x1 - x2) - data.e.T @ y
    if block is not None and x_ff is not None:
        g += follower_links(links, np.array(block.followers)).quad_diag(x_ff)
    return g


def _links(data: P1Data, idx: np.ndarray | None = None) -> Links:
    """The candidates of ``data`` (those in ``idx``) as ψ_e = Q[i] − Q[j] for e = (i, j)."""
    ends = np.array(data.edges, dtype=int).reshape(-1, 2)
    if idx is not None:
        ends = ends[idx]
    return Links(data.q, ends[:, 0], ends[:, 1])


def certify(data: P1Data, alpha: float, beta: float, gamma: float, c: np.ndarray,
            w: np.ndarray, x1: np.ndarray, x2: np.ndarray, y: np.ndarray,
            elastic: float = 0.0, block: FollowerBlock | None = None,
            x_ff: np.ndarray | None = None) -> Certificate:
    """Primal feasibility, dual feasibility on every candidate and the duality gap of (ω; X, y)
    (with ``block``: of the leader-aware design, whose dual adds γ_ff tr X_ff)."""
    links = _links(data)
    gram = links.congruence(w)
    eig = np.linalg.eigvalsh(gram)
    g = reduced_costs(data, alpha, x1, x2, y, block, x_ff)
    primal = float(c @ np.abs(w) - alpha * data.psi @ w)
    dual = float(gamma * np.trace(x1) - beta * np.trace(x2))
    ff_slack = 0.0
    if block is not None and x_ff is not None:
        dual += block.gamma_ff * float(np.trace(x_ff))
        ff = follower_links(links, np.array(block.followers)).congruence(w)
        ff_slack = float(np.linalg.eigvalsh(ff)[0] - block.gamma_ff)
    e_norm = float(np.linalg.norm(data.e)) * max(float(np.linalg.norm(w)), 1e-300)
    return Certificate(
        primal_objective=primal,
        dual_objective=dual,
        duality_gap=(primal - dual) / (1.0 + abs(primal)),
        dual_infeasibility=float(np.max(np.maximum(np.abs(g) - c, 0.0), initial=0.0))
        / (1.0 + float(np.max(c, initial=0.0))),
        dual_psd_min_eig=float(min(np.linalg.eigvalsh(x1)[0], np.linalg.eigvalsh(x2)[0])),
        lambda_min_minus_gamma=float(eig[0] - gamma),
        beta_minus_lambda_max=float(beta - eig[-1]),
        equilibrium_residual=float(np.linalg.norm(data.e @ w)) / e_norm,
        elastic=float(elastic),
        follower_lambda_min_minus_gamma_ff=ff_slack,
    )


def initial_links(data: P1Data, near: int, far: int, among: np.ndarray | None = None
                  ) -> np.ndarray:
    """Mask of the candidates that join each agent to its ``near`` nearest and ``far`` farthest
    candidate neighbours (those in the mask ``among``, default all): optimal supports are mostly
    short links plus a few of the longest."""
    ends = np.array(data.edges).reshape(-1, 2)
    length = np.linalg.norm(data.positions[ends[:, 0]] - data.positions[ends[:, 1]], axis=1)
    mask = np.zeros(data.m, dtype=bool)
    pool = np.ones(data.m, dtype=bool) if among is None else among
    for agent in range(data.n):
        mine = np.flatnonzero(pool & ((ends[:, 0] == agent) | (ends[:, 1] == agent)))
        order = mine[np.argsort(length[mine], kind="stable")]
        mask[order[:near]] = True
        mask[order[::-1][:far]] = True
    return mask


def leader_links(data: P1Data, followers: tuple[int, ...]) -> np.ndarray:
    """Mask of the candidates between two leaders and, of those between a leader and a
    follower, each agent's D + 1 shortest and its longest (`initial_links` over them): every
    follower joined to its D + 1 nearest leaders and its farthest (with D + 1 leaders: every
    link at a leader).
    A leader–follower link adds ω_e to one diagonal entry of Ω_ff only (φ_e = ±e_follower):
    leader-aware optima are full of them (random:100:3 with leaders 0–3: 146 of its 404 links,
    against 33 of P1's 485), while the nearest and farthest links of each agent hold few. With 8
    leaders at random:100:3:seed=1, 85 % of the leader–follower links of the optimum were to
    one of the follower's D + 1 nearest leaders and 8 % to its farthest; with 20 at random:100:2,
    every follower's 12 nearest and 3 farthest made a first master of 1752 links and a design of
    8.3 s, D + 1 and 1 one of 892 links and 5.3 s (7.1 s with no leader links). Without the
    links between the leaders, which balance the leaders' own equilibrium, the first master at
    random:100:2 took 35 iterations instead of 25 and the column generation 7 rounds, not 4."""
    ends = np.array(data.edges).reshape(-1, 2)
    led = ~np.isin(ends, np.asarray(followers, dtype=int))
    between = led.all(axis=1)
    return between | initial_links(data, data.dim + 1, 1, among=led.any(axis=1) & ~between)


def row_basis(e: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """E = U Σ Vᵀ cut to its numerical rank (σ > ROW_RANK_TOL σ_max): (U_r, σ_r, V_rᵀ), whose
    rows V_rᵀ are an orthonormal basis of E's row space (F ω = 0 ⟺ E ω = 0)."""
    u, sv, vt = np.linalg.svd(e, full_matrices=False)
    rank = int(np.sum(sv > ROW_RANK_TOL * max(float(sv[0]) if sv.size else 0.0, 1e-300)))
    return u[:, :rank], sv[:rank], vt[:rank]


def solve_subset(data: P1Data, mask: np.ndarray, alpha: float, beta: float, gamma: float,
                  c: np.ndarray, rho: float, tol: float,
                  block: FollowerBlock | None = None, start: ConicResult | None = None
                  ) -> tuple[ConicResult, np.ndarray]:
    """P1 on the candidates in ``mask``; returns the restricted result and y for the full E
    (``start``: the answer on the same ``mask`` at a looser ``tol``, continued)."""
    idx = np.flatnonzero(mask)
    u, sv, f = row_basis(data.e[:, idx])
    links = _links(data, idx)
    res = solve_restricted(
        links, data.psi[idx], f, c[idx], alpha, beta, gamma, rho, tol,
        followers=None if block is None else follower_links(links, np.array(block.followers)),
        gamma_ff=0.0 if block is None else block.gamma_ff, start=start)
    # F = Σ⁻¹Uᵀ E_S on the kept rows, so Fᵀy = E_Sᵀ (U Σ⁻¹ y): the multiplier of E ω = 0 itself
    y_full = u @ (res.y / sv)
    return res, y_full


def next_support(mask: np.ndarray, drops: np.ndarray, w: np.ndarray, slack: np.ndarray,
                 enter: np.ndarray, c: np.ndarray, n: int, scale: float, fraction: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The next master's links S (a mask over the candidates) and each link's drop count, from
    S = ``mask``, its weights ``w``, every link's ``slack`` |g_e| − (1 − TIGHT_TOL) c_e and the
    links that may ``enter`` (slack ≥ 0, off S). A link of S that carries no weight (below
    DROP_WEIGHT · ``scale`` of max|ω|; ``scale`` γ_ff/β for the leader-aware design: links
    with γ_ff/β of the largest weight can carry all the followers' rate, and dropping them at
    random:100:3, γ_ff ≈ 2e-4 β, emptied S of any rate) and is far from entering (slack <
    −DROP_SLACK c_e) leaves, and so does one below DROP_WEIGHT of max|ω| with slack <
    −FAR_SLACK c_e, at most MAX_DROPS times; then the most violated enter, at most
    ``fraction`` of |S| (and at least 2n): S stays small."""
    w_abs = np.zeros(mask.size)
    w_abs[mask] = np.abs(w)
    top = w_abs.max()
    light = w_abs <= DROP_WEIGHT * top
    unused = (w_abs <= DROP_WEIGHT * scale * top) & (slack < -DROP_SLACK * c)
    drop = mask & (drops < MAX_DROPS) & (unused | (light & (slack < -FAR_SLACK * c)))
    mask = mask & ~drop
    limit = max(int(fraction * mask.sum()), 2 * n)
    mask[enter[np.argsort(-slack[enter], kind="stable")[:limit]]] = True
    return mask, drops + drop


def solution_status(cert: Certificate, res: ConicResult, settled: bool) -> str:
    """The status of the last master ``res`` with certificate ``cert`` (``settled``: no link
    entered after it): ``infeasible`` (even the elastic optimum relaxes γ: s > 0), ``optimal``
    (certified), ``optimal_inaccurate`` (a master that stalled short of FINAL_TOL, by round-off
    that depends on the BLAS thread count, still leaves a feasible ω within REDUCED_TOL of
    optimal: usable) or ``failed``."""
    if res.s > CERT_TOL and settled:
        return "infeasible"
    if cert.optimal:
        return "optimal"
    return "optimal_inaccurate" if res.converged or cert.within(REDUCED_TOL) else "failed"


def solve_p1_fast(
    data: P1Data,
    alpha: float,
    beta: float,
    gamma: float,
    l1_weights: np.ndarray | None = None,
    progress: Callable[[str], None] | None = None,
    max_rounds: int = 40,
    full_solve_max_edges: int = FULL_SOLVE_MAX_EDGES,
    block: FollowerBlock | None = None,
    initial: np.ndarray | None = None,
    settle: Callable[[float, float], float] | None = None,
    final_tol: float = FINAL_TOL,
    stop_entering: float = 0.0,
) -> FastP1Solution:
    """Solve P1 on all candidates of ``data`` by column generation (module doc); the answer
    carries its certificate in ``info["certificate"]`` and the dual in ``x1, x2, y``. Up to
    ``full_solve_max_edges`` candidates are solved in one go; ``progress`` gets a line a round.
    With ``block`` it solves the leader-aware design instead: γ_ff I ⪯ Ω_ff(ω) is added and γ is
    the floor on Ψ diag(ω) Ψᵀ (designer/conic.py); the dual X_ff is in ``x_ff``. ``initial``
    (a mask over the candidates, e.g. the final S of a related design, ``master``) is the first
    S instead of the nearest and farthest links; with ``block``, `leader_links` join either.

    ``settle`` (with ``block``, for a default γ_ff): once the elastic answer keeps s > 0, γ_ff − s
    is a rate the followers reach on S at the price ρ (tr X_ff = ρ), hence on all candidates
    (with the leader links in S, close to what all reach: at random:100:2:seed=3, s was 0.00232
    on the first S and on the next, 47 % larger, alike); γ_ff (and the floor alike) becomes
    ``settle(γ_ff, γ_ff − s)`` (< γ_ff − s, where the penalty is exact) and the column
    generation goes on from the same S, instead of raising ρ and repricing every link at the new
    dual scale. The bounds used are in ``info["gamma_ff"]`` and ``info["gamma"]``; the
    certificate is that of the final problem. ``final_tol`` is the accuracy of the last master
    (ROUND_TOL: an answer good to ~1e-5, status ``optimal_inaccurate``, skipping the polish).
    ``stop_entering`` > 0 ends the column generation once at most that fraction of |S| would
    enter and at most STOP_LEAVING_FACTOR times it leave (the answer on S,
    ``optimal_inaccurate``: for a rate and a first master, not the optimum). A master solved
    again on the same links and problem, to ``final_tol`` after the round that found no link to
    enter, continues that round's interior-point path."""
    t0 = time.perf_counter()
    c = l1_costs(l1_weights, data.m)
    if data.m <= full_solve_max_edges:
        mask = np.ones(data.m, dtype=bool)
    else:
        mask = (np.asarray(initial, dtype=bool).copy() if initial is not None
                else initial_links(data, INITIAL_NEAR * data.dim, INITIAL_FAR))
        if block is not None:
            mask |= leader_links(data, block.followers)
    # the duals (tr X₁) grow with the objective's coefficients c and αψ: so must ρ (at α = 1e9
    # the unscaled ρ relaxed γ and called a feasible P1 infeasible)
    rho_scale = max(1.0, float(np.max(c)), alpha * float(np.max(data.psi)))
    if block is not None:  # a unit of a small γ_ff costs more L1: price s alike
        rho_scale *= max(1.0, PENALTY_REFERENCE_GAMMA / block.gamma_ff)
    rho = ELASTIC_PENALTY * rho_scale
    enter = np.zeros(0, dtype=int)
    rounds: list[dict[str, Any]] = []
    iterations = 0
    tol = final_tol if mask.all() else max(ROUND_TOL, final_tol)
    drops = np.zeros(data.m, dtype=int)  # a link leaves S at most MAX_DROPS times (no cycling)
    res: ConicResult | None = None
    solved, problem = mask, None
    for _ in range(max_rounds):
        tr = time.perf_counter()
        # the same links and problem, only a tighter tol: continue the last path (P1 at
        # random:100:2, leader-aware: the final 627-link master took 31 iterations afresh)
        same = np.array_equal(mask, solved) and problem == (gamma, rho, block)
        solved, problem = mask.copy(), (gamma, rho, block)
        res, y = solve_subset(data, solved, alpha, beta, gamma, c, rho, tol, block,
                              start=res if same else None)
        iterations += res.iterations
        g = reduced_costs(data, alpha, res.x1, res.x2, y, block, res.x_ff)
        slack = np.abs(g) - (1.0 - TIGHT_TOL) * c
        enter = np.flatnonzero(~mask & (slack >= 0))
        log = {"links": int(mask.sum()), "iterations": res.iterations, "tol": tol,
               "objective": res.primal_objective, "elastic": res.s,
               "entering": int(enter.size), "time_s": time.perf_counter() - tr}
        rounds.append(log)
        if progress is not None:
            progress(f"P1 round {len(rounds)}: {log['links']} links, {log['iterations']} "
                     f"iterations (tol {tol:.0e}), objective {log['objective']:.9g}, "
                     f"{enter.size} links enter ({time.perf_counter() - t0:.1f} s)")
        if settle is not None and block is not None and res.s > SETTLE_ELASTIC * block.gamma_ff:
            # γ_ff − s is reached on S at the price ρ, so on all candidates too
            goal = settle(block.gamma_ff, block.gamma_ff - res.s)
            gamma *= goal / block.gamma_ff
            block = FollowerBlock(block.followers, goal)
            settle = None
            continue
        if enter.size == 0:
            if res.s > CERT_TOL and rho < ELASTIC_PENALTY_MAX * rho_scale:
                rho *= 100.0  # the penalty may not be exact: the γ bound is still relaxed
                continue
            if tol > final_tol:
                tol = final_tol  # the support is found: now solve to full accuracy on it
                continue
            break
        mask, drops = next_support(solved, drops, res.w, slack, enter, c, data.n,
                                   1.0 if block is None else min(1.0, block.gamma_ff / beta),
                                   ENTER_FRACTION if block is None else FOLLOWER_ENTER_FRACTION)
        leaving = np.count_nonzero(solved & ~mask) / STOP_LEAVING_FACTOR
        if max(enter.size, leaving) <= stop_entering * solved.sum():
            break  # S is close enough for the caller's purpose (a rate, a first master)
        if enter.size <= FEW_ENTERING * mask.sum():
            tol = final_tol  # S is nearly complete: the next solve is likely the last
    w = np.zeros(data.m)
    w[solved] = res.w
    cert = certify(data, alpha, beta, gamma, c, w, res.x1, res.x2, y, res.s, block, res.x_ff)
    info = {} if block is None else {"gamma": gamma, "gamma_ff": block.gamma_ff}
    return FastP1Solution(
        weights=w,
        objective=cert.primal_objective,
        status=solution_status(cert, res, settled=enter.size == 0),
        solver=SOLVER_NAME,
        solve_time_s=time.perf_counter() - t0,
        info={"iterations": iterations, "rounds": len(rounds), "master_links": int(solved.sum()),
              "certificate": cert.to_dict(), "round_log": rounds, **info},
        x1=res.x1, x2=res.x2, y=y, x_ff=res.x_ff, master=solved,
    )
