"""model.safety / model.projection: the filter's QP against a reference solver (cvxpy + Clarabel,
tests only), its constraints and limits, the barrier rows against ḣ ≥ −γh, the infeasible
fallback, the discrete-time guarantee, and the swarm form against the per-agent filter."""

from __future__ import annotations

import math
import warnings

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rigidswarm.model.projection import RELAXATION_WEIGHT, least_violating, project
from rigidswarm.model.safety import (
    AgentState,
    Nearby,
    SafetyError,
    SafetyLimits,
    barrier_filter,
    barrier_step_problem,
    certified_speed,
    default_min_distance,
    limit_polytope,
    min_distance_problem,
    min_sensing_radius,
    qp_rows,
    safety_filter,
)
from rigidswarm.model.safety_swarm import closest_along_step, swarm_commands

PROPERTY = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])
TIGHT = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11}


def _reference(u0: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """min ‖u − u0‖² s.t. a u ≤ b by Clarabel; None when it reports infeasible."""
    x = cp.Variable(u0.size)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x - u0)), [a @ x <= b] if len(b) else [])
    prob.solve(solver=cp.CLARABEL, **TIGHT)
    return None if prob.status in ("infeasible", "infeasible_inaccurate") else np.asarray(x.value)


def _reference_relaxed(u0: np.ndarray, a: np.ndarray, b: np.ndarray,
                       soft: np.ndarray) -> tuple[np.ndarray, float, bool]:
    """The relaxed QP by Clarabel: (u, s, whether Clarabel calls its answer accurate). The
    slack is solved for as t = √weight · s, the objective ‖x − u0‖² + t² (priced 1e6 as s,
    Clarabel failed outright on a case whose slack is 4.6)."""
    root = float(np.sqrt(RELAXATION_WEIGHT))
    x, t = cp.Variable(u0.size), cp.Variable()
    cons = [a[soft] @ x - t / root <= b[soft], t >= 0]
    if np.any(~soft):
        cons.append(a[~soft] @ x <= b[~soft])
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x - u0) + cp.square(t)), cons)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "Solution may be inaccurate": returned
        prob.solve(solver=cp.CLARABEL, **TIGHT)
    return np.asarray(x.value), float(t.value) / root, prob.status == "optimal"


def _check_relaxed(u0: np.ndarray, a: np.ndarray, b: np.ndarray, soft: np.ndarray,
                   u: np.ndarray, s: float) -> None:
    """(u, s) solves the relaxed QP as Clarabel does. When Clarabel calls its answer inaccurate
    (it breaks its constraints a little: one seen by 2.6e-4, ours by 5e-11), its objective may
    be below the true optimum, so ours must only come within 1e-3 of it."""
    ref_u, ref_s, accurate = _reference_relaxed(u0, a, b, soft)
    if accurate:
        assert abs(s - ref_s) <= 1e-5 * (1 + ref_s)
        assert np.linalg.norm(u - ref_u) <= 1e-4 * (1 + np.linalg.norm(u0))
        return

    def objective(x: np.ndarray, t: float) -> float:
        return float(np.sum((x - u0) ** 2) + RELAXATION_WEIGHT * t * t)

    assert objective(u, s) <= objective(ref_u, ref_s) * (1 + 1e-3) + 1e-9


