"""The small SDPs of a heal (K = N − D − 1 ≤ 12), handed to Clarabel directly (no cvxpy, no
rank-one IPM).

**The rate SDP.** On a fixed set of links S with ω = B z (B an orthonormal basis of ker E_S, so every ω is an
exact equilibrium, eq. 4/7) the fastest stress is the small SDP in (z, t)

    maximise t   s.t.   t I ⪯ Σ_r z_r H_r,   [Σ_r z_r G_r ⪰ 0],   Σ_r z_r G_r ⪯ β I

with G_r = Ψ_S diag(b_r) Ψ_Sᵀ (eq. 8–9b/c on S) and H_r = G_r (the rate λ_{D+2}/λ_max), or
H_r = B̄_ff diag(b_r) B̄_ffᵀ (the followers' rate λ_min(Ω_ff)/λ_max of a leader-aware epoch;
then Σ z_r G_r ⪰ 0 keeps Ω a stress). It has a handful of variables and two or three cones of
size ≤ N, so cvxpy's canonicalisation took ~80 % of a solve (5–6 ms of 6–7 ms at K = 7);
building Clarabel's data here takes ~0.1 ms. The multipliers X₁ of the rate cone and X₂ of the
upper cone (tr X₁ = 1) price the links not in S (`designer.healing.rate_gradient`).

**The costed P1** of a heal (`costed_p1`): P1 (eq. 9) with per-link costs c_e ≥ 0,

    minimise Σ_e c_e u_e − α ψᵀω   s.t.   −u ≤ ω_C ≤ u,   γI ⪯ Ψ diag(ω) Ψᵀ ⪯ βI,   F ω = 0

(u only on the links C with c_e > 0: the surviving links of a heal are free; F orthonormal rows
spanning those of E). At these sizes Clarabel's sparse KKT system solves it several times faster
than the rank-one IPM of designer/conic.py (whose per-iteration cost is Python overhead here):
2–8 ms against 13–30 ms on the cuts of polygon-10 and the cube, the same support on every one.
Solved to 1e-9 (gap and feasibility; Clarabel's default 1e-8 left a zero weight at 8e-7 of the
largest on a cut of xiao-6, beside the 1e-6 at which P1's weights are pruned). Its optimum is
not unique on symmetric formations, and the heal takes the new links strongest first: at
Clarabel's default step fraction 0.99 a cut of the cube ended on a point of the optimal face
where the two links that heal were the weakest of six (0.0726 against 0.0748), and the heal
added 4 links instead of 2. With steps of at most 0.9 of the way to the boundary the iterates
stay nearer the central path, whose limit is the analytic centre of the optimal face (the most
even spread over symmetric alternatives, where the rank-one IPM ends too): those two are then
the strongest, as with the IPM.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import scipy.sparse

from rigidswarm.designer.p1_fast import row_basis

SQRT2 = float(np.sqrt(2.0))
COSTED_P1_TOL = 1e-9  # Clarabel's gap and feasibility tolerances for `costed_p1` (module doc)
COSTED_P1_STEP = 0.9  # ... and its step fraction (default 0.99): ends nearer the central path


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

    >>> g = np.array([np.diag([1.0, 2.0, 4.0])])   # one stress: t = λ_min/λ_max at z = 1/4
    >>> sol = max_rate(g, 1.0)
    >>> round(sol.t, 6), round(float(sol.z[0]), 6)
    (0.25, 0.25)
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
    solved = _solve(np.r_[np.zeros(r), -1.0], np.vstack(blocks), np.concatenate(offsets), cones)
    if solved is None:
        return None
    x, dual = solved
    if x[-1] <= 0:
        return None
    return RateSolution(z=x[:r], t=float(x[-1]), lower=smat(dual[:eye_n.size], n),
                        upper=smat(dual[-eye_k.size:], k))


def _solve(q: np.ndarray, a: np.ndarray, b: np.ndarray, cones: list, tol: float | None = None,
           step_fraction: float | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """Clarabel on min qᵀx s.t. b − A x ∈ cones (a linear objective); (x, z) or None when it
    ends without a solution. ``tol``: its gap and feasibility tolerances, ``step_fraction`` its
    largest step to the cone boundary (defaults: Clarabel's)."""
    import clarabel

    settings = clarabel.DefaultSettings()
    settings.verbose = False
    if tol is not None:
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = tol
    if step_fraction is not None:
        settings.max_step_fraction = step_fraction
    n = q.size
    sol = clarabel.DefaultSolver(scipy.sparse.csc_matrix((n, n)), q, scipy.sparse.csc_matrix(a),
                                 b, cones, settings).solve()
    if str(sol.status) not in ("Solved", "AlmostSolved"):
        return None
    return np.asarray(sol.x), np.asarray(sol.z)


def costed_p1(psi_matrix: np.ndarray, psi: np.ndarray, e: np.ndarray, alpha: float,
              beta: float, gamma: float, costs: np.ndarray) -> np.ndarray | None:
    """The costed P1 of the module doc on m candidate links: ``psi_matrix`` Ψ (K × m), ``psi``
    ψ = diag(ΨᵀΨ), ``e`` E (eq. 7), ``costs`` c ≥ 0 (m). Returns ω, or None when Clarabel
    finds none (e.g. infeasible).

    >>> from rigidswarm.designer.problem import p1_data
    >>> from rigidswarm.model.formations import load_formation
    >>> d = p1_data(load_formation("xiao-6").positions)
    >>> w = costed_p1(d.psi_matrix, d.psi, d.e, 0.8, 1.0, 0.1, np.ones(d.m))
    >>> int(np.sum(np.abs(w) > 1e-6 * np.abs(w).max()))   # the 10 links of P1 at alpha = 0.8
    10
    """
    import clarabel

    m, k = psi.size, psi_matrix.shape[0]
    costed = np.flatnonzero(costs > 0)
    _, _, f = row_basis(e)
    links = svec(np.einsum("ke,le->ekl", psi_matrix, psi_matrix)).T  # svec(ψ_e ψ_eᵀ), columns
    eye = svec(np.eye(k))
    pick = np.zeros((costed.size, m))
    pick[np.arange(costed.size), costed] = 1.0
    ident = np.eye(costed.size)
    # x = (ω, u): F ω = 0; u − ω_C ≥ 0, u + ω_C ≥ 0; Ψ diag(ω) Ψᵀ − γI ⪰ 0; βI − Ψ diag(ω) Ψᵀ ⪰ 0
    a = np.block([[f, np.zeros((f.shape[0], costed.size))], [pick, -ident], [-pick, -ident],
                  [-links, np.zeros((eye.size, costed.size))],
                  [links, np.zeros((eye.size, costed.size))]])
    b = np.r_[np.zeros(f.shape[0] + 2 * costed.size), -gamma * eye, beta * eye]
    cones = [clarabel.ZeroConeT(f.shape[0]), clarabel.NonnegativeConeT(2 * costed.size),
             clarabel.PSDTriangleConeT(k), clarabel.PSDTriangleConeT(k)]
    solved = _solve(np.r_[-alpha * psi, costs[costed]], a, b, cones, COSTED_P1_TOL,
                    COSTED_P1_STEP)
    return None if solved is None else solved[0][:m]
