"""Bodies: specs and their errors, point and unicycle dynamics within their limits, the stability
check against real divergence, decay rates against the prediction, on real P1 designs
(polygon-10, leaders 0, 3, 7; xiao-6 leaderless). Quadrotors: tests/test_bodies_quadrotor.py."""

import json
import math

import numpy as np
import pytest

from rigidswarm.designer.p1 import design_sparse_stress
from rigidswarm.model import simulator as sim
from rigidswarm.model.bodies import (
    BodyError,
    BodySpec,
    Limits,
    QuadrotorParams,
    make_body,
    neighbour_sum,
    stability,
)
from rigidswarm.model.bodies.simulate import simulate_bodies
from rigidswarm.model.formations import load_formation
from rigidswarm.model.maneuver import preset_maneuver

LEADERS = (0, 3, 7)


@pytest.fixture(scope="module")
def polygon():
    design = design_sparse_stress(load_formation("polygon-10", LEADERS))
    return design.omega, design.formation.positions


def _start(pos, seed=0, scale=0.4):
    return pos + scale * np.random.default_rng(seed).normal(size=pos.shape)


def _follower_rows(n):
    return [i for i in range(n) if i not in LEADERS]


# ---- specs --------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["single", "double", "unicycle", "quadrotor"])
def test_spec_round_trips_through_json(kind):
    spec = BodySpec.default(kind)
    if kind == "double":
        spec = spec.with_params(damping=3.5).with_limits(max_speed=2.0)
    back = BodySpec.from_dict(json.loads(json.dumps(spec.to_dict())))
    assert back == spec and back.to_dict() == spec.to_dict()


@pytest.mark.parametrize(("build", "message"), [
    (lambda: BodySpec("boat"), "not one of single, double, unicycle, quadrotor"),
    (lambda: BodySpec.default("quadrotor").with_params(mass=-0.03), "mass = -0.03 must be > 0"),
    (lambda: BodySpec.default("single").with_limits(max_speed=0.0), "max_speed = 0.0 must be > 0"),
    (lambda: BodySpec.default("double").with_limits(max_accel=float("nan")), "finite number"),
    (lambda: BodySpec.default("double").with_limits(max_turn_rate=1.0), "for unicycles"),
    (lambda: BodySpec.default("double").with_params(damping=0.0), "damping = 0.0 must be > 0"),
    (lambda: BodySpec.default("single").with_params(damping=1.0), "has no parameter damping"),
    (lambda: BodySpec.default("unicycle").with_limits(top_speed=1.0), "no limit top_speed"),
    (lambda: BodySpec.default("quadrotor").with_params(mass=0.1), "cannot lift"),
    (lambda: BodySpec.default("quadrotor").with_params(substep_rate=50.0), "at least 100 Hz"),
    (lambda: BodySpec.default("quadrotor").with_params(inertia=(1e-5, 1e-5)), "three numbers"),
    (lambda: BodySpec.from_dict({"kind": "unicycle", "wheels": 2}), "unknown body keys"),
    (lambda: BodySpec.from_dict({"kind": "unicycle", "limits": {"speed": 1}}), "no limit speed"),
    (lambda: BodySpec("double", QuadrotorParams()), "takes DoubleParams"),
])
def test_bad_specs_are_clear_errors(build, message):
    with pytest.raises(BodyError, match=message):
        build()


def test_a_unicycle_cannot_drive_a_3d_formation():
    with pytest.raises(BodyError, match="drives in the plane, but the formation is 3-D"):
        make_body(BodySpec.default("unicycle"), 3)
    cube = design_sparse_stress(load_formation("prism:4", (0, 1, 2, 4)))
    with pytest.raises(BodyError, match="drives in the plane"):
        sim.simulate(cube.omega, cube.formation.positions, cube.formation.positions, 10, 0.05,
                     leaders=(0, 1, 2, 4), body=BodySpec.default("unicycle"))


# ---- one code for the swarm and for one agent -----------------------------------------------


