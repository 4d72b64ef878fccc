"""The safety filter: a barrier-certificate QP between the AFC command and the body (pure numpy).

Wang, Ames & Egerstedt, "Safety barrier certificates for collisions-free multirobot systems"
(IEEE T-RO 33(3), 2017; WAE below). Each agent i minimally changes its nominal command u_nom,

    u* = argmin_u ‖u − u_nom‖²   s.t.   a_ijᵀ u ≤ b_ij  (every sensed agent j),   u ∈ U     (QP)

where the rows come from a control barrier function h_ij ≥ 0 of the pair and U is the body's
limit set. The pairwise condition ḣ_ij ≥ −γ h_ij (an extended class-K function κ(h) = γ h; WAE
use γ h³, any κ gives forward invariance of {h ≥ 0}) is linear in the two agents' commands;
decentralised, each agent takes its share ρ of it: ρ = ½ against an agent that filters too
(WAE's decentralised certificates, equal responsibility), ρ = 1 against one that does not (a
leader on its maneuver), whose velocity then enters the row.

Velocity commands (``single``; ``unicycle`` through its look-ahead point; ``quadrotor``, whose
controller tracks the AFC velocity): with Δp = p_i − p_j and h = ‖Δp‖² − d², ḣ = 2Δpᵀ(u_i − u_j),

    −2 Δpᵀ u_i ≤ ρ γ h − 2 (1 − ρ̂) Δpᵀ v_j                 (ρ̂ = 1 cooperative, 0 not).    (1)

Exact in discrete time too: under forward Euler p ← p + dt u, h_{k+1} = h_k + 2 dt Δpᵀ Δu +
dt² ‖Δu‖² ≥ (1 − γ dt) h_k, so with γ dt ≤ 1 (`barrier_step_problem`) and both agents acting on
the same positions, no pair ever gets closer than d (the squared distance's second-order term
only helps). d = min_distance, or min_distance + 2ℓ for look-ahead points ℓ ahead of unicycles.

Acceleration commands (``double``, relative degree 2): WAE's braking barrier. Two agents that can
each brake at a_b close at most ‖Δp‖ − d before stopping when the closing speed
−Δpᵀ Δv / ‖Δp‖ ≤ √(2 α (‖Δp‖ − d)), α = 2 a_b (α = a_b against a non-filtering agent), so

    h = √(2 α (‖Δp‖ − d)) + Δpᵀ Δv / ‖Δp‖,                                                  (2)
    −Δpᵀ u_i ≤ ρ [ γ h ‖Δp‖ + ‖Δv‖² − (Δpᵀ Δv)² / ‖Δp‖² + α Δpᵀ Δv / √(2 α (‖Δp‖ − d)) ]     (3)

(WAE's eq. for ḣ ≥ −κ(h), with their 4 α_max = 2 α). The speed limit is the barrier
v_max² − ‖v‖² ≥ 0: 2 vᵀ u ≤ γ (v_max² − ‖v‖²). An agent already inside d is asked to accelerate
away at ρ a_b.

Limits U: a speed (or acceleration) ball of radius r is replaced by the regular polytope with
normals n_k inscribed in it, {u : n_kᵀ u ≤ c r} (`limit_polytope`: 16 faces in 2-D, c =
cos(π/16) = 0.981; 26 in 3-D), so the command never exceeds r and is cut by at most 1 − c in the
worst direction; c r is also the braking a_b the polytope guarantees in every direction. A
unicycle's look-ahead point moves at ṗ = R(θ) diag(1, ℓ) (v, ω): its limits |v| ≤ v_max,
|ω| ≤ ω_max are exactly a box rotated by the heading θ. Given the tick dt, a velocity command
of a ``single`` body (or a unicycle's forward speed) also stays within a_max·dt of the current
velocity, the change the body makes in one tick (`model.bodies.point`), so the body applies the
certified command exactly; a quadrotor's controller tracks the command with a lag, so its
barrier holds up to that tracking error.

The QP is solved exactly by `model.projection.project`. It is always feasible for velocity
commands while every pair is outside d (u = 0 satisfies (1) with b ≥ 0 and lies in U). When it is
infeasible (an agent already inside d with the way out blocked, or, for the double integrator,
conflicting braking demands) the filter returns the **least-violating** command (`projection.
least_violating`: every barrier row, and the limits that may conflict with the polytope U — the
reachability within a tick, the speed barrier — relaxed by one common slack σ, the polytope
kept) and flags it
(``feasible = False``, ``slack = σ``). Why not stop: inside d the barrier asks the pair to move
apart, and a stop keeps the violation for good, while the least-violating command separates them
as fast as the limits allow; it also tends to the QP's solution as σ → 0, so the command does not
jump when feasibility returns.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass, replace
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import numpy as np

from rigidswarm.model.deadlock import escape_command, stalled
from rigidswarm.model.projection import least_violating, project

if TYPE_CHECKING:
    from rigidswarm.model.bodies import BodySpec

KINDS = ("single", "double", "unicycle", "quadrotor")
POLYGON_FACES = 16  # faces of the 2-D limit polygon


class SafetyError(ValueError):
    """Invalid safety settings or filter input; the message names the problem and the fix."""


def _positive(name: str, value: float, infinite: bool = True) -> float:
    v = float(value)
    if not (v > 0) or (not infinite and math.isinf(v)):
        raise SafetyError(f"{name} = {value!r} must be a positive "
                          + ("number (or inf for none)" if infinite else "finite number"))
    return v


@dataclass(frozen=True)
class SafetyLimits:
    """What the filter needs to know: ``[safety]`` settings and the body's limits.

    min_distance : d_s, the distance every pair keeps (`default_min_distance` for the default).
    kind : the body: ``single``, ``double``, ``unicycle`` or ``quadrotor``.
    max_speed, max_accel, max_turn_rate : the body's limits (inf: none); ``double`` needs a
        finite max_accel (its braking distance).
    lookahead : ℓ of a unicycle's look-ahead point (> 0 for ``unicycle``).
    barrier_gain : γ in 1/s; the rate at which the barrier lets a gap close. 1/s is the AFC
        gain's default and, at the demo's dt = 1 s, the largest γ the discrete guarantee allows.
    sensing_radius : agents farther than this are ignored (`min_sensing_radius`).
    escape : break deadlocks by the right-hand rule (`model.deadlock`).
    dt : the control tick (s). With it and a finite max_accel, a ``single`` or ``unicycle``
        velocity command stays reachable within one tick (‖u − v‖ ≤ a_max·dt; a unicycle's
        forward speed), so the body applies exactly what the filter certified.
    """

    min_distance: float
    kind: str = "single"
    max_speed: float = math.inf
    max_accel: float = math.inf
    max_turn_rate: float = math.inf
    lookahead: float = 0.0
    barrier_gain: float = 1.0
    sensing_radius: float = math.inf
    escape: bool = True
    dt: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise SafetyError(f"body kind {self.kind!r} is unknown: use one of {', '.join(KINDS)}")
        _positive("min_distance", self.min_distance, infinite=False)
        for name in ("max_speed", "max_accel", "max_turn_rate", "barrier_gain", "sensing_radius"):
            _positive(name, getattr(self, name))
        if self.dt is not None:
            _positive("dt", self.dt, infinite=False)
        if self.kind == "double" and math.isinf(self.max_accel):
            raise SafetyError("a double integrator's barrier needs its braking: give max_accel")
        if self.kind == "unicycle" and not (self.lookahead > 0 and math.isfinite(self.lookahead)):
            raise SafetyError(f"a unicycle is filtered at its look-ahead point: lookahead = "
                              f"{self.lookahead!r} must be a positive distance")

    @classmethod
    def for_body(cls, spec: BodySpec, min_distance: float, **safety: Any) -> SafetyLimits:
        """The filter's view of a body (`model.bodies.BodySpec`): its kind, its limits (None:
        none) and a unicycle's look-ahead; ``safety``: the other fields (barrier_gain, dt, …).

        >>> from rigidswarm.model.bodies import BodySpec
        >>> lim = SafetyLimits.for_body(BodySpec.default("unicycle"), 0.3, dt=0.1)
        >>> lim.max_speed, lim.lookahead, lim.separation
        (0.22, 0.1, 0.5)
        """
        lim = spec.limits

        def given(value: float | None) -> float:
            return math.inf if value is None else float(value)

        return cls(min_distance=min_distance, kind=spec.kind, max_speed=given(lim.max_speed),
                   max_accel=given(lim.max_accel), max_turn_rate=given(lim.max_turn_rate),
                   lookahead=float(spec.params.lookahead) if spec.kind == "unicycle" else 0.0,
                   **safety)

    @property
    def command(self) -> str:
        """``acceleration`` for the double integrator, ``velocity`` for the others."""
        return "acceleration" if self.kind == "double" else "velocity"

    @property
    def separation(self) -> float:
        """d of (1)–(3): min_distance, plus 2ℓ between look-ahead points of unicycles."""
        return self.min_distance + (2.0 * self.lookahead if self.kind == "unicycle" else 0.0)

    def to_dict(self) -> dict[str, Any]:
        return {k: (None if isinstance(v, float) and math.isinf(v) else v)
                for k, v in asdict(self).items()}


@dataclass(frozen=True, eq=False)
class AgentState:
    """The filtering agent: its position (a unicycle's look-ahead point), its velocity (needed
    by ``double``) and its heading θ (needed by a ``unicycle`` with limits)."""

    position: np.ndarray
    velocity: np.ndarray | None = None
    heading: float | None = None


@dataclass(frozen=True, eq=False)
class Nearby:
    """The agents it senses: positions (K, D), velocities (K, D) (needed by ``double``, and for
    non-filtering agents), ``cooperative`` (K,) (they filter too; None: all of them)."""

    positions: np.ndarray
    velocities: np.ndarray | None = None
    cooperative: np.ndarray | None = None

    @classmethod
    def empty(cls, dim: int) -> Nearby:
        return cls(np.zeros((0, dim)))


@dataclass(frozen=True, eq=False)
class SafetyResult:
    """The filtered command and why it is what it is.

    ``active``: indices into Nearby of the barrier rows that hold the command back, with their
    ``multipliers``; ``limited``: a limit row is active; ``feasible``/``slack``: the QP had a
    solution (else the least-violating command, with its slack σ); ``breached``: a sensed agent
    is already closer than d; ``closest``: the distance to the nearest sensed agent;
    ``stalled``/``escaping``: a deadlock was detected and the right-hand rule applied.
    """

    command: np.ndarray
    nominal: np.ndarray
    active: tuple[int, ...]
    multipliers: tuple[float, ...]
    limited: bool
    feasible: bool
    slack: float
    breached: bool
    closest: float
    stalled: bool = False
    escaping: bool = False

    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["command"], d["nominal"] = self.command.tolist(), self.nominal.tolist()
        d["active"], d["multipliers"] = list(self.active), list(self.multipliers)
        d["closest"] = None if math.isinf(self.closest) else self.closest
        return d


@lru_cache(maxsize=4)
def limit_polytope(dim: int) -> tuple[np.ndarray, float]:
    """(normals (F, D), c): the polytope {u : n_kᵀ u ≤ c} inscribed in the unit ball, c the
    largest offset that keeps every vertex inside it (its inradius). 2-D: the regular
    POLYGON_FACES-gon, c = cos(π/F); 3-D: the 26 directions of a cube's faces, edges and corners,
    c from its vertices (0.863).

    >>> n, c = limit_polytope(2)
    >>> n.shape, round(c, 4)
    ((16, 2), 0.9808)
    """
    if dim == 2:
        ang = 2 * np.pi * np.arange(POLYGON_FACES) / POLYGON_FACES
        normals, c = np.column_stack([np.cos(ang), np.sin(ang)]), math.cos(math.pi / POLYGON_FACES)
    elif dim == 3:
        dirs = np.array([d for d in itertools.product((-1, 0, 1), repeat=3) if any(d)], float)
        normals = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        vertices = []
        for tri in itertools.combinations(range(len(normals)), 3):
            m = normals[list(tri)]
            if abs(np.linalg.det(m)) > 1e-9:
                x = np.linalg.solve(m, np.ones(3))
                if np.all(normals @ x <= 1 + 1e-9):
                    vertices.append(x)
        c = 1.0 / float(np.max(np.linalg.norm(vertices, axis=1)))
    else:
        raise SafetyError(f"the safety filter works in 2-D or 3-D, not {dim}-D")
    normals.setflags(write=False)
    return normals, c


def braking(limits: SafetyLimits, dim: int) -> float:
    """a_b: the acceleration the limit polytope guarantees in every direction (c · max_accel)."""
    return limit_polytope(dim)[1] * limits.max_accel


def hold_command(limits: SafetyLimits, velocity: Any, dim: int) -> np.ndarray:
    """The command of an agent that cannot yet see: stand still. A velocity command is 0; an
    acceleration brakes, a = −v min(1/dt, a_b/‖v‖) (0 at rest; `braking`, full braking
    without a tick).

    >>> hold_command(SafetyLimits(0.1), None, 2).tolist()
    [0.0, 0.0]
    >>> hold_command(SafetyLimits(0.1, "double", max_accel=1.0, dt=0.1), [3.0, 4.0], 2).round(3)
    array([-0.588, -0.785])
    """
    if limits.command != "acceleration" or velocity is None:
        return np.zeros(dim)
    v = np.asarray(velocity, dtype=float).reshape(dim)
    speed = float(np.linalg.norm(v))
    if speed == 0.0:
        return np.zeros(dim)
    rate = braking(limits, dim) / speed
    return -v * (rate if limits.dt is None else min(1.0 / limits.dt, rate))


@lru_cache(maxsize=64)
def _ball_rows(dim: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The rows of the limit polytope of a ball of ``radius`` (read-only, cached)."""
    normals, c = limit_polytope(dim)
    offsets = np.full(len(normals), c * radius)
    offsets.setflags(write=False)
    return normals, offsets


