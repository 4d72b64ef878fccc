"""The AFC control law (no network; numpy only for the array forms).

Single-integrator agents ż_i = u_i with the consensus-like law of the paper (Section II-B,
stated just before eq. 5; Lin et al. 2016, Zhao 2018):

    u_i = −g Σ_{j∈N_i} ω_ij (z_i − z_j)

so that the swarm obeys ż = −g (Ω ⊗ I_D) z (eq. 5 with the gain g; P is its equilibrium by
eq. 4, (Ω ⊗ I_D) p = 0). ``g`` is a scalar gain (the stress is normalised to
λ_max = 1, so g sets the time scale). The agent process and the reference simulator both call
these functions: one law, one implementation (`agent_input`, in plain float math). An agent
sums a handful of neighbours in D ≤ 3, where building tiny numpy arrays costs ~10× the
arithmetic, and an agent process that never imports numpy is ~14 MiB smaller; `control_input`
is the same sum returned as an array, `swarm_velocity` its matrix form for the whole swarm.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np


def agent_input(
    z_i: Sequence[float], neighbours: Iterable[tuple[float, Sequence[float]]], gain: float = 1.0
) -> tuple[float, ...]:
    """u_i = −g Σ_j ω_ij (z_i − z_j) (the law of eq. 5) in plain float math, for pairs (ω_ij, z_j).

    >>> agent_input((1.0, 0.0), [(1.0, (0.0, 0.0)), (-0.5, (2.0, 2.0))])
    (-1.5, -1.0)
    """
    u = [0.0] * len(z_i)
    for w, z_j in neighbours:
        for d, (a, b) in enumerate(zip(z_i, z_j, strict=True)):
            u[d] -= w * (a - b)
    return tuple(gain * float(v) for v in u)


def agent_step(
    z_i: Sequence[float], neighbours: Iterable[tuple[float, Sequence[float]]], gain: float,
    dt: float,
) -> tuple[float, ...]:
    """One agent's forward-Euler step z_i + dt·u_i with u_i = `agent_input` (eq. 5 discretised;
    the paper stays in continuous time, stable iff g·dt·λ_max < 2): what an
    agent process runs every tick; equal to ``euler_step(z_i, control_input(...), dt)``.

    >>> agent_step((1.0, 0.0), [(1.0, (0.0, 0.0))], gain=1.0, dt=0.5)
    (0.5, 0.0)
    """
    return tuple(float(a) + dt * u for a, u in zip(z_i, agent_input(z_i, neighbours, gain),
                                                     strict=True))


def control_input(
    z_i: np.ndarray, z_neighbours: np.ndarray, weights: np.ndarray, gain: float = 1.0
) -> np.ndarray:
    """The AFC control input of one agent, u_i = −g Σ_j ω_ij (z_i − z_j): the law whose swarm
    form is ż = −g (Ω ⊗ I_D) z, eq. 5 of the paper.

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
        u_i (`agent_input` as an array); an agent with no usable neighbour gets u_i = 0.

    Examples
    --------
    >>> import numpy as np
    >>> control_input(np.array([1.0, 0.0]), np.array([[0.0, 0.0], [2.0, 2.0]]),
    ...               np.array([1.0, -0.5])).tolist()
    [-1.5, -1.0]
    """
    import numpy as np

    z_i = np.asarray(z_i, dtype=float).reshape(-1)
    w = np.asarray(weights, dtype=float).reshape(-1)
    z_n = np.asarray(z_neighbours, dtype=float)
    if z_n.size == 0 and w.size == 0:
        z_n = z_n.reshape(0, z_i.size)
    if z_n.shape != (w.size, z_i.size):
        raise ValueError(f"z_neighbours is {z_n.shape} but {w.size} weights and a {z_i.size}-D "
                         f"z_i need ({w.size}, {z_i.size}): one row per neighbour, as z_i")
    return np.array(agent_input(z_i.tolist(), zip(w.tolist(), z_n.tolist(), strict=True), gain),
                    dtype=float)


def swarm_velocity(omega: np.ndarray, z: np.ndarray, gain: float = 1.0) -> np.ndarray:
    """ż = −g (Ω ⊗ I_D) z for the whole swarm, with z given row-wise as an (N, D) array
    (row i of the result is `control_input` of agent i on its neighbours)."""
    import numpy as np

    return -gain * (np.asarray(omega, dtype=float) @ np.asarray(z, dtype=float))


def euler_step(z_i: np.ndarray, u_i: np.ndarray, dt: float) -> np.ndarray:
    """One forward-Euler step z_i ← z_i + dt·u_i: the discretisation every agent runs."""
    import numpy as np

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
