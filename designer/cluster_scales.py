"""The scalars of a sum of cluster stresses that maximise its convergence floor.

Given valid cluster stresses Ω_c (PSD, each annihilating P̄ = [Pᵀ; 1ᵀ] restricted to its cluster)
whose sum is valid, every Ω(s) = Σ_c s_c Ω_c with all s_c > 0 is valid too: PSD, the same kernel
span P̄ᵀ (x ∈ ker Ω(s) iff x ∈ ker Ω_c for every c, whatever the positive s) and the same links.
The best scalars solve P1's eq. 9b–d with the stress restricted to the cone of the Ω_c,

    max t   s.t.   t I ⪯ Qᵀ Ω(s) Q ⪯ I,   s ≥ s_min            (Q: orthonormal basis of ker P̄),

an SDP in a few scalars whose LMIs are N − D − 1 wide. Both ends are eigenvalue functions of s,
λ_min(QᵀΩ(s)Q) = min_{‖v‖=1, v ⊥ P̄ᵀ} vᵀΩ(s)v (concave) and λ_max = max_u uᵀΩ(s)u (convex),
linear in s for each fixed vector, so Kelley's cutting planes solve it by linear programs: with V
the eigenvectors of the smallest nonzero eigenvalues met so far and U those of the largest,

    max t   s.t.   t ≤ vᵀΩ(s)v  (v ∈ V),   uᵀΩ(s)u ≤ 1  (u ∈ U),   s_k / ρ ≤ s ≤ ρ s_k

is a relaxation over a trust region around the current s_k. Its answer is kept when the true
λ_{D+2}/λ_max (sparse eigensolves) improves, else ρ shrinks; the eigenvectors of the trial join
V and U either way. The start is kept unless beaten, so the ratio never drops. Measured at
random:100:2 within R = 0.45 (7 clusters), the LP rounds reach the full SDP's optimum (×1.438
against ×1.442 over equal scalars) in 0.1 s where the SDP took minutes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from rigidswarm.model.sparse_stress import lanczos_start, sparse_stress_matrix

if TYPE_CHECKING:
    from scipy.sparse import csr_matrix

ROUNDS = 40  # at most this many cutting-plane rounds (each: two sparse eigensolves and an LP)
VECTORS = 6  # eigenvectors added to V and to U per round
STEP = 4.0  # initial trust region: each scalar moves at most this factor per round
MIN_STEP = 1.02  # stop once the trust region has shrunk to this factor
TOP_TOL = 1e-5  # relative accuracy of the largest eigenvalues (the design is normalised exactly)
FLOOR = 0.05  # s_c ≥ FLOOR · (its start): every cluster stays in the sum (the cover's overlaps)


@dataclass(frozen=True)
class ClusterScales:
    """The scalars found (λ_max(Ω(s)) = 1) and λ_{D+2}/λ_max before and after."""

    scales: tuple[float, ...]
    ratio_start: float
    ratio: float
    rounds: int


def extreme_eigenpairs(omega: csr_matrix, kernel: np.ndarray, k: int
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The ``k`` smallest eigenpairs of Ω on the complement of span ``kernel`` (orthonormal
    columns) and its ``k`` largest: Lanczos, shift-inverted for the small end with the kernel
    projected out of (Ω + εI)⁻¹ (so the D + 1 zero eigenvalues never appear)."""
    from scipy.sparse import identity
    from scipy.sparse.linalg import LinearOperator, eigsh, splu

    n = omega.shape[0]
    k = min(k, n - kernel.shape[1] - 2)
    start = lanczos_start(n)
    # the top end clusters (every ball's λ_max near 1): a loose tolerance saves most of the
    # Lanczos steps, and any unit vector still makes a valid cut
    top_vals, top_vecs = eigsh(omega, k=k, which="LA", tol=TOP_TOL, ncv=min(n, 4 * k + 1),
                               v0=start)
    eps = 1e-9 * float(top_vals.max())
    lu = splu((omega + eps * identity(n, format="csc")).tocsc())

    def project(x: np.ndarray) -> np.ndarray:
        return x - kernel @ (kernel.T @ x)

    op = LinearOperator((n, n), matvec=lambda x: project(lu.solve(project(np.ravel(x)))),
                        dtype=float)
    nu, low_vecs = eigsh(op, k=k, which="LA", tol=1e-8, v0=project(start))
    low_vals = 1.0 / nu - eps
    return low_vals, low_vecs, top_vals, top_vecs


