"""Sparse stress design by the convex SDP P1 of Li, Leus & Rajan (Section III, eq. 9):

    minimise_ω   c ∘ |ω| summed − α ψᵀω                 (9a; c = 1: the L1 norm)
    subject to   Ψ diag(ω) Ψᵀ − γ I ⪰ 0                  (9b)
                 ‖B̄ diag(ω) B̄ᵀ‖₂ ≤ β                     (9c)
                 E ω = 0                                  (9d, eq. 7)

with Q an orthonormal basis of ker P̄, Ψ = QᵀB̄, ψ = diag(ΨᵀΨ) (eq. 8), B̄ the incidence matrix
of the candidate graph (complete by default) and E as in eq. (7). Defaults β = 1, γ = 0.1 and
α = 1/‖ψ‖∞ (the upper end of the sparse range, eq. 11).

Solver paths (all give the same optimum):
- ``fast`` (default): column generation over the candidate links with a rank-one interior-point
  method, certified optimal on all candidates by its dual (designer/p1_fast.py).
- ``plain``: the paper's formulation as its code writes it: an explicit spectral-norm constraint
  on the N×N matrix Ω (a 2N×2N LMI). Reference only; cost grows like N^6.
- ``lmi``: since Ew = 0 puts the range of Ω in span Q, ‖Ω‖₂ ≤ β ⇔ Ψ diag(ω) Ψᵀ ⪯ βI: two LMIs of
  size N−D−1.

After the solve, weights below ``prune_tol``·max|ω| are dropped and the design is *polished* on
the support S so that P is an exact equilibrium again (pruning alone breaks eq. 4):
- ``project``: ω_S ← orthogonal projection of ω_S onto ker E_S (keeps P1's weights);
- ``rate``: maximise λ_{D+2} subject to ‖Ω‖₂ ≤ β on S, parametrised in ker E_S (raises the
  convergence rate on the same links);
- ``none``: deliver the pruned weights as they are (the paper's code; may fail `check`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
import warnings
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from rigidswarm.designer.p1_fast import REDUCED_TOL, ROUND_TOL, FastP1Solution, solve_p1_fast
from rigidswarm.designer.problem import (
    DEFAULT_BETA,
    DEFAULT_GAMMA,
    DEFAULT_GAMMA_FF_GAIN,
    DEFAULT_PRUNE_TOL,
    FALLBACK_REACH,
    FALLBACK_TRIES,
    FOLLOWER_FLOOR,
    GAMMA_AUTO,
    OBJECTIVES,
    POLISH_MODES,
    SOLVER_PATHS,
    DesignError,
    FollowerBlock,
    P1Data,
    P1Solution,
    edge_list,
    l1_costs,
    p1_data,
    real_number,
    recommended_alpha,
    validate_hyperparameters,
)
from rigidswarm.model.formations import Formation, as_formation
from rigidswarm.model.stress import (
    StressDesign,
    check_stress,
    design_from_weights,
    follower_lambda_min,
    null_residual,
    stress_matrix,
    stress_metrics,
)
from rigidswarm.wire.edges import Edge

# BLAS threads for a design of N agents. One thread was faster at every size measured: the
# default (2 on these machines) took 4.0x, 6.0x and 2.1x as long at N = 50, 100, 200 on a quiet
# machine (issue 14) and 14x, 15x at N = 30, 50 under load 9.7 (OpenBLAS threads spin-wait
# for a core; the fast path's matrices are at most N x N). Cluster designs solve N <= 100.
BLAS_THREADS = 1
# P1 with β/γ above this is solved with β capped at this many γ first (`solve_capped`): the
# solvers' absolute tolerances cannot resolve a wider spread (measured, random:10 at β = 1:
# γ = 1e-9 gave the complete graph, 45 links, "optimal", against 25 at every γ/β from 1e-6 to
# 0.1 once capped; the cvxpy path was already off at γ/β = 1e-3: 33 links)
BOUND_RATIO_CAP = 100.0
CAP_MARGIN = 1e-6  # λ_max of the capped answer this far below the cap: the cap is inactive
# The P1 solve behind the default γ_ff stops at ROUND_TOL (its 1e-9 polish skipped) once fewer
# than PRECEDING_STOP_ENTERING of its master's links would enter (and few leave: `solve_p1_fast`;
# its last rounds change little but cost ~0.2 s each at N = 100): its follower rate is then that
# of the exact P1 design within −0.34 % … +0.63 % (measured at random:20/50/100, 2-D and 3-D,
# seeds 1–3; stopping on a first master that loses most of its links gave −10.7 %). The base is
# raised by BASE_RATE_MARGIN so that the default still gives at least DEFAULT_GAMMA_FF_GAIN / 1.5
# times P1's exact rate
PRECEDING_STOP_ENTERING = 0.02
BASE_RATE_MARGIN = 5e-3


@contextlib.contextmanager
def designer_threads() -> Iterator[None]:
    """Limit BLAS/OpenMP to `BLAS_THREADS` for the duration (threadpoolctl), so that the CLI,
    the Python API and the service run at the benchmark's speed without environment variables."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=BLAS_THREADS):
        yield


