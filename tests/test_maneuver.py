"""Affine maneuvers: interpolation, constructors, composition, serialisation and validation."""

import json
import math

import numpy as np
import pytest

from rigidswarm.model.formations import load_formation
from rigidswarm.model.maneuver import Maneuver, ManeuverError, ViaPoint


def _vp(t, a, b):
    return {"t": t, "A": a, "b": b}


I2 = [[1.0, 0.0], [0.0, 1.0]]


def test_piecewise_linear_interpolation_and_hold():
    a1 = np.array([[2.0, 0.5], [0.0, 1.0]])
    m = Maneuver.from_transforms([1.0, 3.0], [np.eye(2), a1], [np.zeros(2), np.array([4.0, -2])])
    a, b = m.transform(2.5)  # s = 0.75
    assert np.allclose(a, 0.25 * np.eye(2) + 0.75 * a1)
    assert np.allclose(b, [3.0, -1.5])
    for t in (-5.0, 0.999, 1.0):
        a, b = m.transform(t)
        assert np.allclose(a, np.eye(2)) and np.allclose(b, 0)
    for t in (3.0, 100.0):
        a, b = m.transform(t)
        assert np.allclose(a, a1) and np.allclose(b, [4, -2])
    da, db = m.velocity(2.0)
    assert np.allclose(da, (a1 - np.eye(2)) / 2) and np.allclose(db, [2.0, -1.0])
    assert np.allclose(m.velocity(0.5)[1], 0) and np.allclose(m.velocity(3.0)[0], 0)


def test_target_and_velocity_match_finite_difference():
    pos = load_formation("zhao-7").positions
    m = Maneuver.sequence([Maneuver.rotation(math.pi / 3, duration=2.0, centre=[1.0, 0.5]),
                           Maneuver.scaling([1.5, 0.8], duration=1.0),
                           Maneuver.shear(0.4, duration=1.0)])
    a, b = m.transform(1.3)
    assert np.allclose(m.target(pos, 1.3), pos @ a.T + b)
    h = 1e-6
    for t in (0.37, 1.3, 2.4, 3.5):
        fd = (m.target(pos, t + h) - m.target(pos, t - h)) / (2 * h)
        assert np.allclose(m.target_velocity(pos, t), fd, atol=1e-6)
    assert m.max_speed(pos) > 0
    assert Maneuver.hold(2).max_speed(pos) == 0.0


def test_hold_is_identity():
    pos = load_formation("polygon-10").positions
    m = Maneuver.hold(2)
    for t in (-1.0, 0.0, 7.0):
        assert np.array_equal(m.target(pos, t), pos)
    assert Maneuver.hold(3).dim == 3


def test_rotation_via_points_are_rotations_and_interpolant_stays_close():
    m = Maneuver.rotation(math.pi, duration=4.0, centre=[1.0, 2.0])
    assert len(m.via_points) == 13  # pi / (pi/12) pieces
    for vp in m.via_points:
        assert np.allclose(vp.A @ vp.A.T, np.eye(2))
        assert np.allclose(vp.A @ [1.0, 2.0] + vp.b, [1.0, 2.0])  # the centre is fixed
    a, b = m.transform(4.0)
    assert np.allclose(a, -np.eye(2)) and np.allclose(b, [2.0, 4.0])  # half-turn about c: 2c
    # between via-points the linear interpolant shrinks by at most 1 - cos(max_step / 2)
    for t in np.linspace(0, 4, 97):
        s = np.linalg.svd(m.transform(t)[0], compute_uv=False)
        assert math.cos(math.pi / 24) - 1e-12 <= s.min() and s.max() <= 1 + 1e-12


def test_rotation_3d_axis_angle():
    axis = np.array([1.0, 1.0, 0.0])
    m = Maneuver.rotation(math.pi / 2, axis=axis, duration=1.0)
    r, b = m.transform(1.0)
    assert np.allclose(r @ r.T, np.eye(3)) and math.isclose(np.linalg.det(r), 1.0)
    assert np.allclose(r @ axis, axis) and np.allclose(b, 0)
    x = np.array([1.0, -1.0, 0.0]) / math.sqrt(2)  # ⟂ axis: rotated onto axis × x
    assert np.allclose(r @ x, np.cross(axis / np.linalg.norm(axis), x))


def test_translation_scaling_shear():
    t = Maneuver.translation([2.0, -1.0], duration=2.0, start=1.0)
    assert np.allclose(t.transform(2.0)[1], [1.0, -0.5])
    s = Maneuver.scaling(2.0, centre=[1.0, 1.0])
    a, b = s.transform(1.0)
    assert np.allclose(a @ [1.0, 1.0] + b, [1.0, 1.0]) and np.allclose(a, 2 * np.eye(2))
    h = Maneuver.shear(0.5, axes=(0, 1))
    a, _ = h.transform(1.0)
    assert np.allclose(a, [[1.0, 0.5], [0.0, 1.0]])


def test_sequence_composes_on_the_end_state():
    tr = Maneuver.translation([1.0, 0.0], duration=1.0)
    rot = Maneuver.rotation(math.pi / 2, duration=1.0)  # about the world origin
    seq = Maneuver.sequence([tr, rot], gap=0.5)
    assert seq.t_end == pytest.approx(2.5)
    a, b = seq.transform(1.25)  # the pause: translated, not yet rotated
    assert np.allclose(a, np.eye(2)) and np.allclose(b, [1.0, 0.0])
    a, b = seq.transform(10.0)
    # rotate(translate(x)) = R x + R [1, 0]
    assert np.allclose(a, [[0.0, -1.0], [1.0, 0.0]]) and np.allclose(b, [0.0, 1.0])
    tight = tr.then(rot)
    assert tight.t_end == pytest.approx(2.0) and np.allclose(tight.transform(2.0)[1], [0.0, 1.0])
    assert np.all(np.diff(tight.times) > 0)


