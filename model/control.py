"""The AFC control law (pure numpy; no network).

Single-integrator agents ż_i = u_i with the consensus-like law of the paper (Section II-B,
eq. 5–6; Lin et al. 2016, Zhao 2018):

    u_i = −g Σ_{j∈N_i} ω_ij (z_i − z_j)

so that the swarm obeys ż = −g (Ω ⊗ I_D) z. ``g`` is a scalar gain (the stress is normalised to
λ_max = 1, so g sets the time scale). The agent process and the reference simulator both call
these functions: one law, one implementation.
"""

from __future__ import annotations

import numpy as np


def control_input(
    z_i: np.ndarray, z_neighbours: np.ndarray, weights: np.ndarray, gain: float = 1.0
) -> np.ndarray:
    """The AFC control input of one agent, u_i = −g Σ_j ω_ij (z_i − z_j) (eq. 5).

    Parameters
    ----------
    z_i : (D,) array
        The agent's own position.
    z_neighbours : (K, D) array
        The positions of the K neighbours used this step.
    weights : (K,) array
        Their stresses ω_ij.
    gain : float
        The gain g.

    Returns
    -------
    (D,) array
        u_i; an agent with no usable neighbour gets u_i = 0.

    Examples
    --------
    >>> control_input(np.array([1.0, 0.0]), np.array([[0.0, 0.0], [2.0, 2.0]]),
    ...               np.array([1.0, -0.5])).tolist()
    [-1.5, -1.0]
    """
    z_i = np.asarray(z_i, dtype=float)
    if len(weights) == 0:
        return np.zeros_like(z_i)
    diff = z_i[None, :] - np.asarray(z_neighbours, dtype=float)
    return -gain * (np.asarray(weights, dtype=float) @ diff)


def swarm_velocity(omega: np.ndarray, z: np.ndarray, gain: float = 1.0) -> np.ndarray:
    """ż = −g (Ω ⊗ I_D) z for the whole swarm, with z given row-wise as an (N, D) array
    (row i of the result is `control_input` of agent i on its neighbours)."""
    return -gain * (np.asarray(omega, dtype=float) @ np.asarray(z, dtype=float))


def euler_step(z_i: np.ndarray, u_i: np.ndarray, dt: float) -> np.ndarray:
    """One forward-Euler step z_i ← z_i + dt·u_i: the discretisation every agent runs."""
    return np.asarray(z_i, dtype=float) + dt * np.asarray(u_i, dtype=float)


def euler_stability_problem(gain: float, dt: float, lambda_max: float = 1.0) -> str | None:
    """Why the Euler scheme z ← z − dt·g·(Ω ⊗ I)z is unstable, or None when it is stable.

    Its iteration matrix I − dt·g·Ω has eigenvalues 1 − dt·g·λ_k, inside the unit disc for every
    λ_k ∈ (0, λ_max] iff g·dt·λ_max < 2 (designs are normalised to λ_max = 1).

    >>> euler_stability_problem(gain=1.0, dt=0.5) is None
    True
    >>> print(euler_stability_problem(gain=2.0, dt=1.0))
    gain * dt = 2 makes the Euler step unstable: it needs gain * dt * lambda_max < 2 (lambda_max = 1)
    """
    if gain * dt * lambda_max >= 2.0:
        return (f"gain * dt = {gain * dt:g} makes the Euler step unstable: it needs "
                f"gain * dt * lambda_max < 2 (lambda_max = {lambda_max:g})")
    return None