def solve_cvxpy(problem: Any, solver: str, fix: str = "") -> None:
    """Solve; an inaccurate answer shows in ``problem.status`` ("optimal_inaccurate"), which
    every caller checks and every delivered design is verified, so cvxpy's warning is muted.
    A solver failure is a DesignError, with ``fix`` when the caller has one to offer (the
    baselines and the polish have no other solver to switch to)."""
    import cvxpy as cp

    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            problem.solve(solver=solver)
    except cp.error.SolverError as exc:
        raise DesignError(f"the solver {solver} failed ({exc})" + (f"; {fix}" if fix else "")) \
            from exc


def solve_p1_cvxpy(
    data: P1Data,
    alpha: float,
    beta: float,
    gamma: float,
    path: str = "lmi",
    l1_weights: np.ndarray | None = None,
    solver: str = "CLARABEL",
    block: FollowerBlock | None = None,
) -> P1Solution:
    """Solve P1 with cvxpy; ``path`` selects the spectral-norm constraint (see module doc).
    With ``block``, the leader-aware design: γ_ff I ⪯ Ω_ff is added (γ is then a floor)."""
    import cvxpy as cp

    c = l1_costs(l1_weights, data.m)
    w = cp.Variable(data.m)
    k = data.q.shape[1]
    gram = data.psi_matrix @ cp.diag(w) @ data.psi_matrix.T
    cons = [gram >> gamma * np.eye(k), data.e @ w == 0]
    if block is not None:
        b_ff = data.incidence[list(block.followers)]
        cons.append(b_ff @ cp.diag(w) @ b_ff.T >> block.gamma_ff * np.eye(b_ff.shape[0]))
    if path == "plain":
        cons.append(cp.sigma_max(data.incidence @ cp.diag(w) @ data.incidence.T) <= beta)
    elif path == "lmi":
        cons.append(gram << beta * np.eye(k))
    else:
        raise DesignError(f"unknown solver path {path!r}; choose one of {SOLVER_PATHS}")
    prob = cp.Problem(cp.Minimize(c @ cp.abs(w) - alpha * data.psi @ w), cons)
    t0 = time.perf_counter()
    other = "plain" if path == "lmi" else "lmi"
    solve_cvxpy(prob, solver, f"try --solver-path fast (the default) or {other}")
    elapsed = time.perf_counter() - t0
    stats = prob.solver_stats
    return P1Solution(
        weights=np.asarray(w.value, dtype=float)
        if w.value is not None
        else np.full(data.m, np.nan),
        objective=float(prob.value) if prob.value is not None else float("nan"),
        status=str(prob.status),
        solver=f"{solver} via cvxpy ({path})",
        solve_time_s=elapsed,
        info={"iterations": getattr(stats, "num_iters", None)},
    )


def solve_capped(solve_at: Callable[[float, float], P1Solution], data: P1Data, beta: float,
                 gamma: float) -> P1Solution:
    """P1 at β/γ > BOUND_RATIO_CAP: first with β replaced by cap = BOUND_RATIO_CAP·γ (solved at
    β = 1, its weights scaled back). Where that answer keeps λ_max below the cap, the cap is
    inactive and (P1 being convex) it is P1's optimum at the true β too; else, or when the capped
    problem is not solved, P1 is solved at the true β. ``solve_at(β, γ)`` solves P1."""
    cap = BOUND_RATIO_CAP * gamma
    sol = solve_at(1.0, 1.0 / BOUND_RATIO_CAP)
    if sol.status in ("optimal", "optimal_inaccurate") and np.all(np.isfinite(sol.weights)):
        top = float(np.linalg.eigvalsh((data.psi_matrix * sol.weights) @ data.psi_matrix.T)[-1])
        if top < 1.0 - CAP_MARGIN:
            return dataclasses.replace(sol, weights=sol.weights * cap,
                                       objective=sol.objective * cap,
                                       info={**sol.info, "beta_capped_at_gammas": BOUND_RATIO_CAP})
    return solve_at(beta, gamma)