def ratio_of(omega: csr_matrix, kernel: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
    """λ_{D+2}/λ_max and λ_max of Ω, and the eigenvectors of both ends (`VECTORS` each)."""
    low_vals, low_vecs, top_vals, top_vecs = extreme_eigenpairs(omega, kernel, VECTORS)
    lmax = float(top_vals.max())
    return float(low_vals.min()) / lmax, lmax, low_vecs, top_vecs


def best_scales(parts: Sequence[tuple[Sequence[tuple[int, int]], np.ndarray]],
                positions: np.ndarray, start: Sequence[float], rounds: int = ROUNDS
                ) -> ClusterScales:
    """Positive scalars s (module doc) for the cluster stresses ``parts`` (each its links, in
    the ids of ``positions``, and its weights) of the configuration ``positions``, from
    ``start``, normalised to λ_max(Ω(s)) = 1.

    Examples
    --------
    >>> from rigidswarm.designer.range import gamma_max
    >>> from rigidswarm.model.formations import load_formation
    >>> from rigidswarm.model.stress import complete_graph_edges
    >>> p = load_formation("random:12:2:seed=1").positions
    >>> balls = ([*range(8)], [*range(4, 12)])
    >>> stresses = [gamma_max(p[m], complete_graph_edges(8)) for m in balls]
    >>> parts = [([(m[a], m[b]) for a, b in g.edges], g.weights) for m, g in zip(balls, stresses)]
    >>> r = best_scales(parts, p, [1.0, 1.0])
    >>> r.ratio >= r.ratio_start > 0
    True
    """
    from scipy.optimize import linprog

    n, k = len(positions), len(parts)
    kernel = np.linalg.qr(np.vstack([np.asarray(positions, dtype=float).T, np.ones(n)]).T)[0]
    ends = np.concatenate([np.array(e, dtype=int).reshape(-1, 2) for e, _ in parts])
    weights = np.concatenate([np.asarray(w, dtype=float) for _, w in parts])
    owner = np.repeat(np.arange(k), [len(w) for _, w in parts])

    def total(x: np.ndarray):
        return sparse_stress_matrix(n, ends, weights * x[owner])

    def cuts(vectors: np.ndarray) -> np.ndarray:
        """Row j: (v_jᵀ Ω_c v_j)_c = Σ_{(a,b) ∈ c} ω_ab (v_a − v_b)² for each column v_j."""
        energy = weights[:, None] * (vectors[ends[:, 0]] - vectors[ends[:, 1]]) ** 2
        return np.array([np.bincount(owner, weights=col, minlength=k) for col in energy.T])

    s = np.asarray(start, dtype=float)
    ratio, lmax, low, top = ratio_of(total(s), kernel)
    s = s / lmax
    floor, first, step, done = FLOOR * s, ratio, STEP, 0
    low_cuts, top_cuts = cuts(low), cuts(top)
    objective = np.zeros(k + 1)
    objective[-1] = -1.0  # variables (s, t): maximise t
    while done < rounds:
        done += 1
        # the low end in units of the current ratio: t near 1 keeps the LP well scaled
        a_ub = np.vstack([np.hstack([-low_cuts / ratio, np.ones((len(low_cuts), 1))]),
                          np.hstack([top_cuts, np.zeros((len(top_cuts), 1))])])
        b_ub = np.concatenate([np.zeros(len(low_cuts)), np.ones(len(top_cuts))])
        lo, hi = np.maximum(floor, s / step), s * step
        lp = linprog(objective, A_ub=a_ub, b_ub=b_ub,
                     bounds=[*zip(lo, hi, strict=True), (None, None)], method="highs")
        if lp.x is None:
            break
        trial = np.clip(lp.x[:k], lo, hi)
        trial_ratio, trial_lmax, low, top = ratio_of(total(trial), kernel)
        if trial_ratio > ratio:
            s, ratio = trial / trial_lmax, trial_ratio
        else:
            step = np.sqrt(step)
            if step < MIN_STEP:
                break
        low_cuts, top_cuts = np.vstack([low_cuts, cuts(low)]), np.vstack([top_cuts, cuts(top)])
    return ClusterScales(tuple(float(x) for x in s), first, ratio, done)