def _reach_rows(limits: SafetyLimits, state: AgentState, dim: int,
                ) -> tuple[np.ndarray, np.ndarray]:
    """A velocity-commanded body with max_accel changes its velocity by at most a_max·dt a tick
    (`model.bodies.point`): the inscribed polytope of that ball around v, so the body applies
    the filtered command exactly. None of it without dt, max_accel or the velocity."""
    if limits.dt is None or math.isinf(limits.max_accel) or state.velocity is None or (
            limits.kind == "unicycle" and state.heading is None):
        return np.zeros((0, dim)), np.zeros(0)
    v = np.asarray(state.velocity, dtype=float)
    if limits.kind == "unicycle":  # its forward speed e_θ·q̇ changes by at most a_max·dt
        e = np.array([math.cos(state.heading), math.sin(state.heading)])
        forward, step = float(e @ v), limits.max_accel * limits.dt
        return np.array([e, -e]), np.array([forward + step, step - forward])
    normals, offsets = _ball_rows(dim, limits.max_accel * limits.dt)
    return normals, offsets + normals @ v


def limit_rows(limits: SafetyLimits, state: AgentState, dim: int,
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows of U (module docstring, Limits), each of norm 1, and which are ``hard``: the
    speed or acceleration polytope (or a unicycle's box), which always contains u = 0; the
    others (reachability within a tick, the double integrator's speed barrier) may conflict
    with it and are relaxed with the barrier rows by the fallback."""
    none = (np.zeros((0, dim)), np.zeros(0))
    if limits.kind == "double":
        hard = _ball_rows(dim, limits.max_accel)
        v = state.velocity
        speed = math.sqrt(float(v @ v)) if v is not None else 0.0
        soft = none
        if math.isfinite(limits.max_speed) and speed > 0:  # 2vᵀu ≤ γ(v_max² − ‖v‖²), ÷ 2‖v‖
            bound = limits.barrier_gain * (limits.max_speed ** 2 - speed ** 2) / (2 * speed)
            soft = (v[None, :] / speed, np.array([bound]))
    elif limits.kind == "unicycle":
        if state.heading is None and not (math.isinf(limits.max_speed) and math.isinf(
                limits.max_turn_rate) and limits.dt is None):
            raise SafetyError("a unicycle with speed, turn-rate or acceleration limits needs its "
                              "heading")
        box = []
        if state.heading is not None:
            e = np.array([math.cos(state.heading), math.sin(state.heading)])
            side = np.array([-e[1], e[0]])
            box = [(axis, bound) for axis, bound in (
                (e, limits.max_speed), (side, limits.lookahead * limits.max_turn_rate))
                if math.isfinite(bound)]
        hard = (np.array([r for axis, _ in box for r in (axis, -axis)]).reshape(-1, dim),
                np.array([bound for _, bound in box for _ in (0, 1)], dtype=float))
        soft = _reach_rows(limits, state, dim)
    else:
        hard = _ball_rows(dim, limits.max_speed) if math.isfinite(limits.max_speed) else none
        soft = _reach_rows(limits, state, dim) if limits.kind == "single" else none
    mask = np.arange(len(hard[1]) + len(soft[1])) < len(hard[1])
    return np.vstack([hard[0], soft[0]]), np.concatenate([hard[1], soft[1]]), mask


def _cooperative(nearby: Nearby, k: int) -> np.ndarray:
    if nearby.cooperative is None:
        return np.ones(k, dtype=bool)
    return np.asarray(nearby.cooperative, dtype=bool).reshape(k)


def velocity_rows(position: np.ndarray, positions: np.ndarray, velocities: np.ndarray | None,
                  cooperative: np.ndarray, limits: SafetyLimits) -> tuple[np.ndarray, np.ndarray]:
    """Rows (1), divided by 2‖Δp‖ (norm 1): a (…, D) and b (…) with Δp = position − positions.
    Broadcasts: one agent (D,) against K (K, D), or a swarm (N, 1, D) against (N, D)."""
    dp = position - positions
    dist = np.sqrt((dp * dp).sum(axis=-1))
    rhs = np.where(cooperative, 0.5, 1.0) * limits.barrier_gain * (dist ** 2 - limits.separation ** 2)
    if velocities is not None:
        rhs = rhs - np.where(cooperative, 0.0, 2.0 * (dp * velocities).sum(axis=-1))
    return -dp / dist[..., None], rhs / (2.0 * dist)


def _acceleration_rows(state: AgentState, nearby: Nearby, limits: SafetyLimits,
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Rows (3) for every sensed agent, divided by ‖Δp‖ (norm 1); inside d: −n̂ᵀu ≤ −ρ a_b."""
    if state.velocity is None or nearby.velocities is None:
        raise SafetyError("the double integrator's barrier needs the velocities of the agent "
                          "and of every sensed agent")
    dp = state.position - nearby.positions
    dv = state.velocity - nearby.velocities
    dist = np.linalg.norm(dp, axis=1)
    coop = _cooperative(nearby, len(dist))
    a_b = braking(limits, dp.shape[1])
    share, alpha = np.where(coop, 0.5, 1.0), np.where(coop, 2.0 * a_b, a_b)
    gap = dist - limits.separation
    outside = gap > 1e-12 * limits.separation
    root = np.sqrt(2.0 * alpha * np.where(outside, gap, 1.0))
    pv = np.einsum("kd,kd->k", dp, dv)
    h = root + pv / dist
    rhs = (limits.barrier_gain * h * dist + np.einsum("kd,kd->k", dv, dv) - (pv / dist) ** 2
           + alpha * pv / root)
    return -dp / dist[:, None], np.where(outside, share * rhs / dist, -share * a_b)


def _inputs(command: Any, state: AgentState, nearby: Nearby, limits: SafetyLimits,
            ) -> tuple[np.ndarray, AgentState, Nearby, np.ndarray, np.ndarray]:
    """Validated arrays, the sensed agents only (within the sensing radius, not coincident),
    their indices into ``nearby`` and their distances."""
    u = np.asarray(command, dtype=float).reshape(-1)
    p = np.asarray(state.position, dtype=float).reshape(-1)
    dim = u.size
    if dim not in (2, 3) or p.size != dim or (limits.kind == "unicycle" and dim != 2):
        raise SafetyError(f"command {u.shape} and position {p.shape} must be one 2-D or 3-D "
                          "vector each (2-D for a unicycle)")
    pos = np.asarray(nearby.positions, dtype=float).reshape(-1, dim)
    if not math.isfinite(float(u @ u) + float(p @ p) + float(pos.sum())):
        raise SafetyError("the command and the positions must be finite numbers")
    gap = pos - p
    dist = np.sqrt((gap * gap).sum(axis=1))
    vel = None if nearby.velocities is None else np.asarray(nearby.velocities, float).reshape(-1, dim)
    coop = None if nearby.cooperative is None else _cooperative(nearby, len(pos))
    keep = np.flatnonzero((dist <= limits.sensing_radius) & (dist > 0))
    if len(keep) == len(pos):
        sensed = Nearby(pos, vel, coop)
    else:
        sensed = Nearby(pos[keep], None if vel is None else vel[keep],
                        None if coop is None else coop[keep])
    v = None if state.velocity is None else np.asarray(state.velocity, float).reshape(dim)
    return u, AgentState(p, v, state.heading), sensed, keep, dist


@dataclass(frozen=True, eq=False)
class QPRows:
    """The QP of one agent: the nominal command ``u``, rows ``a`` u ≤ ``b`` (the first
    ``barrier`` of them barrier rows, one per index in ``sensed``, an index into Nearby; the
    rest the limits), ``hard`` (the rows the fallback keeps: the limit polytope, which contains
    u = 0), the distance to the nearest sensed agent and whether it is inside d."""

    u: np.ndarray
    a: np.ndarray
    b: np.ndarray
    hard: np.ndarray
    sensed: np.ndarray
    closest: float
    breached: bool

    @property
    def barrier(self) -> int:
        return len(self.sensed)


def qp_rows(command: Any, state: AgentState, nearby: Nearby, limits: SafetyLimits) -> QPRows:
    """The rows of (QP) (module docstring) for one agent, each of norm 1."""
    u, own, sensed, keep, dist = _inputs(command, state, nearby, limits)
    dim = u.size
    if not len(keep):
        a_bar, b_bar = np.zeros((0, dim)), np.zeros(0)
    elif limits.command == "acceleration":
        a_bar, b_bar = _acceleration_rows(own, sensed, limits)
    else:
        a_bar, b_bar = velocity_rows(own.position, sensed.positions, sensed.velocities,
                                     _cooperative(sensed, len(keep)), limits)
    a_lim, b_lim, hard = limit_rows(limits, own, dim)
    closest = float(dist[keep].min()) if len(keep) else math.inf
    return QPRows(u, np.vstack([a_bar, a_lim]), np.concatenate([b_bar, b_lim]),
                  np.concatenate([np.zeros(len(b_bar), dtype=bool), hard]), keep, closest,
                  closest < limits.separation or (len(keep) < len(dist) and bool((dist == 0).any())))


def barrier_filter(command: Any, state: AgentState, nearby: Nearby,
                   limits: SafetyLimits) -> SafetyResult:
    """Solve (QP) of the module docstring for one agent (no deadlock escape: `safety_filter`).

    Examples
    --------
    >>> lim = SafetyLimits(min_distance=1.0)
    >>> r = barrier_filter([1.0, 0.0], AgentState(np.zeros(2)), Nearby(np.array([[1.5, 0.0]])), lim)
    >>> r.command.round(6).tolist(), r.active   # may close at ½·γ·h/(2‖Δp‖) = 0.208
    ([0.208333, 0.0], (0,))
    """
    qp = qp_rows(command, state, nearby, limits)
    res = project(qp.u, qp.a, qp.b)
    feasible, slack = res.feasible, 0.0
    if not feasible:
        relaxed = least_violating(qp.u, qp.a, qp.b, ~qp.hard)
        res, slack = replace(relaxed.projection, u=relaxed.u), relaxed.sigma
    pairs = [(k, m) for k, m in zip(res.active, res.multipliers, strict=True) if k < qp.barrier]
    return SafetyResult(
        command=res.u, nominal=qp.u, active=tuple(int(qp.sensed[k]) for k, _ in pairs),
        multipliers=tuple(m for _, m in pairs),
        limited=any(qp.barrier <= k < len(qp.b) for k in res.active),
        feasible=feasible, slack=slack, breached=qp.breached, closest=qp.closest)


def safety_filter(command: Any, state: AgentState, nearby: Nearby,
                  limits: SafetyLimits) -> SafetyResult:
    """The pipeline stage: `barrier_filter`; when the agent is stalled behind a barrier
    (`model.deadlock.stalled`) the result says so, and with ``limits.escape`` the right-hand
    rule's nominal command is filtered instead (``escaping``)."""
    first = barrier_filter(command, state, nearby, limits)
    velocity = state.velocity if limits.command == "acceleration" else None
    if not stalled(first.nominal, first.command, bool(first.active), limits.barrier_gain,
                   limits.min_distance, velocity):
        return first
    if not limits.escape:
        return replace(first, stalled=True)
    blocker = first.active[int(np.argmax(first.multipliers))]
    position = np.asarray(state.position, dtype=float).reshape(-1)
    others = np.asarray(nearby.positions, dtype=float).reshape(-1, position.size)
    second = barrier_filter(escape_command(first.nominal, position, others[blocker]), state,
                            nearby, limits)
    return replace(second, nominal=first.nominal, stalled=True, escaping=True)


# ---- settings -------------------------------------------------------------------------------


def default_min_distance(positions: np.ndarray, body_radius: float | None = None) -> float:
    """The default ``[safety] min_distance``.

    Points (no body): half the formation's smallest inter-agent distance, min_{i≠j}‖p_i − p_j‖/2.
    It scales with the formation (no units to guess), it leaves the nominal formation and every
    affine image that shrinks no pair below half its size outside the barrier's reach (the filter
    never distorts the formation it is asked to hold), and it is what a user sees as "agents
    never overlap" on a plot of the formation. Bodies of radius ρ: 2ρ, the distance at which two
    bodies touch (WAE's and the Robotarium's convention; add a margin by setting it).

    >>> default_min_distance(np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 1.0]]))
    0.5
    """
    if body_radius is not None:
        return 2.0 * _positive("body_radius", body_radius, infinite=False)
    pos = np.asarray(positions, dtype=float)
    diff = pos[:, None, :] - pos[None, :, :]
    dist = np.sqrt(np.einsum("ijd,ijd->ij", diff, diff))
    smallest = float(dist[np.triu_indices(len(pos), 1)].min())
    if not smallest > 0:
        raise SafetyError("two agents of the formation coincide: no min_distance keeps them apart")
    return smallest / 2.0


def min_distance_problem(positions: np.ndarray, min_distance: float) -> str | None:
    """Why the formation itself breaks ``min_distance`` (the filter would hold a pair off its
    place), or None."""
    pos = np.asarray(positions, dtype=float)
    diff = pos[:, None, :] - pos[None, :, :]
    dist = np.sqrt(np.einsum("ijd,ijd->ij", diff, diff)) + np.diag(np.full(len(pos), np.inf))
    i, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
    if dist[i, j] >= min_distance:
        return None
    return (f"agents {min(i, j)} and {max(i, j)} are {dist[i, j]:.3g} apart in the formation, "
            f"closer than [safety] min_distance = {min_distance:g}: the filter would keep them off "
            f"their places; lower min_distance below {dist[i, j]:.3g} or spread the formation")


def barrier_step_problem(barrier_gain: float, dt: float) -> str | None:
    """Why γ·dt breaks the discrete-time guarantee h_{k+1} ≥ (1 − γ dt) h_k ≥ 0, or None.

    >>> print(barrier_step_problem(2.0, 1.0))
    barrier_gain * dt = 2 lets a pair cross min_distance within one step: it needs barrier_gain * dt <= 1
    """
    if barrier_gain * dt > 1.0:
        return (f"barrier_gain * dt = {barrier_gain * dt:g} lets a pair cross min_distance within "
                "one step: it needs barrier_gain * dt <= 1")
    return None


def min_sensing_radius(limits: SafetyLimits, dt: float, latency: float = 0.0, dim: int = 3) -> float:
    """The smallest sensing radius with which no unsensed agent can reach d within one step of
    dt plus the frames' latency τ: d + 2 v_max (dt + τ), plus the braking distance v_max²/a_b of
    two agents closing at 2 v_max for the double integrator (a_b of the ``dim``-D polytope; 3-D,
    the smaller, by default). inf without a speed limit."""
    if math.isinf(limits.max_speed):
        return math.inf
    reach = limits.separation + 2.0 * limits.max_speed * (dt + latency)
    if limits.kind == "double":
        reach += limits.max_speed ** 2 / braking(limits, dim)
    return reach


def certified_speed(limits: SafetyLimits, sensing_radius: float, dt: float,
                    latency: float = 0.0, dim: int = 3) -> float:
    """The largest max_speed whose `min_sensing_radius` is ``sensing_radius``: the speed limit a
    body without one (a point) must take so that what it does not hear cannot hit it."""
    room = sensing_radius - limits.separation
    if not room > 0:
        raise SafetyError(f"sensing_radius = {sensing_radius:g} must exceed the separation "
                          f"{limits.separation:g}")
    tau = dt + latency
    if limits.kind != "double":
        return room / (2.0 * tau)
    a_b = braking(limits, dim)
    return -a_b * tau + math.sqrt((a_b * tau) ** 2 + a_b * room)
