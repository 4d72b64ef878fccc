"""Reference simulator on real P1 designs (polygon-10, zhao-7): exact solution against
scipy's expm, the Euler scheme against a per-agent loop of the control law, convergence to
the affine target, tracking-error bounds and fitted rates against theory."""

import math

import numpy as np
import pytest
import scipy.linalg

from rigidswarm.designer.p1 import design_sparse_stress
from rigidswarm.model.control import control_input, euler_step
from rigidswarm.model.formations import load_formation
from rigidswarm.model.maneuver import Maneuver
from rigidswarm.model.simulator import (
    SimulationError,
    Trajectory,
    fit_convergence_rate,
    follower_steady_state,
    max_stable_dt,
    simulate_discrete,
    simulate_exact,
    theoretical_rate,
    tracking_error,
    tracking_errors,
    tracking_lag_bound,
)

# polygon-10 has no leaders of its own; (0, 3, 7) spread round the polygon pin it well.
POLYGON_LEADERS = (0, 3, 7)


@pytest.fixture(scope="module")
def polygon():
    return design_sparse_stress(load_formation("polygon-10"))


@pytest.fixture(scope="module")
def zhao():
    return design_sparse_stress(load_formation("zhao-7"))  # its own leaders: 0, 1, 2


def _start(positions, seed=0, scale=1.0):
    return positions + scale * np.random.default_rng(seed).normal(size=positions.shape)


@pytest.mark.parametrize("gain", [1.0, 2.5])
def test_exact_leaderless_matches_scipy_expm(polygon, gain):
    om = polygon.omega
    z0 = _start(polygon.formation.positions)
    times = np.array([0.0, 0.3, 2.0, 11.0])
    traj = simulate_exact(om, z0, times, gain=gain)
    assert traj.integrator == "exact" and traj.z.shape == (4, 10, 2)
    for t, z in zip(times, traj.z, strict=True):
        assert np.max(np.abs(z - scipy.linalg.expm(-gain * t * om) @ z0)) < 1e-9


def test_exact_leader_follower_matches_scipy_expm(zhao):
    om = zhao.omega
    lead = list(zhao.formation.leaders)
    fol = [i for i in range(7) if i not in lead]
    z0 = _start(zhao.formation.positions, seed=1)
    # d/dt [z_f; 1] = [[-g Ω_ff, -g Ω_fl z_l], [0, 0]] [z_f; 1], one column per coordinate
    g = 1.7
    for d in range(2):
        m = np.zeros((len(fol) + 1, len(fol) + 1))
        m[:-1, :-1] = -g * om[np.ix_(fol, fol)]
        m[:-1, -1] = -g * om[np.ix_(fol, lead)] @ z0[lead, d]
        for t in (0.5, 4.0, 40.0):
            want = scipy.linalg.expm(t * m) @ np.append(z0[fol, d], 1.0)
            got = simulate_exact(om, z0, [t], gain=g, leaders=lead).z[0]
            assert np.max(np.abs(got[fol, d] - want[:-1])) < 1e-9
            assert np.array_equal(got[lead], z0[lead])


def test_euler_converges_to_exact_at_first_order(polygon):
    om = polygon.omega
    z0 = _start(polygon.formation.positions, seed=2)
    t_end = 4.0
    exact = simulate_exact(om, z0, [t_end]).z[0]
    errs = []
    for dt in (4e-3, 2e-3, 1e-3):
        traj = simulate_discrete(om, z0, round(t_end / dt), dt, record_every=1000)
        assert traj.times[-1] == pytest.approx(t_end)
        errs.append(np.max(np.abs(traj.final - exact)))
    assert errs[-1] < 1e-3
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    assert all(1.8 < r < 2.2 for r in ratios), ratios  # forward Euler: error ∝ dt


def _per_agent_run(design, z0, steps, dt, gain, leaders, maneuver):
    """The Simulator rule written out agent by agent with the control law itself."""
    n = design.formation.n
    neighbours = {i: [] for i in range(n)}
    for (i, j), w in zip(design.edges, design.weights, strict=True):
        neighbours[i].append((j, w))
        neighbours[j].append((i, w))
    pos = design.formation.positions
    z = z0.copy()
    z[list(leaders)] = maneuver.target(pos, 0.0)[list(leaders)]
    out = [z.copy()]
    for k in range(steps):
        nxt = z.copy()
        for i in range(n):
            if i in leaders:
                continue
            js = [j for j, _ in neighbours[i]]
            ws = np.array([w for _, w in neighbours[i]])
            nxt[i] = euler_step(z[i], control_input(z[i], z[js], ws, gain), dt)
        nxt[list(leaders)] = maneuver.target(pos, (k + 1) * dt)[list(leaders)]
        z = nxt
        out.append(z.copy())
    return np.array(out)