@st.composite
def polyhedra(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n, m = draw(st.integers(1, 4)), draw(st.integers(0, 30))
    a = rng.normal(size=(m, n))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    inside = rng.normal(size=n)
    b = a @ inside + rng.exponential(size=m) * draw(st.sampled_from([0.0, 0.01, 0.5, 2.0]))
    if draw(st.booleans()):
        b = b - rng.exponential(size=m)  # often infeasible
    return rng.normal(size=n) * 3, a, b


@PROPERTY
@given(polyhedra())
def test_projection_matches_the_reference_qp(case: tuple) -> None:
    u0, a, b = case
    ours = project(u0, a, b)
    ref = _reference(u0, a, b)
    assert ours.feasible == (ref is not None)
    if ref is None:
        return
    assert np.all(a @ ours.u <= b + 1e-9)
    obj, ref_obj = float(np.sum((ours.u - u0) ** 2)), float(np.sum((ref - u0) ** 2))
    assert obj <= ref_obj + 1e-7 * (1 + ref_obj)
    assert np.linalg.norm(ours.u - ref) <= 1e-4 * (1 + np.linalg.norm(u0))
    lam = np.zeros(len(b))  # KKT: u = u0 − Aᵀλ, λ ≥ 0, complementary
    lam[list(ours.active)] = ours.multipliers
    assert np.all(lam >= -1e-12)
    assert np.allclose(ours.u, u0 - a.T @ lam, atol=1e-9)
    assert np.all(np.abs(lam * (a @ ours.u - b)) <= 1e-8)


@PROPERTY
@given(polyhedra(), st.data())
def test_least_violating_matches_the_relaxed_reference(case: tuple, data: st.DataObject) -> None:
    u0, a, b = case
    n = u0.size
    box = np.vstack([np.eye(n), -np.eye(n)])  # hard rows: |u_k| ≤ 2, which contain u = 0
    soft = np.r_[np.ones(len(b), bool), np.zeros(2 * n, bool)]
    a_all, b_all = np.vstack([a, box]), np.r_[b, np.full(2 * n, 2.0)]
    ours = least_violating(u0, a_all, b_all, soft)
    assert np.all(box @ ours.u <= 2.0 + 1e-9)
    assert np.all(a @ ours.u <= b + ours.sigma + 1e-9)
    assert ours.sigma >= 0
    _check_relaxed(u0, a_all, b_all, soft, ours.u, ours.sigma)


# ---- the filter ------------------------------------------------------------------------------


@st.composite
def filter_cases(draw: st.DrawFn) -> tuple[np.ndarray, AgentState, Nearby, SafetyLimits]:
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(["single", "quadrotor", "double", "unicycle"]))
    dim = 2 if kind == "unicycle" else draw(st.sampled_from([2, 3]))
    k = draw(st.integers(0, 8))
    e = rng.normal(size=(k, dim))
    near = e / np.linalg.norm(e, axis=1, keepdims=True) * rng.uniform(0.7, 4.0, (k, 1))
    speed = draw(st.sampled_from([math.inf, 0.5, 2.0]))
    limits = SafetyLimits(
        min_distance=1.0, kind=kind, barrier_gain=draw(st.sampled_from([0.5, 1.0, 4.0])),
        max_speed=speed if kind != "double" or math.isfinite(speed) else 3.0,
        max_accel=draw(st.sampled_from([0.5, 2.0])), max_turn_rate=2.0,
        lookahead=0.2 if kind == "unicycle" else 0.0, dt=draw(st.sampled_from([None, 0.5])))
    state = AgentState(np.zeros(dim), rng.normal(size=dim) * 0.5, float(rng.uniform(-4, 4)))
    nearby = Nearby(near, rng.normal(size=(k, dim)) * 0.5, rng.random(k) < 0.7)
    return rng.normal(size=dim) * 3, state, nearby, limits


def _check_limits(u: np.ndarray, state: AgentState, limits: SafetyLimits) -> None:
    if limits.kind == "unicycle":
        e = np.array([math.cos(state.heading), math.sin(state.heading)])
        assert abs(e @ u) <= limits.max_speed + 1e-9
        assert abs(np.array([-e[1], e[0]]) @ u) <= limits.lookahead * limits.max_turn_rate + 1e-9
    else:
        bound = limits.max_accel if limits.kind == "double" else limits.max_speed
        assert np.linalg.norm(u) <= bound * (1 + 1e-9)


