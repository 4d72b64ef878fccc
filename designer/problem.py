"""Problem P1 of Li, Leus & Rajan (Section III, eq. 9) as data: its constant matrices, its
hyper-parameters and their defaults, and the errors it raises. The solvers (`designer.p1`, the
fast path `designer.p1_fast`) and the baselines import it; it imports no solver.

    minimise_ω   Σ_e c_e |ω_e| − α ψᵀω                   (9a; c = 1: the L1 norm)
    subject to   Ψ diag(ω) Ψᵀ − γ I ⪰ 0                  (9b)
                 ‖B̄ diag(ω) B̄ᵀ‖₂ ≤ β                     (9c)
                 E ω = 0                                  (9d, eq. 7)

with Q an orthonormal basis of ker P̄, Ψ = QᵀB̄, ψ = diag(ΨᵀΨ) (eq. 8), B̄ the incidence matrix
of the candidate graph (complete by default) and E as in eq. (7).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rigidswarm.model.formations import augmented_configuration, normalised_configuration
from rigidswarm.model.stress import Edge, complete_graph_edges, incidence_matrix
from rigidswarm.wire.edges import normalise_edge

SOLVER_PATHS = ("fast", "lmi", "plain")
POLISH_MODES = ("project", "rate", "none")
DEFAULT_BETA = 1.0
DEFAULT_GAMMA = 0.1
DEFAULT_PRUNE_TOL = 1e-6
GAMMA_AUTO = "auto"  # γ = DEFAULT_GAMMA_FRACTION · γ_max of the allowed links (designer.range)
DEFAULT_GAMMA_FRACTION = 0.5  # measured trade-off: docs/radio-range.md
# How the designer service re-designs after a loss: keep the surviving links and change as few
# as it must (`designer.healing`), or solve P1 again from scratch.
REDESIGN_MODES = ("minimal", "scratch")
# What a design optimises: the paper's λ_{D+2}(Ω) ("formation"), the followers' rate λ_min(Ω_ff)
# for the given leaders ("followers"), or "followers" when the leaders affinely span and else
# "formation" ("auto"; the default of `rigidswarm design`, scenarios and the designer service).
OBJECTIVES = ("formation", "followers", "auto")
# `rigidswarm design` (method auto) and the designer service design by clusters above this N
# (`designer.cluster.design_multicluster`)
AUTO_CLUSTER_N = 150
# γ_ff = None: this many times λ_min(Ω_ff)/λ_max of the P1 design, times β (measured,
# docs/leaders.md: a median 2x P1's follower rate with fewer links at N = 20-100).
DEFAULT_GAMMA_FF_GAIN = 3.0
# ... and when that is infeasible, this fraction of the largest follower rate the elastic
# relaxation reaches, capped at 2x P1 (measured: 0.75 gave 1.6x at random:100:2, 0.95 2.0x
# with 301 of P1's 505 links; docs/leaders.md).
FALLBACK_REACH = 0.95
FALLBACK_TRIES = 3  # then the design falls back to P1's solution
# The leader-aware design keeps Ψ diag(ω) Ψᵀ ⪰ FOLLOWER_FLOOR·γ_ff I, so Ω stays a valid stress
# (PSD, rank N−D−1) when more than D+1 leaders leave directions that Ω_ff does not see.
FOLLOWER_FLOOR = 0.1


class DesignError(ValueError):
    """The design problem cannot be solved as posed; the message says what to change."""


@dataclass(frozen=True, eq=False)
class P1Data:
    """The constant matrices of P1 for a configuration and a candidate edge set."""

    positions: np.ndarray
    edges: tuple[Edge, ...]
    q: np.ndarray  # N × (N−D−1), orthonormal basis of ker P̄
    incidence: np.ndarray  # B̄, N × M
    psi_matrix: np.ndarray  # Ψ = QᵀB̄, (N−D−1) × M
    psi: np.ndarray  # ψ = diag(ΨᵀΨ), M
    e: np.ndarray  # E of eq. (7), N(D+1) × M

    @property
    def n(self) -> int:
        return int(self.positions.shape[0])

    @property
    def dim(self) -> int:
        return int(self.positions.shape[1])

    @property
    def m(self) -> int:
        return len(self.edges)

    def restrict(self, mask: np.ndarray) -> P1Data:
        """The same data on the candidate subset ``mask`` (Q does not depend on the edges)."""
        idx = np.flatnonzero(mask)
        return P1Data(
            self.positions,
            tuple(self.edges[k] for k in idx),
            self.q,
            self.incidence[:, idx],
            self.psi_matrix[:, idx],
            self.psi[idx],
            self.e[:, idx],
        )


def equilibrium_matrix(positions: np.ndarray, edges: tuple[Edge, ...] | list[Edge]) -> np.ndarray:
    """E ∈ ℝ^{N(D+1)×M} of eq. (7): block row i is P̄ B̄ diag(b̄_i), so E ω = vec((Ω P̄ᵀ)ᵀ)."""
    pbar = augmented_configuration(positions)
    n, d1 = positions.shape[0], pbar.shape[0]
    e = np.zeros((n * d1, len(edges)))
    for k, (i, j) in enumerate(edges):
        diff = pbar[:, i] - pbar[:, j]
        e[i * d1 : (i + 1) * d1, k] += diff
        e[j * d1 : (j + 1) * d1, k] -= diff
    return e


MAX_P1_BYTES = 4 * 2**30  # P1's dense data beyond this would not fit beside the solver


def check_p1_size(n: int, dim: int, links: int) -> None:
    """DesignError when P1's dense data over ``links`` candidates of N agents in D dimensions
    would exceed `MAX_P1_BYTES` (B, Ψ and E: 8 · links · (N + (N−D−1) + N(D+1)) bytes), so
    that a caller can refuse before it lists the candidates (N(N−1)/2 of them)."""
    size = 8 * links * (n + (n - dim - 1) + n * (dim + 1))
    if size > MAX_P1_BYTES:
        raise DesignError(f"P1 on {links} candidate links of N = {n} agents needs "
                          f"{size / 2**30:.3g} GiB for its data (limit {MAX_P1_BYTES / 2**30:g}); "
                          "use the cluster design for large swarms (--method cluster), or fewer "
                          "candidate links (a radio range)")


def p1_data(positions: np.ndarray, edges: list[Edge] | tuple[Edge, ...] | None = None) -> P1Data:
    """B (N x M), Ψ = Qᵀ B ((N-D-1) x M) and E (N(D+1) x M) over the candidate links; a
    DesignError before allocating them when they would exceed `MAX_P1_BYTES` (the complete
    graph of N = 2000 would need 100 GiB)."""
    positions = np.asarray(positions, dtype=float)
    n, dim = positions.shape
    check_p1_size(n, dim, n * (n - 1) // 2 if edges is None else len(edges))
    edges = tuple(edges) if edges is not None else tuple(complete_graph_edges(n))
    import scipy.linalg  # here, so that the defaults above load without scipy (slim installs)

    # ker P̄ is that of the normalised P̄ (same row space), free of an offset's round-off
    q = scipy.linalg.null_space(augmented_configuration(normalised_configuration(positions)))
    b = incidence_matrix(n, edges)
    psi_m = q.T @ b
    return P1Data(
        positions,
        edges,
        q,
        b,
        psi_m,
        np.einsum("km,km->m", psi_m, psi_m),
        equilibrium_matrix(positions, edges),
    )


def recommended_alpha(data: P1Data) -> float:
    """α = 1/‖ψ‖∞, the upper bound of the sparse range 0 < α < 1/‖ψ‖∞ (eq. 11).

    >>> from rigidswarm.model.formations import load_formation
    >>> round(recommended_alpha(p1_data(load_formation("polygon-10").positions)), 3)
    0.52
    """
    return 1.0 / float(np.max(data.psi))


def edge_list(edges: Any, n: int, what: str = "candidate") -> tuple[Edge, ...]:
    """``edges`` as normalised links (i < j) of agents 0..n−1, in the given order; a DesignError
    naming the first that is not a pair of indices, a self-loop or out of range.

    >>> edge_list([(3, 1), [0, 2]], 4)
    ((1, 3), (0, 2))
    """
    out = []
    for e in edges:
        try:
            i, j = (int(v) for v in e)
        except (TypeError, ValueError):
            raise DesignError(f"{what} link {e!r} is not a pair of agent indices, e.g. (0, 3)"
                              ) from None
        if i == j or not (0 <= i < n and 0 <= j < n):
            raise DesignError(f"{what} link ({i}, {j}) must join two of the agents 0..{n - 1}")
        out.append(normalise_edge(i, j))
    return tuple(out)


def real_number(name: str, value: Any) -> float:
    """``value`` as a finite float, or a DesignError naming ``name`` (a text, a bool or None
    from a design query or a Python caller is no number)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        raise DesignError(f"{name} = {value!r} is not a number; give a finite number")
    if not np.isfinite(value):
        raise DesignError(f"{name} = {value} is not a finite number")
    return float(value)


