"""The exact Euclidean projection onto a small polyhedron (pure numpy; no solver).

The safety filter's QP (`model.safety`) is the projection of a nominal command u₀ ∈ ℝⁿ (n = D ≤ 3)
onto the polyhedron {u : a_kᵀ u ≤ b_k, k = 1…m} of its barrier and limit constraints:

    min_u ½‖u − u₀‖²   s.t.   A u ≤ b.                                               (P)

Its KKT conditions are u = u₀ − Aᵀλ, λ ≥ 0, A u ≤ b, λ_k (a_kᵀu − b_k) = 0. `project` solves (P)
exactly (to round-off) by the dual active-set method of Goldfarb & Idnani (Math. Programming 27,
1983), which for the identity Hessian is short: start from the unconstrained optimum u = u₀ with
no active constraint; while some constraint p is violated, raise its multiplier λ_p and move u
along z = a_p − A_Sᵀ r (the part of a_p orthogonal to the active normals A_S, with
(A_S A_Sᵀ) r = A_S a_p), which keeps the active constraints tight and lowers the violation of p at
rate ‖z‖²; stop at the first of

    full step    t₂ = (a_pᵀu − b_p) / ‖z‖²          (p becomes active),
    partial step t₁ = min_{k∈S, r_k>0} λ_k / r_k     (an active multiplier reaches 0: drop it).

Every full step strictly raises the dual objective, so no active set repeats and the method ends
after finitely many steps, with at most n linearly independent active constraints. When a_p lies
in the span of the active normals (z = 0) and no active multiplier can shrink (no r_k > 0), the
dual is unbounded: (P) is infeasible, and the method says so exactly instead of returning a
point. `least_violating` then relaxes the soft rows by one common slack σ ≥ 0,

    min_{u, σ} ½‖u − u₀‖² + ½ M σ²   s.t.   a_kᵀ u − σ ≤ b_k (soft),  a_lᵀ u ≤ b_l (hard),   (R)

which is (P) again in n + 1 variables (σ = s/√M makes the Hessian the identity), always
feasible when the hard rows are (here: the body's limits, which contain u = 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROW_TOL = 1e-10  # a row a_kᵀu ≤ b_k counts as violated above this × max(1, |a_k|ᵀ|u|)
DEPENDENT = 1e-12  # ‖z‖² below this: a_p is in the span of the active normals (rows of norm 1)
RELAXATION_WEIGHT = 1e6  # M in (R): σ costs 1000x more than the same change of u (rows of norm 1)


@dataclass(frozen=True, eq=False)
class Projection:
    """The solution of (P): ``u``, the indices of the active rows and their multipliers λ (≥ 0),
    ``feasible`` (False: (P) has no solution, ``u`` is then the last iterate, not a command)."""

    u: np.ndarray
    active: tuple[int, ...]
    multipliers: tuple[float, ...]
    feasible: bool
    steps: int

    def to_dict(self) -> dict[str, object]:
        return {"u": self.u.tolist(), "active": list(self.active),
                "multipliers": list(self.multipliers), "feasible": self.feasible,
                "steps": self.steps}


def _direction(a: np.ndarray, active: list[int], p: int) -> tuple[np.ndarray, np.ndarray]:
    """(z, r): a_p = A_Sᵀ r + z with z ⟂ every active normal."""
    a_p = a[p]
    if not active:
        return a_p, np.zeros(0)
    if len(active) == 1:  # the common case, without a solve
        a_s = a[active[0]]
        c = float(a_s @ a_p) / float(a_s @ a_s)
        return a_p - c * a_s, np.array([c])
    a_s = a[active]
    r = np.linalg.solve(a_s @ a_s.T, a_s @ a_p)
    return a_p - a_s.T @ r, r


def project(u0: np.ndarray, a: np.ndarray, b: np.ndarray, tol: float = ROW_TOL) -> Projection:
    """Solve (P) of the module docstring by the dual active-set method.

    Parameters
    ----------
    u0 : (n,) array
        The point to project (the nominal command).
    a, b : (m, n) and (m,) arrays
        The constraints a_kᵀ u ≤ b_k; rows should have norm ≈ 1 (``tol`` is absolute).
    tol : float
        A row counts as violated when a_kᵀ u − b_k > tol · max(1, |a_k|ᵀ|u|).

    Examples
    --------
    >>> r = project(np.array([2.0, 2.0]), np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([1.0, 0.5]))
    >>> r.u.tolist(), r.active, r.multipliers, r.feasible
    ([1.0, 0.5], (0, 1), (1.0, 1.5), True)
    >>> project(np.zeros(1), np.array([[1.0], [-1.0]]), np.array([-1.0, -1.0])).feasible
    False
    """
    u = np.array(u0, dtype=float)
    active: list[int] = []
    lam: list[float] = []
    steps = 0
    max_steps = 4 * (len(b) + u.size) + 8  # far above the finite bound met in practice
    while steps < max_steps:
        # each row's tolerance follows the size of its terms, |a_k|ᵀ|u|: round-off grows with
        # it, and a lifted least-violating problem (its slack ~4.6e3) cycled to max_steps on
        # a 2.2e-10 excess of a row whose terms are ~5
        excess = a @ u - b - tol * np.maximum(1.0, np.abs(a) @ np.abs(u))
        p = int(excess.argmax()) if excess.size else 0
        if not excess.size or excess[p] <= 0:
            return _result(u, active, lam, True, steps)
        lam_p = 0.0
        while steps < max_steps:
            steps += 1
            z, r = _direction(a, active, p)
            zz = float(z @ z)
            shrinking = [(lam[k] / r[k], k) for k in range(len(active)) if r[k] > tol]
            t1, drop = min(shrinking) if shrinking else (np.inf, -1)
            t2 = float(a[p] @ u - b[p]) / zz if zz > DEPENDENT else np.inf
            if not np.isfinite(min(t1, t2)):
                return _result(u, active, lam, False, steps)
            t = min(t1, t2)
            u = u - t * z
            lam = [lam[k] - t * float(r[k]) for k in range(len(active))]
            lam_p += t
            if t2 <= t1:
                active.append(p)
                lam.append(lam_p)
                break
            del active[drop], lam[drop]
    return _result(u, active, lam, False, steps)


def _result(u: np.ndarray, active: list[int], lam: list[float], feasible: bool,
            steps: int) -> Projection:
    order = sorted(range(len(active)), key=active.__getitem__)
    return Projection(u, tuple(active[k] for k in order), tuple(float(lam[k]) for k in order),
                      feasible, steps)


@dataclass(frozen=True, eq=False)
class Relaxed:
    """The solution of (R): ``u``, the common slack ``sigma`` ≥ 0 of the soft rows, and the
    projection in (u, s) it came from (its active rows index the rows of (R))."""

    u: np.ndarray
    sigma: float
    projection: Projection


def least_violating(u0: np.ndarray, a: np.ndarray, b: np.ndarray, soft: np.ndarray,
                    weight: float = RELAXATION_WEIGHT) -> Relaxed:
    """Solve (R): the soft rows (boolean mask ``soft``) relaxed by one common slack σ ≥ 0 with
    price ½·weight·σ², the hard rows kept. Raises ValueError if the hard rows alone are infeasible.

    Examples
    --------
    >>> a = np.array([[1.0], [-1.0], [1.0], [-1.0]])   # soft: u ≤ -1 and u ≥ 1; hard: |u| ≤ 2
    >>> r = least_violating(np.array([0.5]), a, np.array([-1.0, -1.0, 2.0, 2.0]),
    ...                     np.array([True, True, False, False]))
    >>> round(float(r.u[0]), 6) + 0.0, round(r.sigma, 6)
    (0.0, 1.0)
    """
    n = a.shape[1]
    scale = 1.0 / np.sqrt(weight)
    column = np.where(np.asarray(soft, dtype=bool), -scale, 0.0)
    lifted = np.vstack([np.column_stack([a, column]), np.append(np.zeros(n), -1.0)])
    res = project(np.append(u0, 0.0), lifted, np.append(b, 0.0))
    if not res.feasible:
        raise ValueError("the hard constraints (the body's limits) have no common point; the "
                         "limits must contain u = 0")
    return Relaxed(res.u[:n].copy(), float(max(res.u[n] * scale, 0.0)), res)
