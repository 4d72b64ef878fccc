"""A notebook user's inputs to the public API: raw positions in any array-like form, numpy
leaders, bad keywords, malformed stress matrices and states (each a clear error or verdict)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

import rigidswarm
from rigidswarm.designer.p1 import design_sparse_stress
from rigidswarm.model import simulator

XIAO = rigidswarm.load_formation("xiao-6")
P = XIAO.positions


@pytest.fixture(scope="module")
def xiao_design() -> rigidswarm.StressDesign:
    return design_sparse_stress(XIAO)


@pytest.mark.parametrize("positions", [
    P.copy(), P.tolist(), tuple(map(tuple, P.tolist())), (P * 2).astype(int),
    P.astype(np.float32), np.asfortranarray(P), np.repeat(P, 2, axis=1)[:, ::2],
], ids=["ndarray", "list", "tuple", "int", "float32", "fortran", "strided"])
def test_raw_positions_design_like_the_formation(positions, xiao_design) -> None:
    d = design_sparse_stress(positions)
    assert d.check().valid and d.n_edges == xiao_design.n_edges
    assert rigidswarm.design(positions).n_edges == xiao_design.n_edges


@pytest.mark.parametrize("leaders", [[0, 1, 2], (0, 1, 2), np.array([0, 1, 2]),
                                     [np.int64(0), np.int64(1), np.int64(2)]])
def test_leaders_in_any_integer_form(leaders) -> None:
    assert rigidswarm.Formation("x", P, leaders).leaders == (0, 1, 2)
    assert rigidswarm.load_formation("xiao-6", leaders=leaders).leaders == (0, 1, 2)


@pytest.mark.parametrize(("kw", "match"), [
    ({"candidates": [(0, 7)]}, "candidate link \\(0, 7\\) must join two of the agents 0..5"),
    ({"candidates": [(0, 0)]}, "candidate link \\(0, 0\\) must join"),
    ({"candidates": "x"}, "candidate link 'x' is not a pair"),
    ({"candidates": [(0, 1), (1, 0)]}, "candidate link \\(0, 1\\) is listed twice"),
    ({"keep_edges": [(0, 9)]}, "kept link \\(0, 9\\) must join"),
    ({"candidates": [(0, 1), (0, 2)], "keep_edges": [(1, 2)]}, "kept link \\(1, 2\\) is not among"),
    ({"progress": 3}, "progress = 3 must be a function of one line, e.g. print"),
    ({"gamma": "auto"}, r"gamma = 'auto' is chosen .* by rigidswarm.design\(formation, gamma='auto'\)"),
])
def test_bad_links_name_the_link(kw, match) -> None:
    with pytest.raises(rigidswarm.DesignError, match=match):
        design_sparse_stress(XIAO, **kw)


def _only_builtin_json_types(value) -> bool:
    if isinstance(value, dict):
        return all(type(k) is str and _only_builtin_json_types(v) for k, v in value.items())
    if isinstance(value, list):
        return all(_only_builtin_json_types(v) for v in value)
    return type(value) in (int, float, str, bool, type(None))  # np.float64 is a float subclass


def test_design_is_frozen_round_trips_exactly_and_prints_short(xiao_design) -> None:
    d = xiao_design
    with pytest.raises(ValueError, match="read-only"):
        d.weights[0] = 5.0
    data = d.to_dict()
    assert _only_builtin_json_types(data)
    back = rigidswarm.StressDesign.from_dict(json.loads(json.dumps(data)))
    assert back.edges == d.edges and np.array_equal(back.weights, d.weights)
    assert np.array_equal(back.omega, d.omega) and back.to_dict() == data
    assert back.metrics == d.metrics and len({back.metrics, d.metrics, d.check(), back.check()}) == 2
    assert "\n" not in repr(d) and len(repr(d)) < 200 and "n_edges=13" in repr(d)
    assert "eigenvalues" not in repr(d.metrics) and len(repr(d.check())) < 800
    assert len(repr(rigidswarm.load_formation("random:500:2"))) < 100


def _perturbed(omega: np.ndarray, how: str) -> np.ndarray:
    lam, vec = np.linalg.eigh(omega)
    top = np.outer(vec[:, -1], vec[:, -1])
    return {"non-PSD": omega - 1.5 * top,  # λ_max 1 → -0.5, same null space
            "low rank": omega - lam[-1] * top,  # drops one positive eigenvalue
            "null space": omega + 0.1 * np.eye(len(omega)),
            "asymmetric": omega + 0.01 * np.triu(np.ones_like(omega), 1)}[how]


@pytest.mark.parametrize(("how", "reason"), [
    ("non-PSD", r"not PSD: smallest eigenvalue -6\.\d{3}e-01·λ_max < 0"),  # -0.5 / λ_2nd
    ("low rank", r"rank 2 ≠ N−D−1 = 3"),
    ("null space", r"null residual .* = \d\.\d\de-0\d > 1e-08"),
    ("asymmetric", r"not symmetric \(max \|Ω−Ωᵀ\| = 1\.0\de-02·λ_max\)"),
])
def test_check_names_the_failing_property_with_its_number(xiao_design, how, reason) -> None:
    verdict = rigidswarm.check_stress(_perturbed(xiao_design.omega, how), P)
    assert not verdict.valid and any(re.search(reason, r) for r in verdict.reasons), verdict.reasons


def test_check_on_nan_shapes_leaders_and_edges(xiao_design) -> None:
    om = xiao_design.omega
    assert rigidswarm.check_stress(om.tolist(), P.tolist(), leaders=np.array([0, 1, 2])).valid
    nan = om.copy()
    nan[0, 2] = np.nan
    assert rigidswarm.check_stress(nan, P).reasons == (
        "contains NaN or inf: 1 non-finite entries, the first Ω[0, 2] = nan",)
    for omega, pos, kw, match in [(om[:5, :5], P, {}, r"stress matrix is \(5, 5\), expected \(6, 6\)"),
                                  (om, P.ravel(), {}, r"positions are \(12,\), expected an \(N, D\)"),
                                  (om, P, {"leaders": [0, 9]}, "leader 9 is out of range"),
                                  (om, P, {"edges": [(0, 6)]}, r"edge 0 is \(0, 6\)")]:
        with pytest.raises(ValueError, match=match):
            rigidswarm.check_stress(omega, pos, **kw)
    outside = rigidswarm.check_stress(om, P, edges=list(xiao_design.edges[1:]))
    assert not outside.valid and "uses 1 link(s) outside the given edges" in outside.reasons[0]


def _hand_euler(edges, weights, z0, steps, dt, gain=1.0, leaders=(), target=None):
    """u_i = −g Σ_j ω_ij (z_i − z_j) summed link by link, z ← z + dt u; leaders on target(t)."""
    z = np.array(z0, dtype=float)
    out = []
    for k in range(steps + 1):
        if leaders:
            z[list(leaders)] = target(k * dt)[list(leaders)]
        out.append(z.copy())
        u = np.zeros_like(z)
        for (i, j), w in zip(edges, weights, strict=True):
            u[i] -= gain * w * (z[i] - z[j])
            u[j] -= gain * w * (z[j] - z[i])
        z = z + dt * u
    return np.array(out)


def test_simulate_is_the_hand_rolled_euler_law(xiao_design) -> None:
    d = xiao_design
    z0 = P + 0.3 * np.random.default_rng(0).standard_normal(P.shape)
    free = rigidswarm.simulate(d.omega, P, z0, steps=60, dt=0.4, gain=1.5)
    assert np.abs(free.euler.z - _hand_euler(d.edges, d.weights, z0, 60, 0.4, 1.5)).max() < 1e-12
    man = rigidswarm.Maneuver.translation([1.0, 0.5], duration=4.0, start=1.0)
    led = rigidswarm.simulate(d.omega, P, z0, 60, 0.4, leaders=np.array([0, 1, 2]), maneuver=man)
    hand = _hand_euler(d.edges, d.weights, z0, 60, 0.4, leaders=(0, 1, 2),
                       target=lambda t: man.target(P, t))
    assert np.abs(led.euler.z - hand).max() < 1e-12
    long = rigidswarm.simulate(d.omega, P, z0, steps=400, dt=0.1)
    assert long.fit is not None and abs(long.fit.rate / long.rate_theory_euler - 1) < 1e-3
    assert 0 < simulator.tracking_error(long.euler.final, P) < 1e-10
    assert "\n" not in repr(long) and len(repr(long)) < 300 and "states=401" in repr(long)


@pytest.mark.parametrize(("kw", "match"), [
    ({"dt": 2.5}, r"dt = 2.5 makes the Euler step unstable: it needs dt < 2/\(g lambda_max\) = 2"),
    ({"dt": 1.5, "gain": 2.0}, "dt = 1.5 makes the Euler step unstable"),
    ({"dt": "0.1"}, "dt = '0.1' must be a positive step"),
    ({"gain": -1.0}, "gain = -1.0 must be a positive number"),
    ({"positions": P.ravel()}, r"positions must be an \(N, D\) array with N = 6 rows"),
    ({"z0": np.full(P.shape, np.nan)}, "z0 contains NaN"),
    ({"z0": P[:5]}, r"z0 must be an \(N, D\) array with N = 6 rows .* got shape \(5, 2\)"),
])
def test_simulate_bad_inputs_are_one_clear_error(xiao_design, kw, match) -> None:
    args = {"positions": P, "z0": P + 0.1, "steps": 10, "dt": 0.1} | kw
    with pytest.raises(simulator.SimulationError, match=match):
        rigidswarm.simulate(xiao_design.omega, **args)
    unstable = rigidswarm.simulate(xiao_design.omega, P, P + 0.1, 40, 2.5, allow_unstable=True)
    assert unstable.errors[-1] > 1e3 * unstable.errors[0]  # shown, not hidden, when asked for


def test_control_input_and_tracking_error_take_numpy_forms() -> None:
    with pytest.raises(ValueError, match=r"z_neighbours is \(2, 3\) but 2 weights and a 2-D z_i"):
        rigidswarm.control_input(np.zeros(2), np.ones((2, 3)), np.ones(2))
    assert rigidswarm.control_input([1.0, 0.0], [[0, 0], [2, 2]], [1.0, -0.5]).tolist() == [-1.5, -1.0]
    assert simulator.tracking_error(P, P, leaders=np.array([0, 1, 2])) == 0.0


@pytest.mark.parametrize("edge", [(0, 5), (0, -1), (1, 1)])
def test_stress_matrix_refuses_a_link_that_is_not_two_agents(edge) -> None:
    with pytest.raises(ValueError, match=rf"edge 1 is \({edge[0]}, {edge[1]}\): edges join two"):
        rigidswarm.stress_matrix(3, [(0, 1), edge], [1.0, 1.0])  # (0, -1) wrapped to (0, 2)


def test_design_names_a_misspelt_keyword_and_the_one_meant() -> None:
    with pytest.raises(rigidswarm.DesignError, match="has no parameter 'gama'; did you mean 'gamma'"):
        rigidswarm.design(XIAO, gama=0.2)
    with pytest.raises(rigidswarm.DesignError, match="no parameter 'max_rnage'; did you mean 'max_range'"):
        rigidswarm.design(XIAO, max_rnage=2.0)