def validate_hyperparameters(alpha: float, beta: float, gamma: float) -> None:
    """DesignError unless α > 0, γ > 0 and β > γ: P1 (eq. 9) with γ ≤ 0 admits ω = 0, and
    β ≤ γ leaves no room between the bounds of eq. 9b and eq. 9c on the nonzero eigenvalues."""
    alpha, beta, gamma = (real_number(k, v) for k, v in
                          (("alpha", alpha), ("beta", beta), ("gamma", gamma)))
    if alpha <= 0:
        raise DesignError(f"alpha = {alpha:g} must be > 0 (the weight of the convergence term)")
    if gamma <= 0:
        raise DesignError(
            f"gamma = {gamma:g} must be > 0: it bounds λ_{{D+2}} from below and excludes ω = 0"
        )
    if beta <= gamma:
        raise DesignError(
            f"beta = {beta:g} must be larger than gamma = {gamma:g}: they bound λ_max and "
            "λ_{D+2}, so beta <= gamma is infeasible; e.g. beta = 1, gamma = 0.1"
        )


@dataclass(frozen=True)
class FollowerBlock:
    """The leader-aware constraint γ_ff I ⪯ Ω_ff(ω) on the ``followers`` (sorted indices): the
    leader-aware design replaces P1's (9b) by it and keeps γ only as a floor on Ψ diag(ω) Ψᵀ."""

    followers: tuple[int, ...]
    gamma_ff: float