@pytest.mark.parametrize("kind", ["single", "double", "unicycle", "quadrotor"])
def test_an_agent_steps_its_row_of_the_swarm(polygon, kind):
    """Agent i's own tick (neighbour_sum over its neighbours, then its body's command and step on
    its one row) equals row i of the swarm's tick, for every body."""
    omega, pos = polygon
    spec = BodySpec.default(kind)
    spec = spec.with_params(damping=3.0) if kind == "double" else spec
    body = make_body(spec, 2)
    rng = np.random.default_rng(3)
    headings = rng.uniform(-3, 3, len(pos)) if kind == "unicycle" else None
    state = body.initial_state(_start(pos), headings)
    if kind in ("single", "double"):
        state[:, 2:] = 0.2 * rng.normal(size=(len(pos), 2))  # moving already
    shared = body.shared(state)
    swarm = body.step(state, body.command(omega @ shared, 1.5), 0.05, spec.limits)
    for i in range(len(pos)):
        nbrs = [j for j in range(len(pos)) if j != i and omega[i, j] != 0]
        s_i = neighbour_sum(shared[i], -omega[i, nbrs], shared[nbrs])
        one = body.step(state[i:i + 1], body.command(s_i[None, :], 1.5), 0.05, spec.limits)
        assert np.allclose(one.state, swarm.state[i:i + 1], rtol=0, atol=1e-12)
        assert one.saturated[0] == swarm.saturated[i]


# ---- point bodies -------------------------------------------------------------------------


def test_single_integrator_limits_hold_at_every_tick_and_flags_are_right(polygon):
    omega, pos = polygon
    limits = Limits(max_speed=0.05, max_accel=0.2)
    dt = 0.05
    run = simulate_bodies(omega, _start(pos), 3000, dt, BodySpec("single", None, limits),
                          leaders=LEADERS, positions=pos)
    p, v = run.states[:, :, :2], run.states[:, :, 2:]
    assert np.max(np.linalg.norm(v, axis=2)) <= 0.05 * (1 + 1e-12)
    assert np.max(np.linalg.norm(np.diff(v, axis=0), axis=2)) <= 0.2 * dt * (1 + 1e-12)
    assert np.allclose(np.diff(p, axis=0), dt * v[1:], atol=1e-15)  # p⁺ = p + dt v⁺
    assert run.saturated[list(_follower_rows(10))].min() > 0 and run.saturated[list(LEADERS)].max() == 0
    body = make_body(BodySpec("single", None, limits), 2)
    state = body.initial_state(np.zeros((3, 2)))
    cmd = np.array([[0.001, 0.0], [0.2, 0.0], [0.0, 0.009]])  # under, over speed, over accel
    tick = body.step(state, cmd, dt, limits)
    assert tick.saturated.tolist() == [False, True, False]
    assert np.allclose(tick.state[1, 2:], [0.01, 0.0])  # the accel limit bites first: 0.2 * dt


def test_double_integrator_integrates_the_held_acceleration_exactly():
    body = make_body(BodySpec("double").with_params(damping=2.0), 3)
    rng = np.random.default_rng(1)
    state = rng.normal(size=(5, 6))
    accel = rng.normal(size=(5, 3))
    dt = 0.1
    new = body.step(state, accel, dt, Limits()).state
    p, v = state[:, :3], state[:, 3:]
    assert np.allclose(new[:, 3:], v + dt * accel, atol=1e-15)
    assert np.allclose(new[:, :3], p + dt * v + 0.5 * dt * dt * accel, atol=1e-15)


def test_double_integrator_limits_hold_at_every_tick(polygon):
    omega, pos = polygon
    dt, limits = 0.05, Limits(max_speed=0.08, max_accel=0.05)
    run = simulate_bodies(omega, _start(pos), 4000, dt,
                          BodySpec("double", None, limits).with_params(damping=4.0),
                          leaders=LEADERS, positions=pos)
    v = run.states[:, :, 2:]
    assert np.max(np.linalg.norm(v, axis=2)) <= 0.08 * (1 + 1e-12)
    assert np.max(np.linalg.norm(np.diff(v, axis=0), axis=2)) <= 0.05 * dt * (1 + 1e-12)
    assert run.saturated.max() > 0.01 and (run.saturated > 0).sum() >= 5  # the limits did act
    errors = sim.tracking_errors(run.trajectory, pos, LEADERS)
    assert errors[-1] < 1e-3 * errors[0]  # and the swarm still converged