def _check_reachable(u: np.ndarray, state: AgentState, limits: SafetyLimits) -> None:
    if limits.dt is not None and limits.kind in ("single", "unicycle"):  # reachable in a tick
        change = u - state.velocity
        if limits.kind == "unicycle":
            change = np.array([math.cos(state.heading), math.sin(state.heading)]) @ change
        assert np.linalg.norm(change) <= limits.max_accel * limits.dt * (1 + 1e-9) + 1e-12


@PROPERTY
@given(filter_cases())
def test_filter_is_the_reference_qp_or_its_defined_fallback(case: tuple) -> None:
    u0, state, nearby, limits = case
    res = barrier_filter(u0, state, nearby, limits)
    qp = qp_rows(u0, state, nearby, limits)
    ref = _reference(u0, qp.a, qp.b)
    _check_limits(res.command, state, limits)
    if ref is not None:
        assert res.feasible and res.slack == 0.0
        _check_reachable(res.command, state, limits)
        assert np.all(qp.a @ res.command <= qp.b + 1e-9)
        assert np.linalg.norm(res.command - ref) <= 1e-4 * (1 + np.linalg.norm(u0))
    else:  # the documented fallback: least-violating, flagged
        assert not res.feasible and res.slack > 0
        _check_relaxed(u0, qp.a, qp.b, ~qp.hard, res.command, res.slack)
    assert set(res.active) <= set(range(len(nearby.positions)))
    assert res.breached == bool(np.any(np.linalg.norm(nearby.positions, axis=1) < limits.separation))


@PROPERTY
@given(st.integers(0, 2**32 - 1), st.sampled_from([2, 3]), st.sampled_from([0.5, 1.0, 3.0]))
def test_two_filtering_agents_keep_hdot_above_minus_gamma_h(seed: int, dim: int,
                                                            gamma: float) -> None:
    """Rows (1) and (3) are each agent's half of ḣ ≥ −γh: both filter, and ḣ (by central
    differences of h along the pair's motion) is ≥ −γh."""
    rng = np.random.default_rng(seed)
    p = [np.zeros(dim), rng.normal(size=dim) * 2]
    if np.linalg.norm(p[1]) < 1.1:
        p[1] *= 1.1 / np.linalg.norm(p[1])
    v = [rng.normal(size=dim) * 0.3, rng.normal(size=dim) * 0.3]
    for kind in ("single", "double"):
        lim = SafetyLimits(min_distance=1.0, kind=kind, max_accel=50.0, barrier_gain=gamma)
        u = [barrier_filter(rng.normal(size=dim) * 3, AgentState(p[i], v[i]),
                            Nearby(p[1 - i][None], v[1 - i][None]), lim) for i in (0, 1)]
        if not (u[0].feasible and u[1].feasible):
            continue

        def h(t: float, lim: SafetyLimits = lim, u: list = u) -> float:
            if lim.kind == "single":
                dp = p[0] - p[1] + t * (u[0].command - u[1].command)
                return float(dp @ dp) - 1.0
            dp = p[0] - p[1] + t * (v[0] - v[1]) + 0.5 * t * t * (u[0].command - u[1].command)
            dv = v[0] - v[1] + t * (u[0].command - u[1].command)
            d = float(np.linalg.norm(dp))
            alpha = 2 * limit_polytope(dim)[1] * lim.max_accel
            return math.sqrt(2 * alpha * (d - 1.0)) + float(dp @ dv) / d

        if lim.kind == "double" and h(0.0) < 0:
            continue
        eps = 1e-6
        hdot = (h(eps) - h(-eps)) / (2 * eps)
        assert hdot >= -gamma * h(0.0) - 1e-5 * (1 + abs(h(0.0)))