@dataclass(frozen=True, eq=False)
class P1Solution:
    """A solver's raw answer to P1 on ``P1Data.edges`` (before pruning)."""

    weights: np.ndarray
    objective: float
    status: str
    solver: str
    solve_time_s: float
    info: dict[str, Any] = field(default_factory=dict)


def l1_costs(l1_weights: np.ndarray | None, m: int) -> np.ndarray:
    """The per-link costs c of the sparsity term Σ c_e |ω_e| (eq. 9a); c = 1 by default."""
    c = np.ones(m) if l1_weights is None else np.asarray(l1_weights, dtype=float)
    if c.shape != (m,) or np.any(c < 0) or not np.all(np.isfinite(c)):
        raise DesignError("l1_weights must be one finite, non-negative number per candidate edge")
    return c


@dataclass(frozen=True)
class DesignParams:
    """The hyper-parameters of a P1 design as a scenario or the designer service holds them
    (see `designer.p1.design_sparse_stress`); α = None means 1/‖ψ‖∞ (eq. 11). ``kwargs`` are
    those of a numeric γ; the service designs γ = "auto" through `designer.candidates`.

    >>> DesignParams(gamma=0.05).kwargs()["gamma"]
    0.05
    """

    method: str = "p1"
    alpha: float | None = None
    beta: float = DEFAULT_BETA
    gamma: float | str = DEFAULT_GAMMA  # or GAMMA_AUTO: gamma_fraction · γ_max (designer.range)
    gamma_fraction: float = DEFAULT_GAMMA_FRACTION
    objective: str = "auto"  # OBJECTIVES; γ_ff = None: DEFAULT_GAMMA_FF_GAIN × P1's follower rate
    gamma_ff: float | None = None

    def kwargs(self) -> dict[str, Any]:
        return {"alpha": self.alpha, "beta": self.beta, "gamma": self.gamma,
                "objective": self.objective, "gamma_ff": self.gamma_ff}