def test_double_integrator_energy_only_falls(polygon):
    """Leaderless, E = ½|V|² + ½ g tr(PᵀΩP) has dE/dt = −k_v tr(VᵀΩV) ≤ 0; the sampled loop
    follows it to O(dt²) per tick and loses almost all of it."""
    omega, pos = polygon
    g, dt = 1.0, 0.01
    run = simulate_bodies(omega, _start(pos, 2), 6000, dt,
                          BodySpec("double").with_params(damping=3.0), g)
    p, v = run.states[:, :, :2], run.states[:, :, 2:]
    energy = 0.5 * np.sum(v * v, axis=(1, 2)) + 0.5 * g * np.einsum("kid,ij,kjd->k", p, omega, p)
    assert np.max(np.diff(energy)) <= 1e-3 * dt * energy[0]
    assert energy[-1] < 1e-6 * energy[0]


@pytest.mark.parametrize("damping", [None, 2.0, 6.0])
def test_double_integrator_decays_at_the_predicted_rate(polygon, damping):
    omega, pos = polygon
    spec = BodySpec("double").with_params(damping=damping)
    rep = sim.simulate(omega, pos, _start(pos), 6000, 0.05, 1.0, LEADERS, body=spec)
    assert rep.fit is not None and rep.fit.rate == pytest.approx(rep.rate_theory_euler, rel=0.02)
    chosen = rep.body.spec.params.damping
    body = make_body(rep.body.spec, 2)
    lam = sim.relevant_eigenvalues(omega, 2, LEADERS)
    # the continuous rate: min over modes of −max Re root of s² + k_v λ s + g λ, in closed form
    closed = [k * l / 2 if k * k * l < 4 else (k * l - math.sqrt(k * k * l * l - 4 * l)) / 2
              for k, l in ((chosen, l) for l in lam)]
    assert rep.rate_theory_continuous == pytest.approx(min(closed), rel=1e-9)
    assert np.allclose(stability.mode_rates(body, lam, 1.0), closed, rtol=1e-9)
    assert rep.errors[-1] < 1e-8 * rep.errors[0]


def test_closed_loop_eigenvalues_give_the_discrete_rate(polygon):
    """The tick's eigenvalues z of each mode λ are the roots of z² − tr z + det (module
    docstring of `stability`), and the largest |z| is the predicted rate's."""
    omega, _ = polygon
    spec, dt, kv = BodySpec("double").with_params(damping=3.0), 0.1, 3.0
    z = stability.closed_loop_eigenvalues(spec, omega, 2, LEADERS, 1.0, dt)
    lam = sim.relevant_eigenvalues(omega, 2, LEADERS)
    tr = 2 - kv * lam * dt - lam * dt * dt / 2
    det = 1 - kv * lam * dt + lam * dt * dt / 2
    assert np.allclose(z.sum(axis=1), tr) and np.allclose(z.prod(axis=1), det)
    rate = stability.predicted_rate(spec, omega, 2, LEADERS, 1.0, dt)
    assert rate == pytest.approx(-math.log(np.abs(z).max()) / dt, rel=1e-12)


def test_best_damping_beats_its_neighbours(polygon):
    omega, _ = polygon
    lam = sim.relevant_eigenvalues(omega, 2, LEADERS)
    best = stability.best_damping(lam, 1.0)

    def rate(kv):
        return stability.predicted_rate(BodySpec("double").with_params(damping=kv), omega, 2,
                                        LEADERS, 1.0)

    assert rate(best) > rate(0.9 * best) and rate(best) > rate(1.1 * best)
    assert rate(best) > sim.theoretical_rate(omega, 2, 1.0, LEADERS)  # faster than points


# ---- stability: refused settings really diverge -----------------------------------------------