def test_velocity_filter_slows_the_approach_exactly_as_the_barrier_allows() -> None:
    lim = SafetyLimits(min_distance=1.0, barrier_gain=1.0)
    r = barrier_filter([1.0, 0.0], AgentState(np.zeros(2)), Nearby(np.array([[2.0, 0.0]])), lim)
    assert r.active == (0,) and r.feasible and not r.breached
    assert np.allclose(r.command, [0.5 * (4 - 1) / 4, 0.0])  # −2Δpᵀu ≤ ½γh: u_x ≤ 3/8
    lead = barrier_filter([1.0, 0.0], AgentState(np.zeros(2)),
                          Nearby(np.array([[2.0, 0.0]]), np.array([[-0.25, 0.0]]),
                                 np.array([False])), lim)
    assert np.allclose(lead.command, [0.75 - 0.25, 0.0])  # full share, minus its approach
    free = barrier_filter([-1.0, 0.3], AgentState(np.zeros(2)), Nearby(np.array([[2.0, 0.0]])),
                          lim)
    assert free.active == () and np.allclose(free.command, [-1.0, 0.3])
    far = SafetyLimits(min_distance=1.0, sensing_radius=1.5)
    assert barrier_filter([1.0, 0.0], AgentState(np.zeros(2)), Nearby(np.array([[2.0, 0.0]])),
                          far).closest == math.inf


def test_inside_min_distance_the_filter_separates_and_flags_it() -> None:
    lim = SafetyLimits(min_distance=1.0, max_speed=1.0)
    r = barrier_filter([0.0, 0.0], AgentState(np.zeros(2)), Nearby(np.array([[0.5, 0.0]])), lim)
    assert r.breached and r.feasible and r.command[0] < 0  # moves away
    ring = np.array([[0.5 * math.cos(a), 0.5 * math.sin(a)] for a in (0, 2.1, 4.2)])
    trapped = barrier_filter([0.3, 0.0], AgentState(np.zeros(2)), Nearby(ring), lim)
    assert not trapped.feasible and trapped.slack > 0  # no way out: least violating
    assert np.linalg.norm(trapped.command) <= 1.0 + 1e-9
    stop_violation = np.max(qp_rows([0.0, 0.0], AgentState(np.zeros(2)), Nearby(ring), lim).b * -1)
    assert trapped.slack <= stop_violation + 1e-9  # no worse than stopping


def test_separation_of_unicycle_lookahead_points_and_settings_errors() -> None:
    assert SafetyLimits(min_distance=1.0, kind="unicycle", lookahead=0.25).separation == 1.5
    for kw, match in [({"kind": "boat"}, "unknown"), ({"min_distance": 0.0}, "min_distance"),
                      ({"kind": "double"}, "max_accel"), ({"kind": "unicycle"}, "look-ahead"),
                      ({"barrier_gain": -1.0}, "barrier_gain")]:
        with pytest.raises(SafetyError, match=match):
            SafetyLimits(**{"min_distance": 1.0, **kw})
    lim = SafetyLimits(min_distance=1.0)
    with pytest.raises(SafetyError, match="finite"):
        barrier_filter([math.nan, 0.0], AgentState(np.zeros(2)), Nearby.empty(2), lim)
    with pytest.raises(SafetyError, match="2-D or 3-D"):
        barrier_filter([1.0], AgentState(np.zeros(1)), Nearby.empty(1), lim)
    with pytest.raises(SafetyError, match="velocities"):
        barrier_filter([1.0, 0.0], AgentState(np.zeros(2)), Nearby(np.ones((1, 2))),
                       SafetyLimits(min_distance=1.0, kind="double", max_accel=1.0))
    with pytest.raises(SafetyError, match="heading"):
        barrier_filter([1.0, 0.0], AgentState(np.zeros(2)), Nearby.empty(2),
                       SafetyLimits(min_distance=1.0, kind="unicycle", lookahead=0.1, max_speed=1))