@pytest.mark.parametrize("with_leaders", [False, True])
def test_discrete_equals_per_agent_control_law(zhao, with_leaders):
    lead = zhao.formation.leaders if with_leaders else ()
    man = Maneuver.rotation(0.8, duration=1.0, centre=[0.5, 0.0]) if with_leaders else None
    z0 = _start(zhao.formation.positions, seed=3)
    steps, dt, gain = 150, 0.02, 1.3
    ref = _per_agent_run(zhao, z0, steps, dt, gain, lead, man or Maneuver.hold(2))
    traj = simulate_discrete(zhao.omega, z0, steps, dt, gain, lead, man,
                             zhao.formation.positions)
    assert traj.z.shape == ref.shape
    assert np.max(np.abs(traj.z - ref)) < 1e-12
    assert np.allclose(traj.times, dt * np.arange(steps + 1))


def test_leaderless_converges_to_an_affine_image_not_to_p(polygon):
    om, pos = polygon.omega, polygon.formation.positions
    z0 = _start(pos, seed=4, scale=2.0)
    traj = simulate_discrete(om, z0, 1200, 0.1, gain=1.0, record_every=100)
    errs = tracking_errors(traj, pos)
    assert errs[0] > 1.0
    assert errs[-1] < 1e-9 * errs[0]
    final = traj.final
    assert np.linalg.norm(final - pos) > 1.0  # not P itself ...
    # ... but an affine image of it: fit [P 1] M = z by least squares, residual = δ
    pbar_t = np.hstack([pos, np.ones((10, 1))])
    fit, *_ = np.linalg.lstsq(pbar_t, final, rcond=None)
    assert np.linalg.norm(pbar_t @ fit - final) == pytest.approx(errs[-1], rel=1e-6, abs=1e-14)
    assert tracking_error(final, pos) == pytest.approx(errs[-1], rel=1e-12, abs=1e-300)
    # the affine image is invariant: δ of any affine image of P is 0
    a = np.array([[1.3, -0.4], [0.2, 0.7]])
    assert tracking_error(pos @ a.T + [3.0, -1.0], pos) < 1e-12


def test_leader_follower_steady_state_is_the_affine_target(zhao):
    om, pos, lead = zhao.omega, zhao.formation.positions, list(zhao.formation.leaders)
    a, b = np.array([[0.6, -1.1], [0.9, 0.8]]), np.array([2.0, -3.0])
    target = pos @ a.T + b
    fol = [i for i in range(7) if i not in lead]
    assert np.allclose(follower_steady_state(om, lead, target[lead]), target[fol], atol=1e-9)
    with pytest.raises(SimulationError, match="affinely span"):
        follower_steady_state(om, [1, 3, 5], target[[1, 3, 5]])  # λ_min(Ω_ff) = 0 on zhao-7


def test_moving_maneuver_tracked_within_lag_bound_then_converges(polygon):
    om, pos = polygon.omega, polygon.formation.positions
    lead, gain, dt = POLYGON_LEADERS, 2.0, 0.05
    man = Maneuver.sequence([
        Maneuver.rotation(math.pi / 2, duration=40.0, centre=[0.0, 0.0]),
        Maneuver.scaling(1.5, duration=20.0),
        Maneuver.translation([3.0, 1.0], duration=20.0),
    ])
    steps = round((man.t_end + 120.0) / dt)  # the maneuver, then 120 s held
    z0 = _start(pos, seed=5, scale=0.5)
    traj = simulate_discrete(om, z0, steps, dt, gain, lead, man, pos).with_errors(pos, lead, man)
    errs = traj.errors
    bound = tracking_lag_bound(om, lead, man.max_speed(pos), gain, dt=dt)
    rho_rate = theoretical_rate(om, 2, gain, lead, dt=dt)
    # ‖e(k)‖ ≤ ρ^k ‖e(0)‖ + lag bound, at every step
    assert np.all(errs <= np.exp(-rho_rate * traj.times) * errs[0] + bound + 1e-12)
    moving = (traj.times > 20.0) & (traj.times < man.t_end)
    assert 0.05 * bound < errs[moving].max() <= bound  # the bound is not vacuous
    # once the leaders stop, the followers converge to A p* + b at the leader-follower rate
    assert errs[-1] < 1e-6
    a, b = man.transform(man.t_end)
    assert np.allclose(traj.final, pos @ a.T + b, atol=1e-6)
    held = traj.times > man.t_end + 10.0
    fit = fit_convergence_rate(traj.times[held], errs[held])
    assert fit.rate == pytest.approx(rho_rate, rel=0.03)


def test_fitted_rate_matches_theory_leaderless(polygon):
    om, pos = polygon.omega, polygon.formation.positions
    z0 = _start(pos, seed=6)
    for dt in (0.05, 1.2):  # 1.2: close to the stability limit 2/λ_max = 2
        traj = simulate_discrete(om, z0, round(60 / dt), dt).with_errors(pos)
        fit = fit_convergence_rate(traj.times, traj.errors)
        want = theoretical_rate(om, 2, dt=dt)
        assert fit.rate == pytest.approx(want, rel=0.03), (dt, fit, want)
    exact = simulate_exact(om, z0, np.linspace(0, 60, 601)).with_errors(pos)
    fit = fit_convergence_rate(exact.times, exact.errors)
    assert fit.rate == pytest.approx(theoretical_rate(om, 2), rel=0.03)
    assert theoretical_rate(om, 2) == pytest.approx(polygon.metrics.lambda_d2)