@pytest.mark.parametrize(("spec", "gain"), [
    (BodySpec("double").with_params(damping=4.0), 1.0),   # bound 2/(k_v λ_max)
    (BodySpec("double").with_params(damping=0.4), 1.0),   # bound 2 k_v/g
    (BodySpec("quadrotor"), 4.0),                         # the sampled velocity loop
])
def test_stability_check_refuses_what_diverges(polygon, spec, gain):
    """Below the bound the check passes and the swarm converges; above it the check names the
    bound and the swarm does not settle, each flown for as many ticks as the predicted |z| needs
    to grow or shrink 10⁶-fold (the double integrators diverge; the quadrotors' tilt limit turns
    the divergence into an oscillation that never decays)."""
    omega, pos = polygon
    lam = sim.relevant_eigenvalues(omega, 2, LEADERS)
    body = make_body(stability.resolve(spec, omega, 2, LEADERS, gain), 2)
    limit, formula = stability.max_stable_dt(body, lam, gain)
    z0 = _start(pos, scale=0.1)
    for factor in (0.8, 1.2):
        dt = factor * limit
        problem = stability.stability_problem(spec, omega, 2, LEADERS, gain, dt)
        assert (problem is None) == (factor < 1), problem
        if factor > 1:
            assert formula in problem and f"{limit:.4g}" in problem and "lower dt" in problem
            with pytest.raises(sim.SimulationError, match="allow_unstable=True"):
                sim.simulate(omega, pos, z0, 10, dt, gain, LEADERS, body=spec)
        rho = float(np.max(stability.spectral_radii(body, lam, gain, dt)))
        steps = math.ceil(math.log(1e6) / abs(math.log(rho)))
        run = simulate_bodies(omega, z0, steps, dt, spec, gain, LEADERS, positions=pos)
        errors = sim.tracking_errors(run.trajectory, pos, LEADERS)
        if factor < 1:
            assert errors[-1] < 1e-3 * errors[0], (errors[0], errors[-1])
        else:
            assert np.nan_to_num(errors[steps // 2:], nan=np.inf).min() > 0.5 * errors[0]
            if spec.kind == "double":
                assert not np.isfinite(errors[-1]) or errors[-1] > 1e3 * errors[0], errors[-1]


def test_single_integrator_message_is_the_simulators(polygon):
    omega, _ = polygon
    lam_max = sim.relevant_eigenvalues(omega, 2, LEADERS)[-1]
    dt = 2.2 / lam_max
    assert stability.stability_problem(BodySpec(), omega, 2, LEADERS, 1.0, dt) == (
        f"dt = {dt:g} makes the Euler step unstable: it needs dt < 2/(g lambda_max) = "
        f"{2 / lam_max:.4g}; lower dt (or the gain)")
    assert stability.stability_problem(BodySpec(), omega, 2, LEADERS, 1.0, 1.9 / lam_max) is None


# ---- unicycles ----------------------------------------------------------------------------


def test_unicycle_moves_along_arcs_without_side_slip():
    body = make_body(BodySpec("unicycle"), 2)
    rng = np.random.default_rng(5)
    state = body.initial_state(rng.normal(size=(6, 2)), rng.uniform(-3, 3, 6))
    state[:, 3] = rng.uniform(-0.2, 0.2, 6)
    u = rng.normal(size=(6, 2))
    dt = 0.2
    new = body.step(state, u, dt, Limits()).state
    theta, v = state[:, 2], new[:, 3]
    omega = (new[:, 2] - theta) / dt
    move = new[:, :2] - state[:, :2]
    mid = theta + omega * dt / 2
    # the chord of an arc points along the mid heading, of length 2 (v/ω) sin(ω dt/2)
    assert np.allclose(move[:, 0] * -np.sin(mid) + move[:, 1] * np.cos(mid), 0, atol=1e-14)
    assert np.allclose(np.linalg.norm(move, axis=1), np.abs(2 * v / omega * np.sin(omega * dt / 2)))
    # (v, ω) are the look-ahead law's: e_θ·u and e_⊥·u/ℓ
    assert np.allclose(v, np.cos(theta) * u[:, 0] + np.sin(theta) * u[:, 1])
    assert np.allclose(omega, (-np.sin(theta) * u[:, 0] + np.cos(theta) * u[:, 1]) / 0.1)


def test_unicycle_look_ahead_point_is_a_single_integrator():
    """Unsaturated, q⁺ = q + dt u + O(dt²): halving dt quarters the gap."""
    body = make_body(BodySpec("unicycle"), 2)
    rng = np.random.default_rng(6)
    state = body.initial_state(rng.normal(size=(4, 2)), rng.uniform(-3, 3, 4))
    u = 0.1 * rng.normal(size=(4, 2))
    gaps = []
    for dt in (0.04, 0.02):
        new = body.step(state, u, dt, Limits()).state
        gaps.append(np.max(np.abs(body.position(new) - body.position(state) - dt * u)))
    assert gaps[1] < 0.3 * gaps[0] and gaps[0] < 0.1 * 0.04 * np.abs(u).max()


def test_unicycles_never_exceed_their_limits_and_converge(polygon):
    omega, pos = polygon
    limits = Limits(max_speed=0.1, max_accel=0.3, max_turn_rate=0.8)
    dt = 0.05
    headings = np.random.default_rng(7).uniform(-math.pi, math.pi, len(pos))
    run = simulate_bodies(omega, _start(pos), 5000, dt, BodySpec("unicycle", None, limits),
                          leaders=LEADERS, positions=pos, headings=headings)
    fol = _follower_rows(len(pos))
    s = run.states[:, fol]
    assert np.max(np.abs(s[:, :, 3])) <= 0.1 + 1e-15
    assert np.max(np.abs(np.diff(s[:, :, 3], axis=0))) <= 0.3 * dt * (1 + 1e-12)
    assert np.max(np.abs(np.diff(s[:, :, 2], axis=0))) <= 0.8 * dt * (1 + 1e-12)
    assert run.saturated[fol].min() > 0  # every follower hit a limit at some tick
    errors = sim.tracking_errors(run.trajectory, pos, LEADERS)
    assert errors[-1] < 1e-3 * errors[0]


def test_unicycle_flags_each_limit():
    limits = Limits(max_speed=0.2, max_accel=1.0, max_turn_rate=1.0)
    body = make_body(BodySpec("unicycle", None, limits), 2)
    state = body.initial_state(np.zeros((4, 2)))
    state[:, 3] = [0.0, 0.0, 0.0, 0.15]
    u = np.array([[0.01, 0.0],     # nothing clipped
                  [0.5, 0.0],      # forward speed
                  [0.0, 0.5],      # turn rate: 0.5 / ℓ = 5 rad/s
                  [-0.1, 0.0]])    # deceleration 0.25 / dt > 1 m/s²
    tick = body.step(state, u, 0.1, limits)
    assert tick.saturated.tolist() == [False, True, True, True]
    assert tick.state[1, 3] == pytest.approx(0.1)  # the acceleration limit: 1.0 * 0.1


def test_unicycles_track_a_maneuver_like_points(polygon):
    omega, pos = polygon
    man = preset_maneuver("rotate", pos, 40.0, 60.0)
    headings = np.random.default_rng(8).uniform(-math.pi, math.pi, len(pos))
    rep = sim.simulate(omega, pos, _start(pos), 4000, 0.05, 1.0, LEADERS, man,
                       body=BodySpec.default("unicycle"), headings=headings)
    assert rep.max_error_while_moving <= rep.lag_bound
    assert rep.final_errors.max() < 1e-3
    assert rep.body.states.shape == (4001, len(pos), 4)
    assert rep.body.state_names == ("x", "y", "heading", "speed")
    # while the formation turns by π/2 the leaders face along their motion: tangent to circles
    # along the chords between via-points π/12 apart (Maneuver.rotation): within π/24 of tangent
    k = np.searchsorted(rep.euler.times, 70.0)
    lead = list(LEADERS)
    radial = rep.euler.z[k, lead] - pos.mean(axis=0)
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    facing = np.stack([np.cos(rep.body.states[k, lead, 2]), np.sin(rep.body.states[k, lead, 2])], 1)
    assert np.max(np.abs(np.sum(facing * radial, axis=1))) <= math.sin(math.pi / 24) + 1e-9


# ---- the simulator's report -----------------------------------------------------------------


def test_report_gives_per_agent_saturation_and_final_error_in_metres(polygon):
    omega, pos = polygon
    spec = BodySpec.default("double").with_params(damping=4.0).with_limits(max_speed=0.05)
    rep = sim.simulate(omega, pos, _start(pos), 1000, 0.05, 1.0, LEADERS, body=spec)
    out = json.loads(json.dumps(rep.to_dict()))
    assert out["body"]["kind"] == "double" and out["body"]["limits"]["max_speed"] == 0.05
    assert len(out["saturated_fraction"]) == len(out["final_errors"]) == len(pos)
    final = np.linalg.norm(rep.euler.z[-1] - pos, axis=1)  # leaders hold: the target is P*
    assert np.allclose(out["final_errors"], final, rtol=1e-12)
    assert out["saturated_fraction"][0] == 0 and max(out["saturated_fraction"]) > 0
    assert np.max(np.linalg.norm(rep.body.states[:, :, 2:], axis=2)) <= 0.05 * (1 + 1e-12)


def test_convergence_time_is_when_delta_stays_below():
    from rigidswarm.model.bodies.simulate import convergence_time

    times = np.arange(7.0)
    assert convergence_time(times, [5, 3, 0.5, 2, 0.5, 0.1, 0.05], 1.0) == 4.0
    assert convergence_time(times, [0.5] * 7, 1.0) == 0.0
    assert convergence_time(times, [5, 3, 0.5, 2, 0.5, 0.1, np.nan], 1.0) == math.inf


# ---- rigidswarm simulate --body ---------------------------------------------------------------


def _cli(*args):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", "simulate", *args],
                          capture_output=True, text=True, timeout=300)


def test_cli_flies_unicycles_and_writes_what_each_agent_did(tmp_path):
    out = tmp_path / "sim.json"
    res = _cli("polygon-10", "--leaders", "0,3,7", "--body", "unicycle", "--headings", "random",
               "--max-speed", "0.5", "--steps", "3000", "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "ticks of unicycle bodies" in res.stdout and "saturated" in res.stdout
    assert "Kuruklis 1994" in res.stdout  # its look-ahead point's margin is a point's
    data = json.loads(out.read_text())
    assert data["body"]["kind"] == "unicycle" and data["body"]["limits"] == {
        "max_speed": 0.5, "max_accel": 2.0, "max_turn_rate": 2.84}  # the rest: a TurtleBot3's
    assert len(data["saturated_fraction"]) == len(data["final_errors"]) == 10
    assert max(data["final_errors"]) < 1e-3 * data["errors"][0]
    assert data["rate_fitted"] == pytest.approx(data["rate_theory_euler"], rel=0.02)
    assert data["state_names"] == ["x", "y", "heading", "speed"]


def test_cli_takes_body_parameters_and_warns_of_an_unstable_tick(tmp_path):
    out = tmp_path / "sim.json"
    res = _cli("polygon-10", "--leaders", "0,3,7", "--body", "double", "--body-param",
               "damping=3", "--dt", "0.8", "--steps", "200", "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "warning" in res.stdout and "diverges" in res.stdout
    assert "delay margin: none" in res.stdout and "double body" in res.stdout
    data = json.loads(out.read_text())
    assert data["body"]["params"] == {"damping": 3.0} and data["errors"][-1] > data["errors"][0]


@pytest.mark.parametrize(("args", "message"), [
    (["cube", "--body", "unicycle"], "a unicycle drives in the plane"),
    (["zhao-7", "--max-speed", "0"], "max_speed = 0.0 must be > 0"),
    (["zhao-7", "--max-speed", "fast"], "--max-speed fast: give a number"),
    (["zhao-7", "--body", "quadrotor", "--body-param", "mass=-1"], "mass = -1.0 must be > 0"),
    (["zhao-7", "--body", "double", "--body-param", "foo=1"], "has no parameter foo"),
    (["zhao-7", "--body", "double", "--body-param", "damping"], "write NAME=VALUE"),
    (["zhao-7", "--body", "double", "--max-turn-rate", "1"], "(it is for unicycles)"),
    (["zhao-7", "--headings", "random"], "--headings random is for unicycles"),
])
def test_cli_bad_body_input_is_one_line(args, message):
    res = _cli(*args)
    assert res.returncode == 2, res.stdout
    assert message in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
