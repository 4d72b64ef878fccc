"""Stress matrices too large to hold densely: Ω as a scipy sparse matrix, and a certificate of
its validity for AFC that never forms an N × N dense matrix (scipy only; imported lazily, so the
core install without scipy keeps the dense path of `model.stress`).

The certificate. Let P̄ = [Pᵀ; 1ᵀ] (P normalised, `normalised_configuration`) and A a set of
D + 1 *anchor* agents whose columns P̄_A are affinely independent (`anchor_agents`: a large
simplex; the leaders when they span), F the others. Write Ω'' for the *equilibrium completion*
of Ω_FF: the symmetric matrix with Ω''_FF = Ω_FF and Ω'' P̄ᵀ = 0 exactly,

    Ω''_FA = −Ω_FF P̄_Fᵀ P̄_A⁻ᵀ,   Ω''_AA = P̄_A⁻¹ P̄_F Ω_FF P̄_Fᵀ P̄_A⁻ᵀ.

1. **Inertia** (Sylvester). Every x ∈ ℝ^N is uniquely x = P̄ᵀc + y with y_A = 0 (c = P̄_A⁻ᵀx_A),
   and xᵀΩ''x = y_Fᵀ Ω_FF y_F: Ω'' is congruent to diag(Ω_FF, 0_{D+1}). So Ω'' ⪰ 0 with rank
   N − D − 1 iff Ω_FF ≻ 0, and Ω'' has as many negative eigenvalues as Ω_FF. Those are counted
   exactly by the signs of the pivots of a symmetric LDLᵀ factorisation of Ω_FF (SuperLU with
   diagonal pivoting and a symmetric fill-reducing order, `factor_spd`).
2. **The spectrum near 0.** For x ⊥ range P̄ᵀ, z = Π [0_A; Ω_FF⁻¹ x_F] (Π the projector onto
   (range P̄ᵀ)^⊥) solves Ω''z = x: (Ω''z − x) is supported on A and orthogonal to range P̄ᵀ,
   and P̄_A is invertible, so it vanishes. That operator is the pseudo-inverse of Ω'' on
   (range P̄ᵀ)^⊥; Lanczos on it (ARPACK, largest |1/λ|) gives the eigenvalues of Ω'' nearest 0
   other than its D + 1 exact zeros, λ_{D+2} first, with one sparse factorisation.
3. **Distance to Ω.** E = Ω − Ω'' is zero outside the rows and columns of A, E_FA = R_F P̄_A⁻ᵀ
   with R = Ω P̄ᵀ the equilibrium residual, so δ = ‖E_{:,A}‖₂ + ‖E_{F,A}‖₂ ≥ ‖E‖₂ costs one
   N × (D + 1) product. By Weyl, every eigenvalue of Ω lies within δ of one of Ω'': D + 1 in
   [−δ, δ], the others within δ of the values found in 2.

So Ω is PSD (to −δ) with rank N − D − 1 exactly when the pivots are positive and δ is below the
tolerances, and λ_{D+2}(Ω) ≥ λ_{D+2}(Ω'') − δ: a certificate, not an estimate. The equilibrium
residual ‖ΩP̄ᵀ‖₂/(‖Ω‖₂‖P̄‖₂) is computed directly; λ_max by Lanczos; with leaders, λ_min(Ω_ff)
by the same factorisation (Ω_ff ≻ 0 from its pivots, its value by Lanczos on Ω_ff⁻¹).

Cost at N = 10,000 (2-D cluster design, 35,000 links): a sparse LDLᵀ of ~10⁶ entries and a few
dozen solves, about a second, where the dense eigen-decomposition took minutes and 800 MB.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rigidswarm.model.formations import (
    affine_rank,
    augmented_configuration,
    normalised_configuration,
    validate_leaders,
)

if TYPE_CHECKING:
    from scipy.sparse import csr_matrix

    from rigidswarm.model.stress import StressMetrics

SPARSE_MIN_N = 2000  # designs of this many agents or more are checked and measured sparsely
LOW_EIGENVALUES = 6  # eigenvalues nearest 0 (besides the D + 1 zeros) found by the certificate
LANCZOS_TOL = 1e-9  # relative accuracy of the Lanczos eigenvalues
DENSE_BELOW = 40  # fewer unknowns than this: the small eigenproblems are solved densely


def lanczos_start(n: int) -> np.ndarray:
    """The start vector of every Lanczos run here (``eigsh``'s ``v0``), the same in every run:
    ARPACK's own is random, and the vectors found pick leaders and cluster scales (auto:100 at
    N = 10000 chose other sets run to run, and the scales at random:2000:2 differed by 2e-5)."""
    return np.random.default_rng(0).standard_normal(n)


def is_sparse(omega: Any) -> bool:
    """Is ``omega`` a scipy sparse matrix (or array)?"""
    return hasattr(omega, "tocsr") and hasattr(omega, "nnz")


def sparse_stress_matrix(n: int, edges: Sequence[tuple[int, int]] | np.ndarray,
                         weights: np.ndarray) -> csr_matrix:
    """Ω = B̄ diag(ω) B̄ᵀ (eq. 3) as a CSR matrix: O(N + M) memory (a link listed twice adds up).

    >>> sparse_stress_matrix(3, [(0, 1), (1, 2)], np.array([2.0, 1.0])).toarray().tolist()
    [[2.0, -2.0, 0.0], [-2.0, 3.0, -1.0], [0.0, -1.0, 1.0]]
    """
    from scipy.sparse import coo_matrix

    from rigidswarm.model.stress import edge_array

    w = np.asarray(weights, dtype=float).reshape(-1)
    ij = edge_array(n, edges) if len(w) else np.zeros((0, 2), dtype=int)
    if len(ij) != w.size:
        raise ValueError(f"{len(ij)} edges but {w.size} weights")
    rows = np.concatenate([ij[:, 0], ij[:, 1], ij[:, 0], ij[:, 1]])
    cols = np.concatenate([ij[:, 1], ij[:, 0], ij[:, 0], ij[:, 1]])
    return coo_matrix((np.concatenate([-w, -w, w, w]), (rows, cols)), shape=(n, n)).tocsr()


def anchor_agents(positions: np.ndarray, pool: Sequence[int] | None = None) -> tuple[int, ...]:
    """D + 1 agents of ``pool`` (default all) spanning a large simplex: the farthest from the
    centroid, then each the farthest from the affine hull of those before it (so P̄_A is well
    conditioned). Fewer when the pool does not span ℝ^D."""
    pts = normalised_configuration(np.asarray(positions, dtype=float))
    agents = np.arange(len(pts)) if pool is None else np.asarray(list(pool), dtype=int)
    sub = pts[agents]
    dim = pts.shape[1]
    picked = [int(np.argmax(np.linalg.norm(sub - sub.mean(axis=0), axis=1)))]
    while len(picked) < min(dim + 1, len(agents)):
        rel = sub - sub[picked[0]]
        base = sub[picked[1:]] - sub[picked[0]]
        if base.size:
            q, _ = np.linalg.qr(base.T)
            rel = rel - (rel @ q) @ q.T
        dist = np.linalg.norm(rel, axis=1)
        dist[picked] = -1.0
        if dist.max() <= 1e-9:
            break
        picked.append(int(np.argmax(dist)))
    return tuple(int(agents[k]) for k in picked)


@dataclass(frozen=True, eq=False)
class SymmetricFactor:
    """A sparse symmetric LDLᵀ factorisation (SuperLU, diagonal pivots, symmetric order) of
    an n × n matrix, or None in ``lu`` when it is exactly singular. ``negative`` counts its
    negative pivots: the negative eigenvalues (Sylvester's law of inertia); ``exact_inertia``
    is False when SuperLU had to pivot off the diagonal (then the count is not a certificate)."""

    n: int
    lu: Any
    negative: int
    exact_inertia: bool

    def solve(self, x: np.ndarray) -> np.ndarray:
        return self.lu.solve(x)


def factor_spd(matrix: Any) -> SymmetricFactor:
    """`SymmetricFactor` of a sparse symmetric ``matrix`` (module doc, step 1)."""
    from scipy.sparse.linalg import splu

    csc = matrix.tocsc()
    try:
        lu = splu(csc, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                  options={"SymmetricMode": True})
    except RuntimeError:  # "Factor is exactly singular"
        return SymmetricFactor(csc.shape[0], None, 0, True)
    pivots = lu.U.diagonal()
    exact = bool(np.array_equal(lu.perm_r, lu.perm_c))
    return SymmetricFactor(csc.shape[0], lu, int(np.sum(pivots < 0)), exact)


def _largest_of(matvec: Any, n: int, k: int, which: str) -> np.ndarray:
    """The ``k`` eigenvalues of the symmetric operator ``matvec`` (n × n) largest by ``which``
    ("LA" algebraic, "LM" magnitude): ARPACK, or densely when n is small."""
    from scipy.sparse.linalg import ArpackNoConvergence, LinearOperator, eigsh

    k = max(1, min(k, n - 2))
    if n < DENSE_BELOW:
        dense = np.column_stack([matvec(col) for col in np.eye(n)])
        vals = np.linalg.eigvalsh((dense + dense.T) / 2)
        order = np.argsort(-vals if which == "LA" else -np.abs(vals))
        return vals[order[:k]]
    op = LinearOperator((n, n), matvec=lambda x: matvec(np.ravel(x)), dtype=float)
    try:
        return eigsh(op, k=k, which=which, tol=LANCZOS_TOL, return_eigenvectors=False,
                     ncv=min(n - 1, max(2 * k + 1, 20)), v0=lanczos_start(n))
    except ArpackNoConvergence as exc:  # keep the Ritz values that did converge
        if len(exc.eigenvalues):
            return np.asarray(exc.eigenvalues)
        raise


def extreme_eigenvalue(omega: Any, which: str = "LA") -> float:
    """λ_max ("LA") or λ_min ("SA") of a sparse symmetric Ω by Lanczos."""
    n = omega.shape[0]
    if n < DENSE_BELOW:
        vals = np.linalg.eigvalsh(omega.toarray())
        return float(vals[-1] if which == "LA" else vals[0])
    sign = 1.0 if which == "LA" else -1.0
    return sign * float(_largest_of(lambda x: sign * (omega @ x), n, 1, "LA")[0])


def _without(n: int, removed: Sequence[int]) -> np.ndarray:
    keep = np.ones(n, dtype=bool)
    keep[list(removed)] = False
    return np.flatnonzero(keep)


def follower_lambda_min_sparse(omega: Any, leaders: Sequence[int]) -> float:
    """λ_min(Ω_ff) of a sparse Ω (rows and columns not in ``leaders``): 0 when Ω_ff is exactly
    singular, the most negative eigenvalue found when its LDLᵀ has a negative pivot (at most 0
    when the pivots count the inertia: Lanczos for the smallest eigenvalue of a singular Ω_ff,
    leaders that do not span, can stop at a positive Ritz value), else 1/λ_max(Ω_ff⁻¹) by
    Lanczos on the factorisation."""
    fol = _without(omega.shape[0], leaders)
    block = omega.tocsr()[fol][:, fol]
    factor = factor_spd(block)
    if factor.lu is None:
        return 0.0
    if factor.negative:
        found = extreme_eigenvalue(block, "SA")
        return min(found, 0.0) if factor.exact_inertia else found
    theta = float(np.max(_largest_of(factor.solve, len(fol), 1, "LA")))
    return 1.0 / theta if theta > 0 else 0.0


@dataclass(frozen=True)
class SparseCertificate:
    """What `certify` proves about Ω (module doc): ``low`` are the eigenvalues of Ω'' nearest 0
    besides its D + 1 zeros (ascending), ``kernel`` the eigenvalues of UᵀΩU on an orthonormal
    basis U of range P̄ᵀ (≈ 0), ``delta`` ≥ ‖Ω − Ω''‖₂, ``negative`` the negative eigenvalues of
    Ω'' (pivots; ``inertia_exact`` False when not a certificate), ``singular`` when Ω_FF is
    exactly singular (then Ω'' has more than D + 1 zero eigenvalues)."""

    anchors: tuple[int, ...]
    low: tuple[float, ...]
    kernel: tuple[float, ...]
    delta: float
    negative: int
    inertia_exact: bool
    singular: bool
    lambda_max: float
    lambda_min: float
    residual: float


def certify(omega: Any, positions: np.ndarray, anchors: Sequence[int] | None = None,
            k: int = LOW_EIGENVALUES) -> SparseCertificate:
    """The certificate of the module doc for a sparse symmetric ``omega`` and (N, D)
    ``positions``; ``anchors`` (D + 1 affinely independent agents) default to `anchor_agents`."""
    omega = omega.tocsr()
    pos = normalised_configuration(np.asarray(positions, dtype=float))
    n, dim = pos.shape
    anchors = tuple(anchor_agents(pos) if anchors is None else anchors)
    if len(anchors) != dim + 1 or affine_rank(pos[list(anchors)]) != dim + 1:
        raise ValueError(f"anchors {list(anchors)}: need D + 1 = {dim + 1} affinely independent "
                         "agents")
    pbar = augmented_configuration(pos)  # (D+1) × N
    fol = _without(n, anchors)
    a = list(anchors)
    resid = omega @ pbar.T  # N × (D+1)
    lmax = extreme_eigenvalue(omega, "LA")
    inv_a = np.linalg.inv(pbar[:, a])  # P̄_A⁻¹
    block = omega[fol][:, fol]
    w = block @ pbar[:, fol].T  # Ω_FF P̄_Fᵀ
    e_fa = resid[fol] @ inv_a.T  # R_F P̄_A⁻ᵀ
    e_aa = omega[a][:, a].toarray() - inv_a @ (pbar[:, fol] @ w) @ inv_a.T
    col = np.zeros((n, dim + 1))
    col[fol], col[a] = e_fa, e_aa
    delta = float(np.linalg.norm(col, 2) + np.linalg.norm(e_fa, 2))
    pinv = PseudoInverse.of(omega, pos, anchors, block)
    theta = _largest_of(pinv, n, min(k, n - dim - 1), "LM")
    low = tuple(sorted(float(1.0 / t) for t in theta if t != 0))
    kernel = tuple(float(v) for v in np.linalg.eigvalsh(pinv.basis.T @ (omega @ pinv.basis)))
    lmin = min(min(low, default=0.0), min(kernel))
    if pinv.factor.negative:
        lmin = min(lmin, extreme_eigenvalue(omega, "SA"))
    scale = max(abs(lmax), abs(lmin), 1e-300)
    residual = float(np.linalg.norm(resid, 2) / (scale * np.linalg.norm(pbar, 2)))
    return SparseCertificate(anchors, low, kernel, delta, pinv.factor.negative,
                             pinv.factor.exact_inertia, pinv.singular, lmax, lmin, residual)


@dataclass(frozen=True, eq=False)
class PseudoInverse:
    """x ↦ Π [0_A; Ω_FF⁻¹ (Πx)_F]: the pseudo-inverse of the equilibrium completion Ω'' on
    (range P̄ᵀ)^⊥ (module doc, step 2), from one `SymmetricFactor` of Ω_FF (of Ω_FF + τI,
    τ = 1e-12 λ_max, when Ω_FF is exactly singular: ``singular``). ``basis`` is U, an
    orthonormal basis of range P̄ᵀ (P normalised)."""

    basis: np.ndarray
    followers: np.ndarray
    factor: SymmetricFactor
    singular: bool

    @classmethod
    def of(cls, omega: Any, positions: np.ndarray, anchors: Sequence[int],
           block: Any = None) -> PseudoInverse:
        """For a sparse symmetric ``omega`` and its anchors (``block``: Ω_FF if known)."""
        pos = normalised_configuration(np.asarray(positions, dtype=float))
        n = pos.shape[0]
        fol = _without(n, anchors)
        if block is None:
            block = omega.tocsr()[fol][:, fol]
        factor = factor_spd(block)
        singular = factor.lu is None
        if singular:  # more zeros: find them on Ω_FF + τI (τ tiny against λ_max)
            from scipy.sparse import identity

            tau = 1e-12 * max(abs(extreme_eigenvalue(omega, "LA")), 1e-300)
            factor = factor_spd(block + tau * identity(len(fol), format="csr"))
        basis = np.linalg.qr(augmented_configuration(pos).T)[0]
        return cls(basis, fol, factor, singular)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        u = self.basis
        x = x - u @ (u.T @ x)
        z = np.zeros(u.shape[0])
        z[self.followers] = self.factor.solve(x[self.followers])
        return z - u @ (u.T @ z)

    def low_modes(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` eigenpairs of Ω'' nearest 0 on (range P̄ᵀ)^⊥ (ascending |λ|: μ, V), by
        Lanczos on this operator (the modes that pinning leaders must hold)."""
        from scipy.sparse.linalg import LinearOperator, eigsh

        n = self.basis.shape[0]
        k = min(k, n - self.basis.shape[1] - 1)
        op = LinearOperator((n, n), matvec=lambda x: self(np.ravel(x)), dtype=float)
        theta, vecs = eigsh(op, k=k, which="LM", tol=1e-6, ncv=min(n - 1, max(2 * k + 1, 20)),
                            v0=lanczos_start(n))
        mu = 1.0 / theta
        order = np.argsort(np.abs(mu))
        return mu[order], vecs[:, order]


def certified_anchors(positions: np.ndarray, leaders: Sequence[int]) -> tuple[int, ...]:
    """The anchors of the certificate: D + 1 of the leaders when they span (their Ω_ff is then
    the certificate's Ω_FF, or a principal submatrix of it), else `anchor_agents`."""
    dim = positions.shape[1]
    if len(leaders) >= dim + 1 and affine_rank(positions[list(leaders)]) == dim + 1:
        return anchor_agents(positions, leaders)
    return anchor_agents(positions)


def sparse_stress_metrics(omega: Any, positions: np.ndarray,
                          edges: Sequence[tuple[int, int]] | None = None,
                          leaders: Sequence[int] = (), rank_tol: float = 1e-7
                          ) -> tuple[StressMetrics, SparseCertificate]:
    """`model.stress.stress_metrics` for a sparse Ω, from `certify`: ``eigenvalues`` are only
    those computed (the D + 1 on range P̄ᵀ, the `LOW_EIGENVALUES` nearest 0 above them, λ_max;
    ``spectrum`` = "partial"), and the rank counts the eigenvalues of Ω'' beyond its D + 1
    zeros that are above ``rank_tol`` · max|λ| + δ (a count of the computed ones when some are
    not: then the rank is at most that)."""
    from rigidswarm.model.stress import StressMetrics

    positions = np.asarray(positions, dtype=float)
    n, dim = positions.shape
    if omega.shape != (n, n):
        raise ValueError(f"stress matrix is {omega.shape}, expected ({n}, {n}) for {n} agents")
    leaders = sorted(validate_leaders(leaders, n))
    sym = ((omega + omega.T) / 2).tocsr()
    cert = certify(sym, positions, certified_anchors(positions, leaders))
    scale = max(abs(cert.lambda_max), abs(cert.lambda_min), 1e-300)
    small = sum(1 for v in cert.low if abs(v) <= rank_tol * scale + cert.delta)
    kernel_rank = 0 if cert.delta <= rank_tol * scale else sum(
        1 for v in cert.kernel if abs(v) > rank_tol * scale)
    rank = n - dim - 1 - small - (1 if cert.singular and not small else 0) + kernel_rank
    eig = sorted([*cert.kernel, *cert.low, cert.lambda_max])
    if edges is None:
        upper = __import__("scipy.sparse", fromlist=["triu"]).triu(sym, k=1).tocoo()
        keep = np.abs(upper.data) > 1e-12 * max(float(np.abs(sym.data).max(initial=0)), 1e-300)
        edges = list(zip(upper.row[keep].tolist(), upper.col[keep].tolist(), strict=True))
        weights = -upper.data[keep]
    else:
        ij = np.asarray(edges, dtype=int).reshape(-1, 2)
        weights = -np.asarray(sym[ij[:, 0], ij[:, 1]]).ravel()
    degree = np.bincount(np.asarray(edges, dtype=int).reshape(-1), minlength=n)
    ld2 = float(eig[dim + 1]) if len(eig) > dim + 1 else 0.0
    lmax = cert.lambda_max
    leaders_span = follower_min = None
    if leaders:
        leaders_span = affine_rank(positions[leaders]) == dim + 1
        follower_min = follower_lambda_min_sparse(sym, leaders)
    metrics = StressMetrics(
        n_agents=n, dimension=dim, n_edges=len(edges), eigenvalues=[float(v) for v in eig],
        lambda_min=float(cert.lambda_min), lambda_d2=ld2, lambda_max=float(lmax),
        convergence_ratio=ld2 / lmax if lmax > 0 else 0.0,
        condition_number=lmax / ld2 if ld2 > 0 else float("inf"), rank=int(rank),
        expected_rank=n - dim - 1, null_residual=cert.residual,
        max_degree=int(degree.max(initial=0)), n_positive=int(np.sum(weights > 0)),
        n_negative=int(np.sum(weights < 0)), leaders=leaders, leaders_span=leaders_span,
        follower_lambda_min=follower_min, spectrum="partial")
    return metrics, cert