def _raise_for_status(sol: P1Solution, gamma: float, beta: float, restricted: P1Data | None,
                      bound: str = "gamma", unit: float = 1.0) -> None:
    """DesignError unless ``sol`` is usable; ``bound`` names the lower bound (gamma, gamma_ff);
    ``restricted``: the data of a design on allowed links only (None: the complete graph).
    ``gamma`` and ``beta`` are those solved (β = 1); the messages give them times ``unit``, the
    caller's β."""
    problem = "P1" if bound == "gamma" else "the leader-aware design"
    if sol.status in ("infeasible", "infeasible_inaccurate"):
        if restricted is not None:
            more = "allow more links (larger range, fewer forbidden or failed pairs)"
            if bound == "gamma":  # what the links allow at all decides the fix
                from rigidswarm.designer.range import gamma_max

                reach = gamma_max(restricted.positions, restricted.edges, beta)
                gamma, beta, reach_max = gamma * unit, beta * unit, reach.gamma_max * unit
                if not reach.admits_stress:
                    raise DesignError(
                        f"no stress of rank N − D − 1 exists on the {len(restricted.edges)} "
                        f"allowed links, at any gamma: they cannot hold the formation; {more}")
                raise DesignError(
                    f"no valid stress exists on the allowed links with gamma = {gamma:g}, beta "
                    f"= {beta:g}: they allow at most gamma = {reach_max:.3g}; lower gamma "
                    f"below that or {more}")
            gamma, beta = gamma * unit, beta * unit
            raise DesignError(
                f"no valid stress exists on the allowed links with {bound} = {gamma:g}, beta = "
                f"{beta:g}: {more} or lower {bound}"
            )
        raise DesignError(
            f"{problem} is infeasible with {bound} = {gamma * unit:g}, beta = {beta * unit:g}; "
            f"lower {bound} "
            "or raise beta"
        )
    if sol.status not in ("optimal", "optimal_inaccurate") or not np.all(np.isfinite(sol.weights)):
        raise DesignError(
            f"the solver ended with status {sol.status!r} and no usable answer; rescale the "
            "formation (coordinates of order 1), loosen gamma/beta, or try --solver-path plain"
        )


def prune_mask(weights: np.ndarray, rel_tol: float = DEFAULT_PRUNE_TOL) -> np.ndarray:
    """Support of ω: |ω_e| > rel_tol · max|ω| (relative, because weights scale with β)."""
    weights = np.asarray(weights, dtype=float)
    return np.abs(weights) > rel_tol * max(float(np.abs(weights).max(initial=0.0)), 1e-300)