@pytest.mark.parametrize("dim", [2, 3])
def test_limit_polytope_is_inscribed_in_the_ball_and_holds_its_inradius(dim: int) -> None:
    normals, c = limit_polytope(dim)
    rng = np.random.default_rng(dim)
    d = rng.normal(size=(20000, dim))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    reach = c / np.max(d @ normals.T, axis=1)  # boundary radius of the polytope along d
    assert reach.max() <= 1 + 1e-9  # inside the unit ball
    assert reach.min() >= c - 1e-12  # contains the ball of radius c
    assert reach.max() >= 1 - 1e-3  # and touches the unit sphere (vertices on it)


def test_a_body_applies_exactly_the_command_the_filter_certified() -> None:
    from rigidswarm.model.bodies import BodySpec, make_body

    spec = BodySpec.default("single").with_limits(max_speed=1.0, max_accel=0.5)
    body = make_body(spec, 2)
    lim = SafetyLimits.for_body(spec, 1.0, dt=0.2)
    assert (lim.kind, lim.max_speed, lim.max_accel, lim.dt) == ("single", 1.0, 0.5, 0.2)
    state = np.array([[0.0, 0.0, 0.3, 0.0]])  # p, v: moving towards the agent at (1.5, 0)
    r = barrier_filter([1.0, 0.5], AgentState(state[0, :2], state[0, 2:]),
                       Nearby(np.array([[1.5, 0.0]])), lim)
    assert r.feasible and np.linalg.norm(r.command - state[0, 2:]) <= 0.5 * 0.2 + 1e-12
    step = body.step(state, r.command[None], 0.2, spec.limits)
    assert not step.saturated[0] and np.allclose(step.state[0, 2:], r.command, atol=1e-15)
    with pytest.raises(SafetyError, match="max_accel"):
        SafetyLimits.for_body(BodySpec.default("double"), 1.0)
    quad = SafetyLimits.for_body(BodySpec.default("quadrotor"), 0.2, barrier_gain=2.0)
    assert (quad.command, quad.max_speed, quad.barrier_gain) == ("velocity", 1.0, 2.0)


# ---- time: discrete guarantee, double integrator ------------------------------------------------


def _goal_swarm(seed: int, n: int = 8, dim: int = 2) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    z = rng.uniform(-3, 3, (n, dim))
    while np.min(np.linalg.norm(z[:, None] - z[None], axis=2) + 9 * np.eye(n)) < 1.0:
        z = rng.uniform(-3, 3, (n, dim))
    return z, z[rng.permutation(n)]  # swap places among themselves


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10**6), st.sampled_from([2, 3]))
def test_euler_steps_never_break_min_distance_with_gamma_dt_at_most_one(seed: int,
                                                                        dim: int) -> None:
    z, goal = _goal_swarm(seed, dim=dim)
    dt = 0.5
    lim = SafetyLimits(min_distance=1.0, barrier_gain=1.0 / dt)  # γ dt = 1: the boundary case
    assert barrier_step_problem(lim.barrier_gain, dt) is None
    for _ in range(40):
        s = swarm_commands(z, goal - z, lim)
        nxt = z + dt * s.commands
        assert closest_along_step(z, nxt)[0] >= 1.0 - 1e-9
        z = nxt


def test_without_the_filter_the_same_swap_collides() -> None:
    z, goal = np.array([[-3.0, 0.0], [3.0, 0.05]]), np.array([[3.0, 0.0], [-3.0, 0.05]])
    assert closest_along_step(z, goal)[0] < 0.1
    lim = SafetyLimits(min_distance=1.0)
    closest = math.inf
    for _ in range(200):
        nxt = z + 0.5 * swarm_commands(z, goal - z, lim).commands
        closest, z = min(closest, closest_along_step(z, nxt)[0]), nxt
    assert closest >= 1.0 - 1e-9


