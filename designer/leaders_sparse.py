"""Leader selection at any size: K leaders that maximise λ_min(Ω_ff) for a sparse Ω (thousands
of agents, the multicluster design), with a handful of sparse factorisations instead of the
dense eigen-decompositions of `designer.leaders` (N = 1000: 123 of them, 38 s).

The reduced model. The followers' slowest motion is smooth: it lies close to the span of Ω's
own slowest modes. With W = [U V] (U an orthonormal basis of range P̄ᵀ, the affine motions;
V the `MODES` + K eigenvectors of Ω nearest 0 on its complement, eigenvalues μ: K leaders
pin K directions of span W, and `MODES` must be left to rank the rest by; one sparse
factorisation and Lanczos, `model.sparse_stress.PseudoInverse.low_modes`) and Λ = diag(0, μ),

    λ̂(L) = min { cᵀΛc : ‖c‖ = 1, (Wc)_L = 0 } = λ_min(NᵀΛN),  N a basis of ker W_L,

is the Rayleigh–Ritz value of λ_min(Ω_ff) on span W: an upper bound that ranks leader sets as
the exact rate does (measured at N = 1000: the order of 9 sets of rates 3e-8 … 4e-4 kept).
Swapping leader p for agent j keeps ker W_{L∖p} = span N₀ and adds one constraint, c ⊥ N₀ᵀW_jᵀ,
so every j is scored at once by the secular equation of H = N₀ᵀΛN₀ restricted to a hyperplane
(`designer.leaders.interlaced_eigenvalues`, vectorised over j): a full swap pass over all N
agents costs O(K N r²) with r ≈ MODES, no factorisation.

Search (as `designer.leaders.select_leaders` does densely): the anchor simplex
(`anchor_agents`) and the `STARTS` best of `SAMPLES` random sets by λ̂ (the best one when
K > `MODES`), each improved by steepest swaps on λ̂; the distinct results are evaluated exactly
(a sparse LDLᵀ of Ω_ff and Lanczos on its inverse, `follower_lambda_min_sparse`), and the best
is polished by exact evaluation of the `SHORTLIST` best swaps by λ̂ until none raises
λ_min(Ω_ff) or `EXACT_BUDGET` evaluations are spent.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from rigidswarm.designer.leaders import LeaderChoice, interlaced_eigenvalues
from rigidswarm.designer.p1 import designer_threads
from rigidswarm.designer.problem import DesignError
from rigidswarm.model.formations import affine_rank, normalised_configuration
from rigidswarm.model.sparse_stress import (
    PseudoInverse,
    anchor_agents,
    follower_lambda_min_sparse,
)

MODES = 40  # Ω's slowest modes beyond K in the reduced model (20 / 40 / 80 ranked the same at
# N = 1000, K = 3); with MODES in all, K ≥ MODES + D + 1 leaders left no mode (an IndexError)
SAMPLES = 300  # random leader sets scored by the reduced model
STARTS = 6  # ... of which the best this many (and the anchor simplex) are improved by swaps
SHORTLIST = 4  # swaps per leader evaluated exactly in the final polish
MAX_PASSES = 20
# Exact evaluations in all: the polish stops there. With many leaders the model ranks less well
# (N = 1000, K = 60: the polish raised λ_min(Ω_ff) 3.6×, but took 1410 evaluations)
EXACT_BUDGET = 300


class _Reduced:
    """The reduced model of the module doc: W (N × r) and Λ (r)."""

    def __init__(self, omega: object, positions: np.ndarray, k: int) -> None:
        pinv = PseudoInverse.of(omega, positions, anchor_agents(positions))
        if pinv.singular or pinv.factor.negative:
            raise DesignError("the stress is not valid (Ω_FF is not positive definite); check "
                              "the design before choosing leaders")
        mu, vecs = pinv.low_modes(MODES + k)
        self.w = np.hstack([pinv.basis, vecs])
        self.lam = np.concatenate([np.zeros(pinv.basis.shape[1]), mu])

    def _null(self, leaders: Sequence[int]) -> np.ndarray:
        wl = self.w[list(leaders)]
        _, sv, vt = np.linalg.svd(wl)
        rank = int(np.sum(sv > 1e-10 * max(float(sv[0]), 1e-300))) if sv.size else 0
        return vt[rank:].T

    def score(self, leaders: Sequence[int]) -> float:
        """λ̂(L) = λ_min(NᵀΛN)."""
        null = self._null(leaders)
        return float(np.linalg.eigvalsh(null.T @ (self.lam[:, None] * null))[0])

    def with_each(self, rest: Sequence[int], above: float = 0.0) -> np.ndarray:
        """λ̂(rest ∪ {j}) for every agent j (module doc; the members of ``rest`` score 0), or 0
        where it is not above ``above``: the secular function f_j(x) = Σᵢ w_ij²/(θᵢ − x)
        increases on (θ₁, θ₂), so its root exceeds ``above`` iff f_j(above) < 0, and only
        those roots are bisected."""
        null = self._null(rest)
        theta, q = np.linalg.eigh(null.T @ (self.lam[:, None] * null))
        rows = self.w @ null @ q  # row j: the new constraint in H's eigenbasis
        norm = np.linalg.norm(rows, axis=1)
        rows = rows / np.where(norm > 0, norm, 1.0)[:, None]
        est = np.zeros(rows.shape[0])
        if above > theta[0]:
            with np.errstate(divide="ignore"):
                f = (rows ** 2) @ (1.0 / (theta - min(above, theta[1])))
            better = np.flatnonzero(f < 0)
        else:
            better = np.arange(rows.shape[0])
        est[better] = interlaced_eigenvalues(theta, rows[better], 0)
        est[list(rest)] = 0.0
        return est


def _steepest(model: _Reduced, leaders: list[int]) -> tuple[list[int], float]:
    """Swaps that raise λ̂ most, one leader at a time, until none does."""
    best = model.score(leaders)
    for _ in range(MAX_PASSES):
        move = None
        for pos in range(len(leaders)):
            rest = [*leaders[:pos], *leaders[pos + 1:]]
            est = model.with_each(rest, above=best)
            j = int(np.argmax(est))
            if est[j] > best * (1 + 1e-9) and j not in leaders:
                move, best = [*rest[:pos], j, *rest[pos:]], float(est[j])
        if move is None:
            break
        leaders = move
    return leaders, best


def _polish(model: _Reduced, exact: _Exact, leaders: list[int]) -> list[int]:
    """Exact swaps among the `SHORTLIST` best by λ̂, per leader, until none raises the rate."""
    best = exact(leaders)
    improved = True
    while improved:
        improved = False
        for pos in range(len(leaders)):
            if len(exact.cache) >= EXACT_BUDGET:
                break
            rest = [*leaders[:pos], *leaders[pos + 1:]]
            est = model.with_each(rest)
            for j in np.argsort(-est)[:SHORTLIST]:
                trial = [*rest[:pos], int(j), *rest[pos:]]
                if int(j) not in leaders and exact(trial) > best * (1 + 1e-9):
                    leaders, best, improved = trial, exact(trial), True
                    break
    return leaders


class _Exact:
    """λ_min(Ω_ff) by a sparse factorisation (0 for sets that do not span), cached, counted."""

    def __init__(self, omega: object, positions: np.ndarray) -> None:
        self.omega = omega.tocsr()  # type: ignore[attr-defined]
        self.positions = normalised_configuration(positions)
        self.cache: dict[tuple[int, ...], float] = {}

    def __call__(self, leaders: Sequence[int]) -> float:
        key = tuple(sorted(int(v) for v in leaders))
        if key not in self.cache:
            dim = self.positions.shape[1]
            spans = affine_rank(self.positions[list(key)]) == dim + 1
            self.cache[key] = follower_lambda_min_sparse(self.omega, key) if spans else 0.0
        return self.cache[key]


def select_leaders_sparse(omega: object, positions: np.ndarray, k: int, seed: int = 0,
                          start: Sequence[int] | None = None) -> LeaderChoice:
    """K leaders (affinely spanning ℝ^D) with a large λ_min(Ω_ff) for a sparse valid stress Ω
    (module doc); ``start`` (a leader set) is improved too. ``evaluations`` counts the exact
    ones (sparse factorisations).

    Examples
    --------
    >>> from rigidswarm.designer.cluster import design_multicluster
    >>> from rigidswarm.model.formations import load_formation
    >>> d = design_multicluster(load_formation("random:120:2:seed=1"))
    >>> c = select_leaders_sparse(d.sparse_omega, d.formation.positions, 3)
    >>> len(c.leaders), c.rate > 0
    (3, True)
    """
    positions = np.asarray(positions, dtype=float)
    n, dim = positions.shape
    if not dim + 1 <= k < n:
        raise DesignError(f"auto:{k}: choose between D+1 = {dim + 1} (leaders must affinely span "
                          f"R^{dim}) and N-1 = {n - 1} leaders")
    with designer_threads():  # one BLAS thread (small dense products, a busy machine)
        return _select(omega, positions, k, seed, start)


def _select(omega: object, positions: np.ndarray, k: int, seed: int,
            start: Sequence[int] | None) -> LeaderChoice:
    n = positions.shape[0]
    model = _Reduced(omega, positions, k)
    exact = _Exact(omega, positions)
    rng = np.random.default_rng(seed)
    anchor = list(anchor_agents(positions))
    while len(anchor) < k:  # more than D + 1: the best addition by the model
        anchor.append(int(np.argmax(model.with_each(anchor))))
    randoms = [[int(v) for v in rng.choice(n, size=k, replace=False)] for _ in range(SAMPLES)]
    randoms.sort(key=model.score, reverse=True)
    starts = [anchor, *randoms[:STARTS if k <= MODES else 1],
              *([list(start)] if start is not None else [])]
    finals = {tuple(sorted(leaders)) for leaders, _ in (_steepest(model, s) for s in starts)}
    best = max(finals, key=exact)
    leaders = sorted(_polish(model, exact, list(best)))
    rate = exact(leaders)
    if rate <= 0:
        raise DesignError(f"no {k} agents found that hold the followers (λ_min(Ω_ff) > 0); the "
                          "formation is degenerate")
    return LeaderChoice(tuple(leaders), float(rate), len(exact.cache))
