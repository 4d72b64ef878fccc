"""The fixed-support rate SDP of a heal, handed to Clarabel directly (no cvxpy).

On a fixed set of links S with ω = B z (B an orthonormal basis of ker E_S, so every ω is an
exact equilibrium, eq. 4/8) the fastest stress is the small SDP in (z, t)

    maximise t   s.t.   t I ⪯ Σ_r z_r H_r,   [Σ_r z_r G_r ⪰ 0],   Σ_r z_r G_r ⪯ β I

with G_r = Ψ_S diag(b_r) Ψ_Sᵀ (eq. 9–10b/c on S) and H_r = G_r (the rate λ_{D+2}/λ_max), or
H_r = B̄_ff diag(b_r) B̄_ffᵀ (the followers' rate λ_min(Ω_ff)/λ_max of a leader-aware epoch;
then Σ z_r G_r ⪰ 0 keeps Ω a stress). It has a handful of variables and two or three cones of
size ≤ N, so cvxpy's canonicalisation took ~80 % of a solve (5–6 ms of 6–7 ms at K = 7);
building Clarabel's data here takes ~0.1 ms. The multipliers X₁ of the rate cone and X₂ of the
upper cone (tr X₁ = 1) price the links not in S (`designer.healing.rate_gradient`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import scipy.sparse

SQRT2 = float(np.sqrt(2.0))


@functools.lru_cache(maxsize=64)
def _triangle(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows, columns and scales of Clarabel's PSD-triangle vectorisation of a k × k matrix:
    the upper triangle column by column, off-diagonal entries times √2 (so that
    svec(X)ᵀ svec(S) = tr XS)."""
    rows, cols = np.triu_indices(k)
    order = np.lexsort((rows, cols))  # column by column (row ≤ column)
    rows, cols = rows[order], cols[order]
    return rows, cols, np.where(rows == cols, 1.0, SQRT2)


def svec(a: np.ndarray) -> np.ndarray:
    """Clarabel's vectorisation of the symmetric matrices ``a`` (..., k, k) → (..., k(k+1)/2)."""
    rows, cols, scale = _triangle(a.shape[-1])
    return a[..., rows, cols] * scale


def smat(v: np.ndarray, k: int) -> np.ndarray:
    """The symmetric k × k matrix of the vectorisation ``v`` (inverse of `svec`)."""
    rows, cols, scale = _triangle(k)
    out = np.zeros((k, k))
    out[rows, cols] = v / scale
    out[cols, rows] = v / scale
    return out


@dataclass(frozen=True, eq=False)
class RateSolution:
    """The optimum of the rate SDP: coefficients z, rate t and the multipliers X₁ (rate cone)
    and X₂ (upper cone)."""

    z: np.ndarray
    t: float
    lower: np.ndarray
    upper: np.ndarray


def max_rate(grams: np.ndarray, beta: float, rate_grams: np.ndarray | None = None
             ) -> RateSolution | None:
    """Solve the SDP of the module doc: ``grams`` (r, K, K) are G_r; ``rate_grams`` (r, n, n)
    are H_r (None: H = G). None when no z reaches t > 0 (no stress of positive rate) or
    Clarabel ends without a solution.

    >>> g = np.array([np.diag([1.0, 2.0]), np.diag([1.0, -1.0])])
    >>> round(max_rate(g, 1.0).t, 6)   # z = (1/3, 1/3) puts both eigenvalues at 2/3
    0.666667
    """
    import clarabel

    r, k = grams.shape[0], grams.shape[1]
    lower = grams if rate_grams is None else rate_grams
    n = lower.shape[1]
    eye_k, eye_n = svec(np.eye(k)), svec(np.eye(n))
    # Clarabel: minimise qᵀx s.t. b − A x ∈ cones; x = (z, t)
    blocks = [np.c_[-svec(lower).T, eye_n]]  # Σ z H − t I ⪰ 0
    offsets = [np.zeros(eye_n.size)]
    cones = [clarabel.PSDTriangleConeT(n)]
    if rate_grams is not None:  # Σ z G ⪰ 0
        blocks.append(np.c_[-svec(grams).T, np.zeros(eye_k.size)])
        offsets.append(np.zeros(eye_k.size))
        cones.append(clarabel.PSDTriangleConeT(k))
    blocks.append(np.c_[svec(grams).T, np.zeros(eye_k.size)])  # β I − Σ z G ⪰ 0
    offsets.append(beta * eye_k)
    cones.append(clarabel.PSDTriangleConeT(k))
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    solver = clarabel.DefaultSolver(
        scipy.sparse.csc_matrix((r + 1, r + 1)), np.r_[np.zeros(r), -1.0],
        scipy.sparse.csc_matrix(np.vstack(blocks)), np.concatenate(offsets), cones, settings)
    sol = solver.solve()
    if str(sol.status) not in ("Solved", "AlmostSolved"):
        return None
    x, dual = np.asarray(sol.x), np.asarray(sol.z)
    if x[-1] <= 0:
        return None
    return RateSolution(z=x[:r], t=float(x[-1]), lower=smat(dual[:eye_n.size], n),
                        upper=smat(dual[-eye_k.size:], k))
