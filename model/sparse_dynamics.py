"""The reference simulator's linear algebra for a sparse Ω (scipy; `model.simulator` uses it
when Ω is a scipy sparse matrix, so a swarm of 10,000 agents never forms an N × N array).

What the simulator needs of Ω, and how it is had here:

- the Euler step −g Ω Z: a sparse product (`model.control.swarm_velocity`), O(links);
- the rates and the stable step: only the two ends of the relevant spectrum (λ_{D+2} and λ_max
  leaderless, λ_min and λ_max of Ω_ff with leaders), since max_λ |1 − dt g λ| over an interval
  is taken at an end (|1 − dt g λ| is convex in λ): Lanczos (`relevant_extremes`);
- the exact solution: Z(t) = expm(−g (t − t0) Ω) Z0 leaderless, and with leaders the followers'
  error e = Z_f − K Z_l, K = −Ω_ff⁻¹ Ω_fl, propagated e(s + τ) = e_∞ + expm(−g τ Ω_ff)(e(s) − e_∞),
  e_∞ = −(g Ω_ff)⁻¹ W between via-points (as `simulate_exact` does with the eigenvectors):
  `scipy.sparse.linalg.expm_multiply` (Al-Mohy & Higham 2011) and one sparse factorisation of
  Ω_ff (`SparseFollowerBlocks`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rigidswarm.model.sparse_stress import (
    extreme_eigenvalue,
    factor_spd,
    follower_lambda_min_sparse,
    lanczos_start,
)

KERNEL_SHIFT = 1e-6  # × λ_max: the shift below 0 that finds λ_{D+2} of a leaderless Ω


def check_sparse_omega(omega: Any) -> Any:
    """``omega`` as CSR, or a ValueError naming the problem (not square, not finite, not
    symmetric)."""
    om = omega.tocsr().astype(float)
    if om.shape[0] != om.shape[1]:
        raise ValueError(f"Omega must be a square N x N matrix, got shape {om.shape}")
    if not np.all(np.isfinite(om.data)):
        raise ValueError("Omega contains NaN or infinity; pass a finite stress matrix")
    scale = max(1.0, float(np.abs(om.data).max(initial=0.0)))
    asym = abs(om - om.T)
    if asym.nnz and float(asym.max()) > 1e-12 * scale:
        raise ValueError("Omega is not symmetric; a stress matrix is B diag(w) B' (build it with "
                         "model.sparse_stress.sparse_stress_matrix)")
    return om


def _rows(om: Any, rows: Sequence[int], cols: Sequence[int]) -> Any:
    return om[np.asarray(rows, dtype=int)][:, np.asarray(cols, dtype=int)]


def relevant_extremes(omega: Any, dim: int, leaders: Sequence[int]) -> np.ndarray:
    """[λ_lo, λ_hi] of the eigenvalues that govern convergence (those of Ω_ff with leaders,
    λ_{D+2} … λ_max of Ω without): enough for every rate and step bound of `model.simulator`."""
    n = omega.shape[0]
    if leaders:
        fol = np.setdiff1d(np.arange(n), np.asarray(leaders, dtype=int))
        block = _rows(omega, fol, fol)
        return np.array([follower_lambda_min_sparse(omega, leaders),
                         extreme_eigenvalue(block, "LA")])
    top = extreme_eigenvalue(omega, "LA")
    if n < 40:
        return np.linalg.eigvalsh(omega.toarray())[[dim + 1, -1]]
    from scipy.sparse.linalg import eigsh

    # shift-invert just below 0: the D + 1 zeros and then λ_{D+2} are the nearest
    low = eigsh(omega, k=dim + 2, sigma=-KERNEL_SHIFT * top, which="LM",
                return_eigenvectors=False, v0=lanczos_start(n))
    return np.array([float(np.sort(low)[dim + 1]), top])


@dataclass(frozen=True, eq=False)
class SparseFollowerBlocks:
    """Ω_ff factorised, its gain K = −Ω_ff⁻¹ Ω_fl (N_f × L, dense: L columns) and the
    operations `model.simulator.simulate_exact` propagates with."""

    followers: list[int]
    block: Any
    factor: Any
    k: np.ndarray

    @classmethod
    def of(cls, omega: Any, leaders: Sequence[int]) -> SparseFollowerBlocks:
        n = omega.shape[0]
        fol = [i for i in range(n) if i not in set(leaders)]
        block = _rows(omega, fol, fol).tocsc()
        factor = factor_spd(block)
        if factor.lu is None or factor.negative:
            raise ValueError(f"Omega_ff is singular or indefinite: the leaders {list(leaders)} "
                             "do not pin the formation; choose leaders that affinely span R^D")
        fl = _rows(omega, fol, leaders).toarray()
        return cls(fol, block, factor, -factor.solve(fl))

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """Ω_ff⁻¹ rhs."""
        return self.factor.solve(np.asarray(rhs, dtype=float))

    def decay(self, x: np.ndarray, tau: float, gain: float) -> np.ndarray:
        """expm(−g τ Ω_ff) x."""
        return expm_times(self.block, x, -gain * tau)


def expm_times(omega: Any, x: np.ndarray, scale: float) -> np.ndarray:
    """expm(scale · Ω) x for a sparse Ω (x of one or more columns)."""
    from scipy.sparse.linalg import expm_multiply

    if scale == 0:
        return np.array(x, dtype=float)
    return expm_multiply(scale * omega, np.asarray(x, dtype=float))
