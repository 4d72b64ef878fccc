"""The body an agent flies (``--body``): its state, what it shares, one tick (numpy; a point agent
without a body never loads this module).

Each tick of agent i with a body (`model.bodies.base`, the simulator's code on one row):

    x_i = shared(state_i)                       position, and velocity for a double integrator
    s_i = Σ_j ω_ij (x_i − x_j)                   over the neighbours heard (`neighbour_sum`)
    state_i ← step(state_i, command(s_i, g), dt, limits)

and a leader is placed on its maneuver A(t) p*_i + b(t), moving at its velocity (`Body.place`).
``dt`` is in seconds: in async mode the wall-clock time since the previous tick (at most
`MAX_TICK_PERIODS` periods, so one stalled tick cannot kick the body), in sync mode the epoch's
dt. What the neighbours need travels in the position frame: ``p`` the formation point (a
unicycle's look-ahead point), ``vel`` the velocity (double only), ``att`` the attitude
quaternion (unicycle: the yaw θ; quadrotor: its attitude) for the recorder.

The double integrator's damping, when not given, is the `stability.best_damping` of the
epoch's design, which every agent computes alike from the same weights.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from rigidswarm.agent.epochs import dense_stress
from rigidswarm.model.bodies import BodySpec, make_body, neighbour_sum
from rigidswarm.model.bodies.stability import resolve, stability_problem
from rigidswarm.model.control import AfcLaw, State
from rigidswarm.wire.messages import Weights

MAX_TICK_PERIODS = 3.0  # async: a tick integrates at most this many periods of wall time


def members_stress(w: Weights) -> tuple[np.ndarray, list[int]]:
    """Ω of epoch ``w`` over its members (`Weights.members`) and the leaders' places in it: an
    agent the epoch leaves out (gone, no links) is no zero mode of its Ω_ff (a double
    integrator's damping is chosen from the modes: a zero one broke every agent of a run when
    the epoch without a killed leader came)."""
    members = list(w.members)
    return dense_stress(w)[np.ix_(members, members)], [members.index(i) for i in w.leaders]


def body_problem(spec: BodySpec, w: Weights, gain: float, dt: float) -> str | None:
    """Why ``spec`` would go unstable flying epoch ``w`` at gain g and tick dt (s), naming the
    bound (`stability.stability_problem`), or None; judged on the epoch's members."""
    if not w.edges:
        return None
    spec.check_dim(w.dim)
    omega, leaders = members_stress(w)
    return stability_problem(spec, omega, w.dim, leaders, gain, dt)


def attitude_of(kind: str, state: np.ndarray) -> State | None:
    """The body's attitude as a unit quaternion (w, x, y, z), None for point bodies."""
    if kind == "unicycle":
        half = 0.5 * float(state[2])
        return (math.cos(half), 0.0, 0.0, math.sin(half))
    if kind == "quadrotor":
        q = state[6:10]
        return tuple(float(v) for v in q / np.linalg.norm(q))
    return None


class BodyDriver:
    """One agent's body of ``spec`` in a ``dim``-D swarm (see the module docstring)."""

    def __init__(self, spec: BodySpec, dim: int) -> None:
        spec.check_dim(dim)
        self.spec, self.dim = spec, dim
        self.model = None if spec.kind == "double" and spec.params.damping is None \
            else make_body(spec, dim)  # a double integrator's damping may wait for the design
        self.state: np.ndarray | None = None  # (1, S)
        self.shares_velocity = spec.kind == "double"
        self.ticks = 0  # ticks as a follower (a leader is placed, never saturates)
        self.saturated = 0

    def epoch(self, w: Weights, gain: float) -> None:
        """Fix what the design decides: a double integrator's damping, when not given."""
        if self.spec.kind == "double" and self.spec.params.damping is None:
            omega, leaders = members_stress(w)
            self.model = make_body(resolve(self.spec, omega, w.dim, leaders, gain), self.dim)

    def start(self, z0: Sequence[float], heading: float | None = None) -> None:
        """At rest with its formation point at z0 (a unicycle facing ``heading`` rad)."""
        self.state = self.model.initial_state(np.array([z0], dtype=float), None if heading is None
                                              else np.array([heading]))

    @property
    def position(self) -> State:
        return tuple(float(v) for v in self.model.position(self.state)[0])

    @property
    def velocity(self) -> State | None:
        """What the frame's ``vel`` carries (the double integrator's v), else None."""
        if not self.shares_velocity:
            return None
        return tuple(float(v) for v in self.model.velocity(self.state)[0])

    @property
    def attitude(self) -> State | None:
        return attitude_of(self.spec.kind, self.state[0])

    @property
    def saturated_fraction(self) -> float | None:
        """The fraction of follower ticks in which a limit clipped the command (None: none)."""
        return self.saturated / self.ticks if self.ticks else None

    @property
    def heading(self) -> float | None:
        """A unicycle's heading θ (rad), None for the other bodies."""
        return float(self.state[0, 2]) if self.spec.kind == "unicycle" else None

    @property
    def own_velocity(self) -> State:
        """The body's velocity (of the formation point), shared or not."""
        return tuple(float(v) for v in self.model.velocity(self.state)[0, :self.dim])

    def advance(self, values: Mapping[int, Sequence[float]], law: AfcLaw, t: float,
                dt: float, shape: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        """One tick of ``dt`` s from the neighbours' shared values (position, then velocity
        for a double integrator); a leader lands on its target at time ``t``. ``shape``: what
        the command (D,) goes through before the step (the safety filter, `agent.guard`)."""
        if law.leader is not None:
            target = np.array([law.leader.target(t)])
            self.state = self.model.place(self.state, target, np.array([law.leader.velocity(t)]))
            return
        x_i = self.model.shared(self.state)[0]
        pairs = [(w, values[j]) for j, w in law.weights if j in values]
        s = neighbour_sum(x_i, np.array([w for w, _ in pairs]),
                          np.array([x for _, x in pairs]).reshape(len(pairs), x_i.size)) \
            if pairs else np.zeros_like(x_i)
        command = self.model.command(s[None, :], law.gain)
        if shape is not None:
            command = shape(command[0])[None, :]
        tick = self.model.step(self.state, command, dt, self.spec.limits)
        self.state = tick.state
        self.ticks += 1
        self.saturated += int(tick.saturated[0])
