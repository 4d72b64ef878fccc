"""A primal–dual interior-point method for P1 on a candidate set, using its rank-one structure.

The restricted problem (edges k = 1..m with ψ_k = column k of Ψ, A(ω) = Σ_k ω_k ψ_k ψ_kᵀ =
Ψ diag(ω) Ψᵀ, and an elastic variable s ≥ 0 that makes every candidate set feasible):

    minimise    cᵀt − α ψᵀω + ρ s
    subject to  S₁ = A(ω) − (γ − s) I ⪰ 0,   S₂ = β I − A(ω) ⪰ 0       (P1, eq. 9b–c)
                t − ω ≥ 0,  t + ω ≥ 0,  s ≥ 0,   F ω = 0                 (|ω| ≤ t; eq. 9d)

F has orthonormal rows spanning the row space of E (eq. 7) on the candidates. Its dual:

    maximise    γ tr X₁ − β tr X₂
    subject to  |α ψ_k + ψ_kᵀ (X₁ − X₂) ψ_k − (Fᵀ y)_k| ≤ c_k  (every k),  tr X₁ ≤ ρ,  X₁, X₂ ⪰ 0.

With s = 0 and tr X₁ < ρ, a solution solves P1 itself (the penalty is exact).

Method: infeasible-dual, feasible-primal path following with the HKM direction and Mehrotra's
predictor–corrector (Helmberg, Rendl, Vanderbei & Wolkowicz 1996; Kojima, Shindoh & Hara 1997;
Monteiro 1997; as in SDPT3). The start ω = 0, t = 1, s = γ + 1 is strictly feasible, so only the
dual residuals are driven to zero. For rank-one constraint matrices the Schur complement is

    M = (Ψᵀ X₁ Ψ) ∘ (Ψᵀ S₁⁻¹ Ψ) + (Ψᵀ X₂ Ψ) ∘ (Ψᵀ S₂⁻¹ Ψ)          (m × m, Hadamard products)

(the structure DSDP exploits). Its Gram factors are gathered from N × N matrices (``Links``), so
one iteration costs O(N²K + m² + m³ + m²r) (r = rank F) with K = N − D − 1 instead of the O(K⁶) of
a generic conic KKT system with two dense K × K cones.

Leader-aware variant (``followers``): with leaders L and followers F, the followers converge at
the rate λ_min(Ω_ff), Ω_ff = Σₖ ωₖ φₖφₖᵀ with φₖ = b̄ₖ restricted to F, again rank one a link. The
constraint Ω_ff(ω) − (γ_ff − s) I ⪰ 0 joins as a second lower cone (relaxed by the same s), γ
becomes a floor that keeps Ψ diag(ω) Ψᵀ ≻ 0 (a valid stress), the dual gains X_ff ⪰ 0 with
γ_ff tr X_ff in the objective, φₖᵀX_ffφₖ in the k-th constraint and tr X₁ + tr X_ff ≤ ρ, and
M gains (ΦᵀX_ffΦ) ∘ (ΦᵀS_ff⁻¹Φ). Its Newton directions get FOLLOWER_REFINE_STEPS steps of iterative
refinement (residual of H dω + Fᵀdy = r, F dω = −Fω with the stored H, solved again with the
same factors; O(m²) each) and its steps stop at FOLLOWER_STEP_FRACTION of the way to the cones'
boundaries: without either, the dual residual stalled at 1e-7–1e-6, masters ended
``optimal_inaccurate`` and some took 3–4× P1's iterations. P1 alone reaches its 1e-9 without
them and is left bit-for-bit unchanged.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse

STEP_FRACTION = 0.98
# The leader-aware design: a shorter step (further from the cones' boundaries) and three steps
# of iterative refinement. Measured on its masters (random:50–100 agents, 2-D/3-D): at 0.98 the
# dual step was blocked by the X_ff cone for tens of iterations (a 700-link master at
# random:100:2 took 92 iterations, 27 at 0.95, 25 at 0.9), and with one refinement step the
# final masters stalled at a gap or dual residual of 2e-7–6e-7 (random:50:3 now 7e-8).
FOLLOWER_STEP_FRACTION = 0.9
FOLLOWER_REFINE_STEPS = 3
REFINE_BELOW_TOL = 1e-7  # ... only in solves to a tolerance below this (3 steps cost as much as
# the Cholesky at m ~ 300; the intermediate masters, solved to 1e-5, do not need them)
STALL_ITERATIONS = 4  # stop when the merit has not improved for this many iterations


@dataclass(frozen=True, eq=False)
class ConicResult:
    """Primal (ω, t, s) and dual (X₁, X₂, y, z) of the restricted problem, with residuals."""

    w: np.ndarray
    s: float
    x1: np.ndarray
    x2: np.ndarray
    y: np.ndarray  # multipliers of F ω = 0 (F with orthonormal rows)
    primal_objective: float
    dual_objective: float
    dual_residual: float  # ‖stationarity residual‖∞, relative to 1 + ‖(c, αψ)‖∞
    iterations: int
    converged: bool
    x_ff: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # of Ω_ff ⪰ γ_ff I
    point: _Point | None = None  # the iterate returned: ``start`` of a tighter solve of it


def _min_step(x: np.ndarray, dx: np.ndarray) -> float:
    """Largest a ≤ 1 with x + a·dx ≥ 0 (vectors)."""
    neg = dx < 0
    if not np.any(neg):
        return 1.0
    return float(min(1.0, np.min(-x[neg] / dx[neg])))


def _min_step_psd(inv_lower: np.ndarray, dx: np.ndarray) -> float:
    """Largest a ≤ 1 with X + a·dX ⪰ 0, X = LLᵀ: λ_min(L⁻¹ dX L⁻ᵀ) decides (``inv_lower`` is
    L⁻¹; the matrices are small, K ≤ a few hundred, so products and numpy's eigvalsh beat
    triangular solves through scipy's checked wrappers: 30 % of a cluster's P1 time)."""
    t = inv_lower @ dx @ inv_lower.T
    lam = float(np.linalg.eigvalsh((t + t.T) / 2)[0])
    return 1.0 if lam >= 0 else min(1.0, -1.0 / lam)


def _inverse_factor(a: np.ndarray) -> np.ndarray:
    """L⁻¹ for the Cholesky factor L of a symmetric positive definite ``a`` (LinAlgError when
    it is not): LAPACK potrf and trtri, without scipy's argument checks."""
    lower, info = scipy.linalg.lapack.dpotrf(a, lower=1, clean=1)
    if info != 0:
        raise np.linalg.LinAlgError("matrix is not positive definite")
    inv, info = scipy.linalg.lapack.dtrtri(lower, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError("singular Cholesky factor")
    return inv


def _robust_cholesky(a: np.ndarray) -> tuple[np.ndarray, bool]:
    """Cholesky factor of a symmetric positive definite matrix; near the optimum the Schur
    complement is ill-conditioned, so failed factorisations are retried with a diagonal shift
    growing from 1e-14·max diag (standard in SDPT3/SeDuMi-type solvers)."""
    shift = 0.0
    top = float(np.max(np.abs(np.diag(a)), initial=1.0))
    for _ in range(6):
        try:
            return scipy.linalg.cho_factor(a + shift * np.eye(a.shape[0]) if shift else a,
                                           lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            shift = top * (1e-14 if shift == 0.0 else 100 * shift / top)
    raise np.linalg.LinAlgError("Schur complement not positive definite")


def _sym(a: np.ndarray) -> np.ndarray:
    return (a + a.T) / 2


@dataclass(frozen=True, eq=False)
class Links:
    """The constraint vectors of the links k = (head_k, tail_k) of a candidate subset: column k of
    Ψ = QᵀB̄ is ψ_k = Q[head_k] − Q[tail_k] (B̄ has column e_i − e_j, Q is N × K).

    Quadratic forms in Ψ go through the N × N matrix M = Q A Qᵀ, since ΨᵀAΨ = B̄ᵀ M B̄:

        (ΨᵀAΨ)_kl = M[h_k, h_l] − M[h_k, t_l] − M[t_k, h_l] + M[t_k, t_l],

    products with the sparse B̄ (two entries a column) of O(Nm) and O(m²) instead of the O(K m²)
    of a product with Ψ."""

    q: np.ndarray
    head: np.ndarray
    tail: np.ndarray

    @property
    def m(self) -> int:
        return int(self.head.size)

    @functools.cached_property
    def _incidence_t(self) -> scipy.sparse.csr_array:
        """B̄ᵀ (m × N, sparse)."""
        k = np.arange(self.m)
        return scipy.sparse.csr_array(
            (np.r_[np.ones(self.m), -np.ones(self.m)], (np.r_[k, k], np.r_[self.head, self.tail])),
            shape=(self.m, self.q.shape[0]))

    def _m(self, a: np.ndarray) -> np.ndarray:
        return self.q @ a @ self.q.T

    def gram(self, a: np.ndarray) -> np.ndarray:
        """ΨᵀAΨ = B̄ᵀ (Q A Qᵀ) B̄ for a symmetric K × K matrix A (m × m)."""
        bt = self._incidence_t
        return np.asarray(bt @ (bt @ self._m(a)).T)

    def quad_diag(self, a: np.ndarray) -> np.ndarray:
        """diag(ΨᵀAΨ) = (ψ_kᵀ A ψ_k)_k for any K × K matrix A."""
        mm = self._m(a)
        h, t = self.head, self.tail
        return mm[h, h] + mm[t, t] - mm[h, t] - mm[t, h]

    def congruence(self, w: np.ndarray) -> np.ndarray:
        """Ψ diag(ω) Ψᵀ = Qᵀ Ω(ω) Q with the N × N stress matrix Ω(ω) = B̄ diag(ω) B̄ᵀ (eq. 3)."""
        n = self.q.shape[0]
        h, t = self.head, self.tail
        flat = np.concatenate([h * n + h, t * n + t, h * n + t, t * n + h])
        omega = np.bincount(flat, np.concatenate([w, w, -w, -w]), minlength=n * n)
        return _sym(self.q.T @ omega.reshape(n, n) @ self.q)


def follower_links(links: Links, followers: np.ndarray) -> Links:
    """The same links with φₖ = (e_head − e_tail) restricted to ``followers`` (zero for a link
    between two leaders): Links over the N × N_f selection matrix, so that Σₖ ωₖ φₖφₖᵀ = Ω_ff."""
    return Links(np.eye(links.q.shape[0])[:, np.asarray(followers, dtype=int)], links.head,
                 links.tail)


@dataclass(frozen=True, eq=False)
class _Variables:
    """Primal ω, t, s with slacks S₁ (one per lower cone), S₂, l₁ = t − ω, l₂ = t + ω and dual
    X₁ (one per lower cone), X₂, z₁, z₂, z₃ (of l₁, l₂, s), y (of F ω = 0): an iterate, or a
    direction in the same space."""

    w: np.ndarray
    t: np.ndarray
    s: float
    s1: tuple[np.ndarray, ...]
    s2: np.ndarray
    l1: np.ndarray
    l2: np.ndarray
    x1: tuple[np.ndarray, ...]
    x2: np.ndarray
    z1: np.ndarray
    z2: np.ndarray
    z3: float
    y: np.ndarray


@dataclass(frozen=True, eq=False)
class _Point(_Variables):
    """An interior iterate (slacks carried along rather than recomputed, so that cancellation
    cannot put them on their cone's boundary)."""

    def complementarity(self) -> float:
        return float(sum(np.vdot(x, s) for x, s in zip(self.x1, self.s1, strict=True))
                     + np.vdot(self.x2, self.s2) + self.z1 @ self.l1 + self.z2 @ self.l2
                     + self.z3 * self.s)


@dataclass(frozen=True, eq=False)
class _Step(_Variables):
    """A search direction; the slack directions follow from dω, dt, ds."""

    def lengths(self, p: _Point, n: _Newton) -> tuple[float, float]:
        """Largest primal and dual step lengths ≤ 1 that stay in the cones."""
        ap = min(*(_min_step_psd(c, d) for c, d in zip(n.c1, self.s1, strict=True)),
                 _min_step_psd(n.c2, self.s2),
                 _min_step(p.l1, self.l1), _min_step(p.l2, self.l2),
                 _min_step(np.array([p.s]), np.array([self.s])))
        ad = min(*(_min_step_psd(c, d) for c, d in zip(n.cx1, self.x1, strict=True)),
                 _min_step_psd(n.cx2, self.x2),
                 _min_step(p.z1, self.z1), _min_step(p.z2, self.z2),
                 _min_step(np.array([p.z3]), np.array([self.z3])))
        return ap, ad

    def take(self, p: _Point, ap: float, ad: float) -> _Point:
        return _Point(
            w=p.w + ap * self.w, t=p.t + ap * self.t, s=p.s + ap * self.s,
            s1=tuple(_sym(a + ap * d) for a, d in zip(p.s1, self.s1, strict=True)),
            s2=_sym(p.s2 + ap * self.s2),
            l1=p.l1 + ap * self.l1, l2=p.l2 + ap * self.l2,
            x1=tuple(_sym(a + ad * d) for a, d in zip(p.x1, self.x1, strict=True)),
            x2=_sym(p.x2 + ad * self.x2),
            z1=p.z1 + ad * self.z1, z2=p.z2 + ad * self.z2, z3=p.z3 + ad * self.z3,
            y=p.y + ad * self.y,
        )


@dataclass(frozen=True, eq=False)
class _Cones:
    """The constraint vectors of the lower cones S₁ⱼ = Aⱼ(ω) − (γⱼ − s) I ⪰ 0 (``lower``, with
    ``gammas``) and of the upper cone S₂ = β I − A(ω) ⪰ 0 (``upper``, A = Ψ diag(ω) Ψᵀ).
    P1 has one lower cone on the upper cone's links; the leader-aware design adds the follower
    block Ω_ff(ω) as a second."""

    lower: tuple[Links, ...]
    gammas: tuple[float, ...]
    upper: Links

    def adjoint(self, x_lower: tuple[np.ndarray, ...], x_upper: np.ndarray) -> np.ndarray:
        """Σⱼ Aⱼ*(X₁ⱼ) − A*(X₂) as (Σⱼ ψⱼ,ₖᵀX₁ⱼψⱼ,ₖ − ψₖᵀX₂ψₖ)ₖ, one quadratic form per set of links."""
        total = self.upper.quad_diag(
            sum((x for lk, x in zip(self.lower, x_lower, strict=True) if lk is self.upper),
                start=-x_upper))
        for lk, x in zip(self.lower, x_lower, strict=True):
            if lk is not self.upper:
                total += lk.quad_diag(x)
        return total

    def images(self, w: np.ndarray) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
        """(Aⱼ(ω))ⱼ and A(ω)."""
        up = self.upper.congruence(w)
        return tuple(up if lk is self.upper else lk.congruence(w) for lk in self.lower), up


@dataclass(frozen=True, eq=False)
class _Newton:
    """The factorised Newton system at an iterate (HKM direction, t and s eliminated):

        H dω + Fᵀ dy = rhs,  F dω = −F ω,
        H = Σⱼ (ΨⱼᵀX₁ⱼΨⱼ)∘(ΨⱼᵀS₁ⱼ⁻¹Ψⱼ) + (ΨᵀX₂Ψ)∘(ΨᵀS₂⁻¹Ψ) + diag(4 d₁d₂/(d₁+d₂)) − u uᵀ/(τ + d₃)

    with d_i = z_i/l_i, u_k = Σⱼ ψⱼ,ₖᵀX₁ⱼS₁ⱼ⁻¹ψⱼ,ₖ, τ = Σⱼ tr X₁ⱼS₁ⱼ⁻¹; H = LLᵀ, V = L⁻¹Fᵀ,
    VᵀV = FH⁻¹Fᵀ."""

    c1: tuple[np.ndarray, ...]  # L⁻¹ of S₁ⱼ = LLᵀ (step lengths)
    c2: np.ndarray
    cx1: tuple[np.ndarray, ...]  # ... of X₁ⱼ
    cx2: np.ndarray
    s1inv: tuple[np.ndarray, ...]
    s2inv: np.ndarray
    u1: np.ndarray
    tau: float
    d1: np.ndarray
    d2: np.ndarray
    d3: float
    chol: np.ndarray
    v_f: np.ndarray
    schur_f: tuple[np.ndarray, bool] | None
    r_w: np.ndarray
    r_t: np.ndarray
    r_s: float
    h: np.ndarray | None  # H (its lower triangle holds it) when the directions are refined

    @staticmethod
    def build(p: _Point, cones: _Cones, f: np.ndarray, r_w: np.ndarray, r_t: np.ndarray,
              r_s: float, refine: bool = False) -> _Newton:
        """Raises LinAlgError when round-off has made the system numerically singular."""
        c1, cx1 = tuple(map(_inverse_factor, p.s1)), tuple(map(_inverse_factor, p.x1))
        c2, cx2 = _inverse_factor(p.s2), _inverse_factor(p.x2)
        s1inv = tuple(c.T @ c for c in c1)  # S⁻¹ = L⁻ᵀ L⁻¹
        s2inv = c2.T @ c2
        h = cones.upper.gram(p.x2)
        h *= cones.upper.gram(s2inv)
        u1 = np.zeros(cones.upper.m)
        tau = 0.0
        for lk, x, sinv in zip(cones.lower, p.x1, s1inv, strict=True):
            g = lk.gram(x)
            g *= lk.gram(sinv)
            h += g
            del g
            u1 += lk.quad_diag(x @ sinv)
            tau += float(np.vdot(x, sinv))
        d1, d2, d3 = p.z1 / p.l1, p.z2 / p.l2, p.z3 / p.s
        h[np.diag_indices(h.shape[0])] += 4 * d1 * d2 / (d1 + d2)
        # h −= u uᵀ/(τ + d₃) on the lower triangle, the only one the Cholesky factorisation reads
        h = scipy.linalg.blas.dsyr(-1.0 / (tau + d3), u1, lower=1, a=h, overwrite_a=1)
        chol = _robust_cholesky(h)[0]
        v_f = scipy.linalg.solve_triangular(chol, f.T, lower=True, check_finite=False)
        schur_f = _robust_cholesky(v_f.T @ v_f) if f.shape[0] else None
        return _Newton(c1, c2, cx1, cx2, s1inv, s2inv, u1, tau, d1, d2, d3, chol, v_f, schur_f,
                       r_w, r_t, r_s, h if refine else None)

    def _saddle(self, rhs_w: np.ndarray, rhs_f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dω, dy) with H dω + Fᵀ dy = rhs_w, F dω = rhs_f, from H = LLᵀ and V = L⁻¹Fᵀ."""
        a = scipy.linalg.solve_triangular(self.chol, rhs_w, lower=True, check_finite=False)
        dy = np.zeros(0)
        if self.schur_f is not None:
            dy = scipy.linalg.cho_solve(self.schur_f, self.v_f.T @ a - rhs_f)
            a = a - self.v_f @ dy
        dw = scipy.linalg.solve_triangular(self.chol, a, lower=True, trans="T",
                                           check_finite=False)
        return dw, dy

    def direction(self, p: _Point, cones: _Cones, f: np.ndarray, r1: tuple[np.ndarray, ...],
                  r2: np.ndarray, q1: np.ndarray, q2: np.ndarray, q3: float) -> _Step:
        """Newton direction for the complementarity targets ΔX_j = R_j − sym(X_j ΔS_j S_j⁻¹),
        Δz = q − (z/l) Δl (R_j and q hold the μ-terms and Mehrotra's corrections)."""
        d1, d2, d3, dsum = self.d1, self.d2, self.d3, self.d1 + self.d2
        rhs_w = -self.r_w + cones.adjoint(r1, r2) - q1 + q2
        rhs_t = -self.r_t + q1 + q2
        rhs_s = -self.r_s + sum(float(np.trace(r)) for r in r1) + q3
        rhs_w = rhs_w - (d2 - d1) / dsum * rhs_t - self.u1 * rhs_s / (self.tau + d3)
        dw, dy = self._saddle(rhs_w, -(f @ p.w))
        for _ in range(FOLLOWER_REFINE_STEPS if self.h is not None else 0):
            # iterative refinement: round-off in the ill-conditioned H (and the shifted
            # Cholesky) left the follower cone's dual residual stalled near 1e-7
            h_dw = scipy.linalg.blas.dsymv(1.0, self.h, dw, lower=1)
            ew, ey = self._saddle(rhs_w - h_dw - f.T @ dy, -(f @ p.w) - f @ dw)
            dw, dy = dw + ew, dy + ey
        dt = (rhs_t - (d2 - d1) * dw) / dsum
        ds = (rhs_s - self.u1 @ dw) / (self.tau + d3)
        lower, ads = cones.images(dw)
        ds1 = tuple(a + ds * np.eye(a.shape[0]) for a in lower)
        dl1, dl2 = dt - dw, dt + dw
        return _Step(
            w=dw, t=dt, s=float(ds), s1=ds1, s2=-ads, l1=dl1, l2=dl2,
            x1=tuple(r - _sym(x @ d @ si)
                     for r, x, d, si in zip(r1, p.x1, ds1, self.s1inv, strict=True)),
            x2=r2 + _sym(p.x2 @ ads @ self.s2inv),
            z1=q1 - d1 * dl1, z2=q2 - d2 * dl2, z3=float(q3 - d3 * ds), y=dy,
        )


def solve_restricted(
    links: Links,
    psi_vec: np.ndarray,
    f: np.ndarray,
    c: np.ndarray,
    alpha: float,
    beta: float,
    gamma: float,
    rho: float,
    tol: float = 1e-10,
    max_iter: int = 100,
    followers: Links | None = None,
    gamma_ff: float = 0.0,
    start: ConicResult | None = None,
) -> ConicResult:
    """Solve the restricted problem of the module doc; ``links`` gives Ψ (K × m), ``psi_vec`` ψ (m),
    ``f`` is F (r × m, orthonormal rows), ``c`` the L1 weights (m). With ``followers`` (the
    links' vectors φₖ = b̄ₖ restricted to the followers, see `follower_links`) the leader-aware
    constraint Ω_ff(ω) − (γ_ff − s) I ⪰ 0 is a second lower cone, and ``gamma`` is the floor
    on Ψ diag(ω) Ψᵀ that keeps Ω a valid stress; ``gamma`` = 0 drops that cone (right when
    there are D + 1 spanning leaders: then Q_ff is square and invertible and λ_min(Ψ diag(ω) Ψᵀ)
    ≥ λ_min(Ω_ff) > 0 follows). ``start``: the answer to this same problem at a looser ``tol``,
    whose iterate the path continues from: the iterations a solve to ``tol`` would take after
    that point, without the ones before it (the last master of a column generation, solved
    again on the same links to the final accuracy). Pure numpy in/out."""
    if max_iter < 1:
        raise ValueError(f"max_iter = {max_iter}: at least one interior-point iteration is needed")
    if start is not None and (start.point is None or start.w.size != links.m):
        raise ValueError("start must be an answer of solve_restricted to the same problem")
    if followers is None:
        cones = _Cones((links,), (gamma,), links)
    elif gamma > 0:
        cones = _Cones((links, followers), (gamma, gamma_ff), links)
    else:
        cones = _Cones((followers,), (gamma_ff,), links)
    k, m = links.q.shape[1], links.m
    sizes = [lk.q.shape[1] for lk in cones.lower]
    lin = -alpha * psi_vec  # objective coefficient of ω
    scale = 1.0 + max(float(np.max(np.abs(c), initial=0.0)), float(np.max(np.abs(lin))))
    # primal: ω = 0, t = 1, s = max γⱼ + 1 is strictly feasible; dual: interior, r_t = r_s = 0
    s0 = max(cones.gammas) + 1.0
    z0 = np.maximum(c / 2, 1e-3)
    p = _Point(w=np.zeros(m), t=np.ones(m), s=s0,
               s1=tuple((s0 - g) * np.eye(n) for g, n in zip(cones.gammas, sizes, strict=True)),
               s2=beta * np.eye(k), l1=np.ones(m), l2=np.ones(m),
               x1=tuple(np.eye(n) for n in sizes), x2=np.eye(k), z1=z0, z2=z0.copy(),
               z3=max(rho - sum(sizes), 1.0), y=np.zeros(f.shape[0]))
    if start is not None:
        p = start.point
    nu = sum(sizes) + k + 2 * m + 1
    fraction = STEP_FRACTION if followers is None else FOLLOWER_STEP_FRACTION
    refine = followers is not None and tol < REFINE_BELOW_TOL  # the masters that certify
    best: tuple[float, _Point, float, float, float] | None = None
    stalled = 0
    it = 0
    for it in range(1, max_iter + 1):
        # dual residuals (stationarity in ω, t, s)
        r_w = lin - cones.adjoint(p.x1, p.x2) + p.z1 - p.z2 + f.T @ p.y
        r_t = c - p.z1 - p.z2
        r_s = rho - sum(float(np.trace(x)) for x in p.x1) - p.z3
        pobj = float(c @ p.t + lin @ p.w + rho * p.s)
        dobj = float(sum(g * np.trace(x) for g, x in zip(cones.gammas, p.x1, strict=True))
                     - beta * np.trace(p.x2))
        mu = p.complementarity() / nu
        res = max(float(np.max(np.abs(r_w))), float(np.max(np.abs(r_t))), abs(r_s)) / scale
        merit = max(res, abs(pobj - dobj) / (1.0 + abs(pobj) + abs(dobj)))
        if best is None or merit < best[0]:
            best, stalled = (merit, p, dobj, res, it), 0
        else:
            stalled += 1
        if merit < tol or stalled >= STALL_ITERATIONS:
            break
        try:
            newton = _Newton.build(p, cones, f, r_w, r_t, r_s, refine=refine)
        except np.linalg.LinAlgError:
            break  # round-off has made the Newton system singular: keep the best iterate
        # predictor (affine scaling), then Mehrotra's corrector aiming at σμ
        aff = newton.direction(p, cones, f, tuple(-x for x in p.x1), -p.x2, -p.z1, -p.z2, -p.z3)
        ap, ad = aff.lengths(p, newton)
        sigma = float(np.clip(aff.take(p, ap, ad).complementarity() / nu / mu, 0.0, 1.0)) ** 3
        smu = sigma * mu
        step = newton.direction(
            p, cones, f,
            tuple(smu * si - x - _sym(ax @ asl @ si) for si, x, ax, asl
                  in zip(newton.s1inv, p.x1, aff.x1, aff.s1, strict=True)),
            smu * newton.s2inv - p.x2 - _sym(aff.x2 @ aff.s2 @ newton.s2inv),
            smu / p.l1 - p.z1 - aff.z1 * aff.l1 / p.l1,
            smu / p.l2 - p.z2 - aff.z2 * aff.l2 / p.l2,
            smu / p.s - p.z3 - aff.z3 * aff.s / p.s,
        )
        ap, ad = step.lengths(p, newton)
        p = step.take(p, min(1.0, fraction * ap), min(1.0, fraction * ad))
    merit, p, dobj, res, _ = best
    return ConicResult(
        w=p.w, s=float(p.s), x1=p.x1[0] if cones.lower[0] is links else np.zeros((k, k)),
        x2=p.x2, y=p.y,
        primal_objective=float(c @ np.abs(p.w) + lin @ p.w + rho * p.s), dual_objective=dobj,
        dual_residual=res, iterations=it, converged=merit < 1e3 * tol,
        x_ff=p.x1[-1] if followers is not None else np.zeros((0, 0)), point=p,
    )