def test_to_dict_round_trip_through_json():
    m = Maneuver.sequence([Maneuver.rotation(0.7, duration=3.0), Maneuver.scaling(0.5)])
    data = json.loads(json.dumps(m.to_dict()))
    assert set(data) == {"via_points"}
    back = Maneuver.from_dict(data)
    for t in np.linspace(-1, 5, 25):
        for x, y in zip(m.transform(t), back.transform(t), strict=True):
            assert np.array_equal(x, y)
    collapse = Maneuver.from_dict({"via_points": [_vp(0, I2, [0, 0]), _vp(1, [[1, 0], [0, 0]],
                                                                         [0, 0])],
                                   "allow_collapse": True})
    assert Maneuver.from_dict(collapse.to_dict()).allow_collapse


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"points": []}, "via_points"),
        ({"via_points": []}, "non-empty"),
        ({"via_points": [{"t": 0, "A": I2}]}, "keys 't', 'A', 'b'"),
        ({"via_points": [_vp(0, [[1, 0, 0], [0, 1, 0]], [0, 0])]}, "square"),
        ({"via_points": [_vp(0, [[1, float("nan")], [0, 1]], [0, 0])]}, "NaN"),
        ({"via_points": [_vp(0, I2, [0, 0, 0])]}, "length D = 2"),
        ({"via_points": [_vp(0, I2, [0, "x"])]}, "b must"),
        ({"via_points": [_vp("now", I2, [0, 0])]}, "t must be a number"),
        ({"via_points": [_vp(1, I2, [0, 0]), _vp(1, I2, [1, 0])]}, "strictly increase"),
        ({"via_points": [_vp(2, I2, [0, 0]), _vp(1, I2, [1, 0])]}, "strictly increase"),
        ({"via_points": [_vp(0, [[1, 0], [2, 0]], [0, 0])]}, "singular"),
        ({"via_points": [_vp(0, I2, [0, 0]), _vp(1, [[-1, 0], [0, -1]], [0, 0])]},
         "becomes singular at t = 0.5"),
        ({"via_points": [_vp(0, I2, [0, 0]), _vp(1, [[1, 0], [0, 1], [0, 0]], [0, 0])]}, "square"),
        ({"via_points": [_vp(0, I2, [0, 0]), _vp(1, np.eye(3).tolist(), [0, 0, 0])]},
         "same dimension"),
        ({"via_points": [_vp(0, I2, [0, 0])], "allow_collapse": "yes"}, "true or false"),
    ],
)
def test_validation_errors_name_the_problem(data, message):
    with pytest.raises(ManeuverError, match=message):
        Maneuver.from_dict(data)


def test_singularity_is_judged_scale_free_without_overflow():
    """|det A|/‖A‖^D for A = 1e200·I once overflowed (OverflowError); it is scale-free."""
    big = 1e200 * np.eye(2)
    m = Maneuver.from_dict({"via_points": [_vp(0, big.tolist(), [0, 0]),
                                           _vp(1, (2 * big).tolist(), [0, 0])]})
    assert np.allclose(m.transform(1.0)[0], 2 * big)
    with pytest.raises(ManeuverError, match="singular"):
        Maneuver.from_dict({"via_points": [_vp(0, (1e200 * np.array([[1, 1], [1, 1]])).tolist(),
                                                [0, 0])]})
    with pytest.raises(ManeuverError, match=r"becomes singular at t = 0\.5"):
        Maneuver.from_dict({"via_points": [_vp(0, big.tolist(), [0, 0]),
                                           _vp(1, (-big).tolist(), [0, 0])]})


def test_collapse_allowed_on_request_and_constructor_errors():
    m = Maneuver.from_dict({"via_points": [_vp(0, I2, [0, 0]), _vp(1, [[-1, 0], [0, -1]], [0, 0])],
                            "allow_collapse": True})
    assert np.allclose(m.transform(0.5)[0], 0)
    with pytest.raises(ManeuverError, match="positive"):
        Maneuver.scaling(0.0)
    with pytest.raises(ManeuverError, match="duration"):
        Maneuver.translation([1, 0], duration=0)
    with pytest.raises(ManeuverError, match="axis"):
        Maneuver.rotation(1.0, axis=[0, 0, 0])
    with pytest.raises(ManeuverError, match="centre"):
        Maneuver.rotation(1.0, centre=[0, 0, 0])
    with pytest.raises(ManeuverError, match="shear axes"):
        Maneuver.shear(1.0, axes=(1, 1))
    with pytest.raises(ManeuverError, match="positions must be an"):
        Maneuver.hold(3).target(np.zeros((4, 2)), 0.0)
    with pytest.raises(ManeuverError, match="jump"):
        Maneuver.hold(2).then(Maneuver.from_transforms([0.0], [2 * np.eye(2)], [np.zeros(2)]))
    with pytest.raises(ManeuverError, match="ViaPoint"):
        Maneuver(({"t": 0},))
    assert Maneuver((ViaPoint(0.0, I2, [1, 2]),)).dim == 2  # lists are accepted and converted