def test_rates_and_stability_limit(zhao, polygon):
    om, lead = zhao.omega, zhao.formation.leaders
    cont = theoretical_rate(om, 2, 1.0, lead)
    assert cont == pytest.approx(zhao.metrics.follower_lambda_min)
    # small dt: the discrete rate tends to the continuous one
    assert theoretical_rate(om, 2, 1.0, lead, dt=1e-4) == pytest.approx(cont, rel=1e-3)
    limit = max_stable_dt(polygon.omega, 2)
    assert limit == pytest.approx(2.0)  # λ_max = 1 after normalisation
    assert theoretical_rate(polygon.omega, 2, dt=1.01 * limit) < 0
    z0 = _start(polygon.formation.positions, seed=7)
    unstable = simulate_discrete(polygon.omega, z0, 400, 1.05 * limit)
    errs = tracking_errors(unstable, polygon.formation.positions)
    assert errs[-1] > 10 * errs[0]  # the simulator reproduces the divergence, it does not hide it


def test_fit_ignores_the_round_off_floor(polygon):
    om, pos = polygon.omega, polygon.formation.positions
    traj = simulate_exact(om, _start(pos, seed=8), np.linspace(0, 150, 1501)).with_errors(pos)
    assert traj.errors[-1] < 1e-12  # deep in the floor
    fit = fit_convergence_rate(traj.times, traj.errors)
    assert fit.rate == pytest.approx(theoretical_rate(om, 2), rel=0.03)
    assert fit.t_end < 120.0
    with pytest.raises(SimulationError, match="simulate longer"):
        fit_convergence_rate(traj.times[:2], traj.errors[:2])


def test_input_errors(polygon):
    om, pos = polygon.omega, polygon.formation.positions
    with pytest.raises(SimulationError, match="square"):
        simulate_discrete(om[:3], pos, 1, 0.1)
    with pytest.raises(SimulationError, match="rows"):
        simulate_discrete(om, pos[:4], 1, 0.1)
    with pytest.raises(SimulationError, match="dt"):
        simulate_discrete(om, pos, 1, 0.0)
    with pytest.raises(SimulationError, match="leaders"):
        simulate_discrete(om, pos, 1, 0.1, leaders=(0, 0, 1))
    with pytest.raises(SimulationError, match="positions"):
        simulate_discrete(om, pos, 1, 0.1, leaders=(0, 3, 7), maneuver=Maneuver.hold(2))
    with pytest.raises(SimulationError, match="pass leaders"):
        simulate_discrete(om, pos, 1, 0.1, maneuver=Maneuver.hold(2), positions=pos)
    with pytest.raises(SimulationError, match="symmetric"):
        simulate_exact(om + np.triu(np.ones_like(om)), pos, [1.0])
    traj = simulate_discrete(om, pos, 5, 0.1)
    assert isinstance(traj, Trajectory) and traj.to_dict()["integrator"] == "euler"


def test_exact_with_moving_leaders_matches_euler_and_lag(polygon):
    om, pos = polygon.omega, polygon.formation.positions
    lead, gain = POLYGON_LEADERS, 1.5
    man = Maneuver.sequence([Maneuver.rotation(1.0, duration=6.0, centre=[0.3, 0.0]),
                             Maneuver.translation([40.0, -20.0], duration=80.0)])
    z0 = _start(pos, seed=9, scale=0.3)
    t_end = 5.3  # inside the rotation, after several via-points
    exact = simulate_exact(om, z0, [0.0, t_end], gain, lead, man, pos)
    assert np.array_equal(exact.z[0][list(lead)], man.target(pos, 0.0)[list(lead)])
    errs = []
    for dt in (4e-3, 2e-3):
        euler = simulate_discrete(om, z0, round(t_end / dt), dt, gain, lead, man, pos,
                                  record_every=10_000)
        errs.append(np.max(np.abs(euler.final - exact.final)))
    assert errs[1] < 1e-2 and 1.8 < errs[0] / errs[1] < 2.2  # first order in dt
    # late in the constant-velocity translation: e -> -(g Ω_ff)^-1 W exactly
    t_late = 80.0
    z = simulate_exact(om, z0, [t_late], gain, lead, man, pos).final
    fol = [i for i in range(10) if i not in lead]
    w = man.target_velocity(pos, t_late)[fol]
    lag = -np.linalg.solve(gain * om[np.ix_(fol, fol)], w)
    assert np.allclose(z[fol] - man.target(pos, t_late)[fol], lag, atol=1e-6)
    assert np.linalg.norm(lag) > 0.1  # a real lag, not zero
    with pytest.raises(SimulationError, match="t0"):
        simulate_exact(om, z0, [-1.0])


def test_tracking_error_far_from_the_origin(polygon):
    """δ of a formation 1e9 from the origin (its states alike) is δ at the origin: the offset
    neither makes P look degenerate nor adds round-off beyond that of the coordinates."""
    pos = polygon.formation.positions
    z = _start(pos, seed=1)
    assert tracking_error(z + 1e9, pos + 1e9) == pytest.approx(tracking_error(z, pos), rel=1e-6)