def test_double_integrators_head_on_brake_before_min_distance() -> None:
    """Continuous-time guarantee, integrated at dt = 1 ms: the approach stops at d_s (to the
    O(dt) of the integration), while the unfiltered pair runs through each other."""
    lim = SafetyLimits(min_distance=1.0, kind="double", max_accel=1.0, max_speed=2.0,
                       barrier_gain=2.0)
    for filtered in (True, False):
        p = np.array([[-4.0, 0.0], [4.0, 0.0]])
        v = np.array([[1.5, 0.0], [-1.5, 0.0]])
        closest, dt = math.inf, 1e-3
        for _ in range(8000):
            nominal = np.clip(-(p - p[::-1]) * 0.5 - v, -1, 1)  # each heads for the other's place
            a = swarm_commands(p, nominal, lim, velocities=v).commands if filtered else nominal
            v = v + dt * a
            p = p + dt * v
            closest = min(closest, float(np.linalg.norm(p[0] - p[1])))
        if filtered:
            assert closest >= 1.0 - 2e-3
        else:
            assert closest < 0.5


def test_swarm_commands_equal_the_per_agent_filter() -> None:
    rng = np.random.default_rng(5)
    z = rng.uniform(-2, 2, (12, 2))
    nominal = rng.normal(size=(12, 2)) * 2
    moving = rng.random(12) < 0.8
    vel = rng.normal(size=(12, 2)) * 0.2
    for lim in (SafetyLimits(min_distance=0.4, max_speed=1.5, sensing_radius=2.0),
                SafetyLimits(min_distance=0.4, max_speed=1.5, max_accel=2.0, dt=0.2),
                SafetyLimits(min_distance=0.4, kind="double", max_accel=1.0)):
        s = swarm_commands(z, nominal, lim, moving=moving, velocities=vel)
        for i in range(12):
            if not moving[i]:
                assert np.array_equal(s.commands[i], nominal[i])
                continue
            others = np.arange(12) != i
            r = safety_filter(nominal[i], AgentState(z[i], vel[i]),
                              Nearby(z[others], vel[others], moving[others]), lim)
            assert np.allclose(s.commands[i], r.command, atol=1e-12)
        assert 0 < s.solved <= int(moving.sum())


# ---- settings ----------------------------------------------------------------------------------


def test_default_min_distance_and_the_checks_around_it() -> None:
    p = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 1.0], [2.0, 2.0]])
    assert default_min_distance(p) == 0.5
    assert default_min_distance(p, body_radius=0.1) == 0.2
    assert min_distance_problem(p, 0.5) is None
    assert "agents 0 and 2 are 1 apart" in min_distance_problem(p, 1.5)
    with pytest.raises(SafetyError, match="coincide"):
        default_min_distance(np.zeros((3, 2)))
    assert "barrier_gain * dt = 1.5" in barrier_step_problem(3.0, 0.5)


@pytest.mark.parametrize("kind", ["single", "double"])
def test_certified_speed_inverts_the_sensing_radius(kind: str) -> None:
    lim = SafetyLimits(min_distance=0.3, kind=kind, max_accel=2.0, max_speed=1.3)
    r = min_sensing_radius(lim, dt=0.1, latency=0.05, dim=2)
    assert r > 0.3 + 2 * 1.3 * 0.15 - 1e-12
    assert certified_speed(lim, r, dt=0.1, latency=0.05, dim=2) == pytest.approx(1.3, rel=1e-12)
    assert min_sensing_radius(SafetyLimits(min_distance=0.3), dt=0.1) == math.inf
    with pytest.raises(SafetyError, match="exceed"):
        certified_speed(lim, 0.2, dt=0.1)


@pytest.mark.parametrize("module", [*(f"rigidswarm.model.{m}" for m in (
    "projection", "safety", "safety_swarm", "deadlock", "clearance", "sensing")),
    "rigidswarm.wire.cells"])
def test_docstring_examples_run(module: str) -> None:
    import doctest
    import importlib

    result = doctest.testmod(importlib.import_module(module))
    assert result.failed == 0 and result.attempted > 0
