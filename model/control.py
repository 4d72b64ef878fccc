"""The AFC control law and one agent's control step (no network; numpy only for array forms).

Single-integrator agents ż_i = u_i with the consensus-like law of the paper (Section II-B,
stated just before eq. 5; Lin et al. 2016, Zhao 2018):

    u_i = −g Σ_{j∈N_i} ω_ij (z_i − z_j)

so that the swarm obeys ż = −g (Ω ⊗ I_D) z (eq. 5 with the gain g; P is its equilibrium by
eq. 4, (Ω ⊗ I_D) p = 0). ``g`` is a scalar gain (the stress is normalised to λ_max = 1, so g sets
the time scale). Leaders do not run the law: they sit on the maneuver target A(t) p*_i + b(t).

One step of one agent is two pure functions, the command apart from the integration:

    command = afc_command(state, values, law, t)        the law (followers) or the maneuver
    state   = single_integrator_step(state, command, dt)  (leaders); then the body moves

``state`` is the agent's own body state (its position z_i for today's single integrator),
``values`` the neighbours' positions used this step, ``law`` the epoch's parameters
(`AfcLaw`: gain, ω_ij, the leader's nominal position and maneuver) and ``t`` the time of the
state the step produces (t_{k+1} = (k+1) dt in lockstep). The sum runs over N_i in ascending
j, whatever order ``values`` come in, in plain float arithmetic: anyone holding the same
inputs recomputes the step bit for bit. The agent process calls these per agent; the reference
simulator runs the same law for the whole swarm at once as −g Ω Z (`swarm_velocity`,
`euler_step`), equal to every row of it to round-off (tests/test_control.py checks it step for
step). An agent sums a handful of neighbours in D ≤ 3, where tiny numpy arrays cost ~10× the
arithmetic, and an agent process that never imports numpy is ~14 MiB smaller; numpy is
imported here only for the array forms and for a leader's maneuver.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

    from rigidswarm.model.maneuver import Maneuver

State = tuple[float, ...]  # an agent's body state: its position z_i (a single integrator)


@dataclass(frozen=True)
class LeaderMotion:
    """Where a leader is driven: A(t) p*_i + b(t) with ``nominal`` p*_i (its row of the target
    configuration P) and ``maneuver`` (A, b) over time; no maneuver holds it at p*_i."""

    nominal: State
    maneuver: Maneuver | None = None

    def target(self, t: float) -> State:
        """A(t) p*_i + b(t) (`Maneuver.target`)."""
        if self.maneuver is None:
            return self.nominal
        return tuple(float(v) for v in self.maneuver.target([self.nominal], t)[0])

    def velocity(self, t: float) -> State:
        """d/dt of `target`: Ȧ(t) p*_i + ḃ(t) (`Maneuver.target_velocity`), the feed-forward."""
        if self.maneuver is None:
            return (0.0,) * len(self.nominal)
        return tuple(float(v) for v in self.maneuver.target_velocity([self.nominal], t)[0])


@dataclass(frozen=True)
class AfcLaw:
    """The law of agent i in one weights epoch: everything a step needs besides the states and
    the time. ``gain`` g; ``weights`` the pairs (j, ω_ij) of its neighbours N_i in ascending j
    (the order of the sum); ``leader`` its motion when i is a leader, None for a follower."""

    gain: float
    weights: tuple[tuple[int, float], ...]
    leader: LeaderMotion | None = None


@dataclass(frozen=True)
class Command:
    """What the law asks of an agent's body for one step.

    ``velocity``: u_i in position units per second: −g Σ_j ω_ij (z_i − z_j) for a follower, the
    maneuver's velocity (the feed-forward) for a leader. ``target``: a leader's reference
    position at the step's time, A(t) p*_i + b(t); None for a follower.
    """

    velocity: State
    target: State | None = None


def afc_velocity(z_i: Sequence[float], terms: Iterable[tuple[float, Sequence[float]]],
                 gain: float = 1.0) -> State:
    """u_i = −g Σ_j ω_ij (z_i − z_j) (the law of eq. 5) in plain float math, summed in the
    order of ``terms``, pairs (ω_ij, z_j).

    >>> afc_velocity((1.0, 0.0), [(1.0, (0.0, 0.0)), (-0.5, (2.0, 2.0))])
    (-1.5, -1.0)
    """
    u = [0.0] * len(z_i)
    for w, z_j in terms:
        for d, (a, b) in enumerate(zip(z_i, z_j, strict=True)):
            u[d] -= w * (a - b)
    return tuple(gain * float(v) for v in u)


def afc_command(state: State, values: Mapping[int, Sequence[float]], law: AfcLaw,
                t: float) -> Command:
    """Agent i's command for the step that ends at time ``t``.

    A follower: u_i = `afc_velocity` over the neighbours j of ``law`` (ascending j) that have a
    value in ``values`` (a neighbour without one, a lost link, is left out of the sum). A
    leader: target A(t) p*_i + b(t) and its velocity (``values`` are not used). ``values``
    holding an agent that is not a neighbour is a caller's error (ValueError).

    >>> law = AfcLaw(gain=1.0, weights=((2, 1.0), (5, -0.5)))
    >>> afc_command((1.0, 0.0), {5: (2.0, 2.0), 2: (0.0, 0.0)}, law, t=0.0).velocity
    (-1.5, -1.0)
    >>> afc_command((1.0, 0.0), {}, AfcLaw(1.0, (), LeaderMotion((3.0, 4.0))), t=1.0).target
    (3.0, 4.0)
    """
    if law.leader is not None:
        return Command(law.leader.velocity(t), law.leader.target(t))
    terms = [(w, values[j]) for j, w in law.weights if j in values]
    if len(terms) != len(values):
        strangers = sorted(set(values) - {j for j, _ in law.weights})
        raise ValueError(f"values of {strangers}, which are not neighbours in this law")
    return Command(afc_velocity(state, terms, law.gain))


def single_integrator_step(state: State, command: Command, dt: float) -> State:
    """ż = u over one step of ``dt``, forward Euler: z + dt·u (eq. 5 discretised; the paper stays
    in continuous time, stable iff g·dt·λ_max < 2); a leader lands on its target.

    >>> single_integrator_step((1.0, 0.0), Command((-1.0, 0.0)), dt=0.5)
    (0.5, 0.0)
    """
    if command.target is not None:
        return command.target
    return tuple(float(a) + dt * u for a, u in zip(state, command.velocity, strict=True))


def first_order_hold(value: Sequence[float], velocity: Sequence[float], age: float) -> State:
    """x̂(t_s + τ) = x_s + τ·v_s: what a receiver holds of a frame (value x_s, velocity v_s)
    ``age`` = τ after it, and what its sender expects the receiver to hold
    (`agent.outbox.EventTrigger`).

    >>> first_order_hold((1.0, 2.0), (0.5, -1.0), 0.2)
    (1.1, 1.8)
    """
    return tuple(x + v * age for x, v in zip(value, velocity, strict=True))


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
        u_i (`afc_velocity` as an array); an agent with no usable neighbour gets u_i = 0.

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
    return np.array(afc_velocity(z_i.tolist(), zip(w.tolist(), z_n.tolist(), strict=True), gain),
                    dtype=float)


def swarm_velocity(omega: np.ndarray, z: np.ndarray, gain: float = 1.0) -> np.ndarray:
    """ż = −g (Ω ⊗ I_D) z for the whole swarm, with z given row-wise as an (N, D) array
    (row i of the result is `control_input` of agent i on its neighbours); Ω dense or a scipy
    sparse matrix (a large swarm: O(links) a step)."""
    import numpy as np

    if not (hasattr(omega, "tocsr") and hasattr(omega, "nnz")):
        omega = np.asarray(omega, dtype=float)
    return -gain * np.asarray(omega @ np.asarray(z, dtype=float))


def euler_step(z_i: np.ndarray, u_i: np.ndarray, dt: float) -> np.ndarray:
    """One forward-Euler step z_i ← z_i + dt·u_i (`single_integrator_step` as arrays)."""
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