def project_to_equilibrium(e_support: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Orthogonal projection of ω_S onto ker E_S, so that Ω P̄ᵀ = 0 holds to round-off."""
    basis = scipy.linalg.null_space(e_support, rcond=1e-10)
    return basis @ (basis.T @ weights)


def drop_zeroed(e_support: np.ndarray, weights: np.ndarray, kept: np.ndarray,
                prune_tol: float = DEFAULT_PRUNE_TOL) -> tuple[np.ndarray, np.ndarray]:
    """After a polish or projection on a support: the links it drove to zero (below
    ``prune_tol``, `prune_mask`) are not needed. Returns the mask of the links that stay (the
    ``kept`` ones always) and ω on them, projected again onto ker E of those links."""
    keep = prune_mask(weights, prune_tol) | kept
    if keep.all():
        return keep, weights
    return keep, project_to_equilibrium(e_support[:, keep], weights[keep])


def maximise_rate_on_support(
    data: P1Data, beta: float, solver: str = "CLARABEL", block: FollowerBlock | None = None,
    duals: dict[str, np.ndarray] | None = None,
) -> np.ndarray | None:
    """max t s.t. tI ⪯ Ψ_S diag(ω) Ψ_Sᵀ ⪯ βI, ω ∈ ker E_S (all edges of ``data``): the fastest
    stress on the given links, λ_{D+2}/λ_max ≥ t/β. None when the support carries no stress.
    With ``block``: max t s.t. tI ⪯ Ω_ff, Ψ_S diag(ω) Ψ_Sᵀ ⪰ 0 (the followers' rate).
    ``duals`` (a dict, without ``block``) receives the multipliers X₁ of the lower and X₂ of the
    upper LMI as ``"lower"`` and ``"upper"`` (K × K)."""
    import cvxpy as cp

    basis = scipy.linalg.null_space(data.e, rcond=1e-10)
    if basis.shape[1] == 0:
        return None
    z = cp.Variable(basis.shape[1])
    t = cp.Variable()
    k = data.q.shape[1]
    # Ψ diag(basis z) Ψᵀ = Σ_r z_r G_r with constant G_r: far cheaper for cvxpy to canonicalise
    # than a diag() of an affine expression.
    grams = np.einsum("ke,er,le->rkl", data.psi_matrix, basis, data.psi_matrix)
    gram = cp.reshape(grams.reshape(len(grams), -1).T @ z, (k, k), order="C")
    if block is None:
        cons = [gram >> t * np.eye(k)]
    else:
        b_ff = data.incidence[list(block.followers)]
        nf = b_ff.shape[0]
        grams_ff = np.einsum("ke,er,le->rkl", b_ff, basis, b_ff)
        gram_ff = cp.reshape(grams_ff.reshape(len(grams_ff), -1).T @ z, (nf, nf), order="C")
        cons = [gram >> 0, gram_ff >> t * np.eye(nf)]
    upper = gram << beta * np.eye(k)
    prob = cp.Problem(cp.Maximize(t), [*cons, upper])
    solve_cvxpy(prob, solver)
    if z.value is None or prob.status not in ("optimal", "optimal_inaccurate") or t.value <= 0:
        return None
    if duals is not None and block is None:
        duals["lower"], duals["upper"] = np.asarray(cons[0].dual_value), np.asarray(upper.dual_value)
    return basis @ np.asarray(z.value)


def polish_support(
    data: P1Data,
    weights: np.ndarray,
    mode: str = "project",
    beta: float = DEFAULT_BETA,
    block: FollowerBlock | None = None,
) -> np.ndarray | None:
    """Make ω_S (weights on every edge of ``data``) an exact equilibrium; see module doc."""
    if mode == "none":
        return weights
    if mode == "project":
        return project_to_equilibrium(data.e, weights)
    if mode == "rate":
        polished = maximise_rate_on_support(data, beta, block=block)
        return None if polished is None else project_to_equilibrium(data.e, polished)
    raise DesignError(f"unknown polish mode {mode!r}; choose one of {POLISH_MODES}")


# When the links pruning keeps carry no valid stress, pruning retries this much finer, down to
# the fast path's zeros (≈1e-12 relative): near-coincident agents need weights ~1e-7 of the
# largest to balance a short link (measured: clusters 1e-6 apart, leader-aware design). Tenfold
# steps: such pairs were valid at 1e-8 with 29 links where steps of 1e-3 kept 38 at 1e-9, and a
# leader-aware answer at random:100:3:seed=3 (from a smaller elastic price) 389 at 1e-7 against
# 924 at 1e-9, most of those below 1e-7 of the largest weight; the rates alike.
PRUNE_RETRY_FACTOR = 0.1
PRUNE_TOL_FLOOR = 1e-12


def prune_tolerances(prune_tol: float) -> list[float]:
    """``prune_tol``, then finer by PRUNE_RETRY_FACTOR while above PRUNE_TOL_FLOOR.

    >>> prune_tolerances(1e-6)
    [1e-06, 1e-07, 1e-08, 1e-09, 1e-10, 1e-11, 1e-12]
    """
    out = [prune_tol]
    while out[-1] * PRUNE_RETRY_FACTOR >= PRUNE_TOL_FLOOR * (1 - 1e-9):
        out.append(float(f"{out[-1] * PRUNE_RETRY_FACTOR:.3g}"))
    return out


# An inaccurate answer (a stalled interior-point method, ``optimal_inaccurate``) leaves its zero
# weights at about its accuracy, not at the fast path's ~1e-12: pruning there first, kept when
# the rate the design is for loses at most COARSE_PRUNE_RATE_LOSS, dropped links that carried
# nothing (a 30-agent heart outline's leader-aware design: 92 links for 129, at one rate)
COARSE_PRUNE_RATE_LOSS = 0.01


def coarse_prune_tol(sol: P1Solution, prune_tol: float) -> float | None:
    """The power of ten at or above the accuracy of an ``optimal_inaccurate`` fast-path answer
    (its certificate's larger of |duality gap| and dual infeasibility), at most REDUCED_TOL;
    None when that is not above ``prune_tol`` or the answer carries no certificate."""
    cert = sol.info.get("certificate")
    if sol.status != "optimal_inaccurate" or not cert:
        return None
    accuracy = max(abs(cert["duality_gap"]), cert["dual_infeasibility"])
    tol = min(10.0 ** math.ceil(math.log10(max(accuracy, 1e-300))), REDUCED_TOL)
    return tol if tol > prune_tol else None


def design_rate(data: P1Data, edges: list[Edge], weights: np.ndarray,
                block: FollowerBlock | None) -> float:
    """The rate a design is for: λ_min(Ω_ff)/λ_max with ``block`` (the leader-aware design),
    else λ_{D+2}/λ_max (P1)."""
    followers = set(block.followers) if block is not None else set(range(data.n))
    leaders = [i for i in range(data.n) if i not in followers]
    m = stress_metrics(stress_matrix(data.n, edges, weights), data.positions, edges, leaders)
    return m.convergence_ratio if block is None else m.follower_lambda_min / m.lambda_max


def finish_design(
    formation: Formation,
    data: P1Data,
    sol: P1Solution,
    method: str,
    params: dict[str, Any],
    polish: str = "project",
    prune_tol: float = DEFAULT_PRUNE_TOL,
    beta: float = DEFAULT_BETA,
    elapsed: float | None = None,
    extra: dict[str, Any] | None = None,
    keep_mask: np.ndarray | None = None,
    block: FollowerBlock | None = None,
) -> StressDesign:
    """Prune a raw solution, polish it on its support, verify it and package it (λ_max = 1).
    ``keep_mask`` (over ``data.edges``) marks links that pruning never drops; ``block`` makes
    the ``rate`` polish maximise the followers' rate λ_min(Ω_ff). Where the links kept at
    ``prune_tol`` carry no valid stress, pruning retries finer (`prune_tolerances`; the one
    used is ``extra["prune_tol"]``)."""
    t0 = time.perf_counter()
    kept = np.zeros(data.m, dtype=bool) if keep_mask is None else np.asarray(keep_mask, bool)
    for tol in prune_tolerances(prune_tol) if polish != "none" else [prune_tol]:
        try:
            edges, polished, before = _prune_and_polish(data, sol.weights, polish, tol, beta,
                                                        kept, block)
            break
        except DesignError as exc:
            failure = exc
    else:
        raise failure
    coarse = None if polish == "none" else coarse_prune_tol(sol, prune_tol)
    if coarse is not None:
        try:
            fewer = _prune_and_polish(data, sol.weights, polish, coarse, beta, kept, block)
        except DesignError:
            fewer = None  # no valid stress on the links kept there: the design above stands
        if fewer is not None and len(fewer[0]) < len(edges) \
                and design_rate(data, fewer[0], fewer[1], block) \
                >= (1 - COARSE_PRUNE_RATE_LOSS) * design_rate(data, edges, polished, block):
            (edges, polished, before), tol = fewer, coarse
    total = (elapsed if elapsed is not None else sol.solve_time_s) + time.perf_counter() - t0
    info = {"polish": polish, "prune_tol": tol, "before_polish": before, **(extra or {})}
    if tol != prune_tol:
        info["prune_tol_requested"] = prune_tol
    return design_from_weights(
        formation,
        edges,
        polished,
        method=method,
        params=params,
        solve_time_s=total,
        solver={"name": sol.solver, "status": sol.status, "objective": sol.objective, **sol.info},
        extra=info,
    )


def _prune_and_polish(data: P1Data, raw: np.ndarray, polish: str, prune_tol: float, beta: float,
                      kept: np.ndarray, block: FollowerBlock | None
                      ) -> tuple[list[Edge], np.ndarray, dict[str, Any]]:
    """The links and weights `finish_design` delivers at ``prune_tol``, and the figures before
    the polish; a DesignError when they are not a valid stress."""
    mask = prune_mask(raw, prune_tol) | kept
    sub = data.restrict(mask)
    raw_omega = stress_matrix(data.n, sub.edges, raw[mask])
    raw_eig = np.linalg.eigvalsh(raw_omega)
    d = data.dim
    before = {
        "n_candidates": data.m,
        "n_edges": int(mask.sum()),
        "null_residual": null_residual(raw_omega, data.positions),
        "convergence_ratio": float(raw_eig[d + 1] / raw_eig[-1]) if raw_eig[-1] > 0 else 0.0,
        "lambda_min_ratio": float(raw_eig[0] / raw_eig[-1]) if raw_eig[-1] > 0 else 0.0,
    }
    polished = polish_support(sub, raw[mask], polish, beta, block)
    if polished is None:
        raise DesignError(f"after pruning at {prune_tol:g}, the remaining links carry no valid "
                          "stress; lower --prune-tol")
    edges = list(sub.edges)
    if polish != "none":
        keep, polished = drop_zeroed(sub.e, polished, kept[mask], prune_tol)
        edges = [e for e, k in zip(edges, keep, strict=True) if k]
    verdict = check_stress(stress_matrix(data.n, edges, polished), data.positions, edges, ())
    if polish != "none" and not verdict.valid:
        other = "rate" if polish == "project" else "project"
        raise DesignError(
            f"the design polished by {polish!r} (pruned at {prune_tol:g}) is not a valid stress "
            f"({verdict.explain()}); try --polish {other}, or a formation further from "
            "degenerate (no agents nearly coincident, collinear or coplanar)"
        )
    return edges, polished, before


def design_sparse_stress(
    formation: Formation | ArrayLike,
    alpha: float | None = None,
    beta: float = DEFAULT_BETA,
    gamma: float = DEFAULT_GAMMA,
    candidates: list[Edge] | tuple[Edge, ...] | None = None,
    polish: str = "project",
    prune_tol: float = DEFAULT_PRUNE_TOL,
    solver_path: str = "fast",
    l1_weights: np.ndarray | None = None,
    keep_edges: list[Edge] | tuple[Edge, ...] | None = None,
    progress: Callable[[str], None] | None = None,
    objective: str = "formation",
    gamma_ff: float | None = None,
    tolerance: float | None = None,
) -> StressDesign:
    """Solve P1 (eq. 9) for ``formation`` and return a verified, normalised sparse stress.

    minimise Σ c_e|ω_e| − α ψᵀω  s.t.  γI ⪯ Ψ diag(ω) Ψᵀ,  ‖Ω‖₂ ≤ β,  Eω = 0, over the
    candidate links, then prune, polish on the support and check (PSD, rank N − D − 1,
    Ω P̄ᵀ = 0).

    Parameters
    ----------
    formation : Formation or (N, D) array-like
        The target configuration P (and its leaders, for the metrics): a `Formation`, or the
        positions themselves (a numpy array of any real dtype or memory layout, a list or tuple
        of rows; validated as `rigidswarm.model.formations.as_formation` does).
    alpha : float, optional
        Weight of the convergence term; None → 1/‖ψ‖∞, the top of the sparse range (eq. 11).
    beta, gamma : float
        Bounds on λ_max and λ_{D+2} (defaults 1 and 0.1; β > γ > 0).
    candidates : list of (i, j), optional
        Allowed links (default: the complete graph).
    polish : {"project", "rate", "none"}
        How the pruned support is made an exact equilibrium again.
    prune_tol : float
        Weights below this fraction of max|ω| are dropped.
    solver_path : {"fast", "lmi", "plain"}
        Our certified interior-point path (default) or the cvxpy + Clarabel references.
    l1_weights : (M,) array, optional
        Per-candidate costs c (reweighted L1).
    keep_edges : list of (i, j), optional
        Links (among the candidates) that are never pruned.
    progress : callable, optional
        Receives one line per column-generation round of the fast path.
    objective : {"formation", "followers", "auto"}
        ``formation``: P1 as above (the paper). ``followers``: the leader-aware design for the
        formation's leaders, whose followers converge at the rate λ_min(Ω_ff): the same
        objective subject to γ_ff I ⪯ Ω_ff, ‖Ω‖₂ ≤ β, Eω = 0, with γ replaced by the floor
        FOLLOWER_FLOOR·γ_ff on Ψ diag(ω) Ψᵀ. ``auto``: ``followers`` when the leaders
        affinely span ℝ^D, else ``formation``.
    gamma_ff : float, optional
        Lower bound on λ_min(Ω_ff) (``followers``); None → DEFAULT_GAMMA_FF_GAIN × the value
        that P1's solution has (one P1 solve more; where that is out of reach, settled at
        FALLBACK_REACH of the rate the elastic relaxation reaches, at most 2x P1's).
    tolerance : float, optional
        Accuracy of the fast path's last master solve (default 1e-9); the cluster design's
        many small solves use 1e-7, the certificate's own tolerance (`CERT_TOL`), which
        saves a fifth of their interior-point iterations.

    Returns
    -------
    StressDesign
        Weights, edges, Ω (normalised to λ_max = 1), metrics, solve time and solver status.

    Raises
    ------
    DesignError
        When the problem is infeasible or ill-posed, saying what to change.

    Examples
    --------
    >>> from rigidswarm.model.formations import load_formation
    >>> d = design_sparse_stress(load_formation("xiao-6"), alpha=0.8)
    >>> d.n_edges, d.metrics.rank, round(d.metrics.convergence_ratio, 2)
    (10, 3, 0.61)
    """
    formation = as_formation(formation)
    with designer_threads():
        return _design_sparse_stress(formation, alpha, beta, gamma, candidates, polish, prune_tol,
                                     solver_path, l1_weights, keep_edges, progress, objective,
                                     gamma_ff, tolerance)


def _checked_inputs(formation: Formation, alpha: float | None, beta: float, gamma: float,
                    candidates: list[Edge] | tuple[Edge, ...] | None, polish: str,
                    prune_tol: float, progress: Callable[[str], None] | None, objective: str,
                    gamma_ff: float | None, keep_edges: list[Edge] | tuple[Edge, ...] | None
                    ) -> tuple[P1Data, set[Edge], float, str]:
    """`_design_sparse_stress`'s arguments checked, each refusal naming the fix: P1's data on
    the candidate links, the kept links, α (the recommended one for None) and the objective."""
    if polish not in POLISH_MODES:
        raise DesignError(f"unknown polish mode {polish!r}; choose one of {POLISH_MODES}")
    if progress is not None and not callable(progress):  # else a TypeError mid-solve
        raise DesignError(f"progress = {progress!r} must be a function of one line, e.g. print")
    if candidates is not None:
        candidates = edge_list(candidates, formation.n)
        if len(set(candidates)) < len(candidates):
            twice = next(e for k, e in enumerate(candidates) if e in candidates[:k])
            raise DesignError(f"candidate link {twice} is listed twice; list each link once")
    data = p1_data(formation.positions, candidates)
    if data.m == 0:
        raise DesignError("the candidate set has no links; allow some links")
    keep = set(edge_list(keep_edges or (), formation.n, "kept"))
    if stray := sorted(keep - set(data.edges)):
        raise DesignError(f"kept link {stray[0]} is not among the candidate links; add it to "
                          "candidates or drop it from keep_edges")
    if isinstance(gamma, str) and gamma == GAMMA_AUTO:  # a number only here; "auto" needs γ_max
        raise DesignError("gamma = 'auto' is chosen from γ_max of the allowed links by "
                          "rigidswarm.design(formation, gamma='auto'); design_sparse_stress "
                          "takes a number, e.g. gamma=0.1")
    alpha_used = recommended_alpha(data) if alpha is None else alpha
    validate_hyperparameters(alpha_used, beta, gamma)
    alpha_used = float(alpha_used)
    if not real_number("prune_tol", prune_tol) >= 0:
        raise DesignError(f"prune_tol = {prune_tol:g}: use a fraction >= 0, e.g. 1e-6")
    objective = resolve_objective(formation, objective)
    if gamma_ff is not None and not 0 < real_number("gamma_ff", gamma_ff) < beta:
        raise DesignError(f"gamma_ff = {gamma_ff:g} must be in (0, beta = {beta:g}): it "
                          "bounds λ_min(Ω_ff) from below; e.g. omit it (3x P1's value)")
    return data, keep, alpha_used, objective


def _design_sparse_stress(
    formation: Formation,
    alpha: float | None,
    beta: float,
    gamma: float,
    candidates: list[Edge] | tuple[Edge, ...] | None,
    polish: str,
    prune_tol: float,
    solver_path: str,
    l1_weights: np.ndarray | None,
    keep_edges: list[Edge] | tuple[Edge, ...] | None,
    progress: Callable[[str], None] | None,
    objective: str,
    gamma_ff: float | None,
    tolerance: float | None = None,
) -> StressDesign:
    t0 = time.perf_counter()
    data, keep, alpha_used, objective = _checked_inputs(
        formation, alpha, beta, gamma, candidates, polish, prune_tol, progress, objective,
        gamma_ff, keep_edges)
    # P1 is homogeneous, ω*(β, γ) = β ω*(1, γ/β), and the delivered Ω is normalised, but the
    # solvers' tolerances are absolute (set for β = 1): so P1 is solved at β = 1 (measured at
    # β = 1e-6: the complete graph of polygon:8, 28 links, "optimal", against 12 at β = 1)
    unit = float(beta)
    beta, gamma = 1.0, float(gamma) / unit
    gamma_ff = None if gamma_ff is None else float(gamma_ff) / unit

    def solve_at(block: FollowerBlock | None, beta: float, floor: float, **fast: Any
                 ) -> P1Solution:
        if solver_path == "fast":
            return solve_p1_fast(data, alpha_used, beta, floor, l1_weights, progress=progress,
                                 block=block, **fast)
        return solve_p1_cvxpy(data, alpha_used, beta, floor, solver_path, l1_weights,
                              block=block)

    def solve(block: FollowerBlock | None, **fast: Any) -> P1Solution:
        """``fast``: keywords of `solve_p1_fast` only (the cvxpy paths ignore them)."""
        floor = gamma if block is None else follower_floor(formation, block.gamma_ff)
        if block is None and beta > BOUND_RATIO_CAP * floor:
            return solve_capped(lambda b, g: solve_at(None, b, g, **fast), data, beta, floor)
        return solve_at(block, beta, floor, **fast)

    block = None
    if objective == "formation":
        sol = solve(None, **({} if tolerance is None else {"final_tol": float(tolerance)}))
    else:
        sol, block = _solve_followers(data, formation.leaders, gamma_ff, gamma, beta, solve,
                                      candidates is not None, unit)
        objective = objective if block is not None else "formation"
    _raise_for_status(sol, gamma if block is None else block.gamma_ff, beta,
                      data if candidates is not None else None,
                      "gamma" if block is None else "gamma_ff", unit)
    params = {
        "alpha": alpha_used,
        "alpha_recommended": recommended_alpha(data),
        "alpha_is_default": alpha is None,
        "beta": beta * unit,
        "gamma": unit * (gamma if block is None else follower_floor(formation, block.gamma_ff)),
        "solver_path": solver_path,
        "objective": objective,
    }
    if "followers_fallback" in sol.info:
        params["followers_fallback"] = sol.info["followers_fallback"]
    if block is not None:
        params["gamma_ff"] = block.gamma_ff * unit
        params["gamma_ff_is_default"] = gamma_ff is None
    return finish_design(
        formation,
        data,
        dataclasses.replace(sol, objective=sol.objective * unit),
        "p1",
        params,
        polish,
        prune_tol,
        beta,
        elapsed=time.perf_counter() - t0,
        keep_mask=None if keep_edges is None else np.array([e in keep for e in data.edges]),
        block=block,
    )


def follower_floor(formation: Formation, gamma_ff: float) -> float:
    """The floor on Ψ diag(ω) Ψᵀ of the leader-aware design: none (0) with D + 1 spanning leaders,
    where Ω_ff ⪰ γ_ff I already gives λ_{D+2}(Ω) ≥ γ_ff (Q_ff square, ‖Q_ff‖ ≤ 1), else
    FOLLOWER_FLOOR·γ_ff (more leaders leave directions of ker Q_ff that Ω_ff does not see)."""
    return 0.0 if len(formation.leaders) == formation.dim + 1 else FOLLOWER_FLOOR * gamma_ff


def resolve_objective(formation: Formation, objective: str) -> str:
    """``formation`` or ``followers`` for ``objective`` (``auto``: ``followers`` exactly when the
    formation's leaders affinely span ℝ^D, the case in which Ω_ff ≻ 0 can be asked for)."""
    if objective not in OBJECTIVES:
        raise DesignError(f"unknown objective {objective!r}; choose one of {OBJECTIVES}")
    if objective == "auto":
        return "followers" if formation.leaders_span() else "formation"
    if objective == "followers" and not formation.leaders_span():
        raise DesignError(
            f"objective 'followers' needs leaders that affinely span R^{formation.dim} (at least "
            f"{formation.dim + 1} in general position), got {list(formation.leaders)}; give "
            "--leaders (or auto:K) or use --objective formation")
    return objective


def _fallback_target(target: float, reach: float) -> float:
    """The next γ_ff when ``target`` is out of reach and ``reach`` is a rate some stress attains
    (≥ r β, P1's own): FALLBACK_REACH of it, capped at target/1.5 (2x P1 from 3x)."""
    return min(FALLBACK_REACH * reach, target / 1.5)


def _solve_followers(data: P1Data, leaders: tuple[int, ...], gamma_ff: float | None,
                     gamma: float, beta: float,
                     solve: Callable[..., P1Solution], restricted: bool, unit: float = 1.0
                     ) -> tuple[P1Solution, FollowerBlock | None]:
    """The leader-aware design for ``leaders``. γ_ff = None: DEFAULT_GAMMA_FF_GAIN × r β with r
    = λ_min(Ω_ff)/λ_max of the P1 solution (so the normalised rate is at least that multiple
    of P1's). If that is infeasible, the fast path's elastic answer s tells how far the followers'
    rate can go (≈ γ_ff − s ≥ r β, where P1's own ω scaled to λ_max = β is feasible), and the
    target becomes FALLBACK_REACH of that within the same column generation (``settle``, which
    starts from P1's support and the links at the leaders; the cvxpy paths halve the target and
    try again instead); after FALLBACK_TRIES the P1 solution is returned with block None."""
    followers = tuple(i for i in range(data.n) if i not in set(leaders))
    if gamma_ff is not None:
        block = FollowerBlock(followers, float(gamma_ff))
        return solve(block), block
    # only P1's rate and final master are needed: its last polish to FINAL_TOL is skipped
    p1 = solve(None, final_tol=ROUND_TOL, stop_entering=PRECEDING_STOP_ENTERING)
    _raise_for_status(p1, gamma, beta, data if restricted else None, unit=unit)
    spent = list(p1.info.get("round_log", []))  # every master solved before the answer's
    omega = stress_matrix(data.n, list(data.edges), p1.weights)
    base = (1 + BASE_RATE_MARGIN) * beta * follower_lambda_min(omega, leaders) \
        / float(np.linalg.eigvalsh(omega)[-1])
    target = min(DEFAULT_GAMMA_FF_GAIN * base, beta / 2)
    # P1's final master (its support and the links tight at its optimum) starts the column
    # generation, with the links at the leaders (`leader_links`); where the target is out of
    # reach, the fast path settles below the rate its elastic answer reaches instead of an
    # infeasible try
    support = p1.master if isinstance(p1, FastP1Solution) else prune_mask(p1.weights)
    tries: list[str] = []
    for _ in range(FALLBACK_TRIES):
        block = FollowerBlock(followers, target)
        sol = solve(block, initial=support,
                    settle=lambda goal, reach: _fallback_target(goal, max(reach, base)))
        if sol.status in ("optimal", "optimal_inaccurate"):
            sol = dataclasses.replace(sol, info={**sol.info, "preceding_round_log": spent})
            return sol, FollowerBlock(followers, float(sol.info.get("gamma_ff", target)))
        tries.append(f"{sol.status} at gamma_ff {target * unit:.3g}")
        spent += sol.info.get("round_log", [])
        elastic = sol.info.get("certificate", {}).get("elastic")
        target = _fallback_target(target, target - elastic if sol.status == "infeasible"
                                  and elastic is not None else target / 2 / FALLBACK_REACH)
    # no usable leader-aware answer: deliver P1 itself, solved to the end (the solve above
    # stopped early, for a rate: at a 120-agent heart outline it kept 1153 links, P1 797)
    if isinstance(p1, FastP1Solution):
        p1 = solve(None, initial=support)
    note = (f"the leader-aware design found no usable answer ({', '.join(tries)}); this is "
            "P1's design: give --gamma-ff lower than these, or use --objective formation")
    return dataclasses.replace(p1, info={**p1.info, "followers_fallback": note}), None
