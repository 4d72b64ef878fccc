import json

import numpy as np
import pytest

from rigidswarm.model.formations import Formation, FormationError, load_formation, reference_names


def test_reference_formations_ship_with_the_package():
    assert {"polygon-10", "xiao-6", "zhao-7"} <= set(reference_names())
    f = load_formation("xiao-6")
    assert (f.n, f.dim, f.leaders) == (6, 2, (0, 1, 2))
    assert f.leaders_span()


@pytest.mark.parametrize(
    ("spec", "n", "dim"),
    [
        ("polygon:10:2", 10, 2),
        ("random:8:3:seed=4", 8, 3),
        ("grid:3x4", 12, 2),
        ("cube", 9, 3),
        ("prism:4", 8, 3),
        ("octahedron", 6, 3),
        ("polygon-10", 10, 2),
    ],
)
def test_builtins(spec, n, dim):
    f = load_formation(spec)
    assert (f.n, f.dim) == (n, dim)
    assert np.linalg.matrix_rank(f.augmented) == dim + 1


def test_polygon_matches_the_reference_file():
    a = load_formation("polygon:10:2").positions
    b = load_formation("polygon-10").positions
    assert np.allclose(a, b, atol=1e-9)


def test_random_is_seeded():
    assert np.array_equal(
        load_formation("random:6:2:seed=1").positions, load_formation("random:6:2:seed=1").positions
    )
    assert not np.array_equal(
        load_formation("random:6:2:seed=1").positions, load_formation("random:6:2:seed=2").positions
    )


def test_file_round_trip(tmp_path):
    f = load_formation("zhao-7")
    path = tmp_path / "z.json"
    path.write_text(json.dumps(f.to_dict()))
    g = load_formation(path)
    assert np.array_equal(f.positions, g.positions) and f.leaders == g.leaders


def _write(tmp_path, text):
    p = tmp_path / "f.json"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ('{"positions": [[0, 0], [1, 0], [0, 1]]}', "at least D+2 = 4"),
        ('{"positions": [[0, 0], [1, 0], [0, 1], [1]]}', "ragged"),
        ('{"positions": [[0, 0], [1, "a"], [0, 1], [1, 1]]}', "non-numeric"),
        ('{"positions": [[0, 0], [1, NaN], [0, 1], [1, 1]]}', "not finite"),
        ('{"positions": [[0, 0], [1, Infinity], [0, 1], [1, 1]]}', "not finite"),
        ('{"positions": [[0, 0], [1, 0], [0, 1], [1, 0]]}', "same point"),
        ('{"positions": [[0, 0], [1, 1], [2, 2], [3, 3], [4, 4]]}', "collinear"),
        ('{"positions": [[0,0,0],[1,0,0],[0,1,0],[1,1,0],[2,3,0]]}', "coplanar"),
        (
            '{"positions": [[0,0,0,0],[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1],[1,1,1,1]]}',
            "dimension 4 is not supported",
        ),
        ('{"positions": [[0, 0], [1, 0], [0, 1], [1, 1]], "dimension": 3}', "make them agree"),
        ('{"positions": [[0, 0], [1, 0], [0, 1], [1, 1]], "leaders": [0, 7]}', "out of range"),
        ('{"positions": [[0, 0], [1, 0], [0, 1], [1, 1]], "leaders": [0, 0]}', "repeated"),
        ('{"positions": [[0, 0], [1, 0], [0, 1], [1, 1]], "leaders": [0, 1, 2, 3]}', "follower"),
        ('{"points": [[0, 0]]}', "missing 'positions'"),
        ("[1, 2, 3]", "expected a JSON object"),
        ('{"positions": [[0, 0], [1, 0],\n  [0, 1] [1, 1]]}', "line 2, column"),
    ],
)
def test_bad_files_name_the_problem(tmp_path, text, fragment):
    with pytest.raises(FormationError, match=None) as info:
        load_formation(_write(tmp_path, text))
    assert fragment in str(info.value)


@pytest.mark.parametrize(
    ("spec", "fragment"),
    [
        ("nonsense", "unknown formation"),
        ("polygon:3", "at least 4"),
        ("polygon:x", "not a valid"),
        ("random:5:4", "not supported"),
        ("missing.json", "cannot read"),
    ],
)
def test_bad_specs(spec, fragment):
    with pytest.raises(FormationError) as info:
        load_formation(spec)
    assert fragment in str(info.value)


def test_formation_is_immutable():
    f = load_formation("polygon:5")
    with pytest.raises(ValueError):
        f.positions[0, 0] = 3.0
    with pytest.raises(AttributeError):
        f.name = "x"  # type: ignore[misc]


def test_leaders_that_do_not_span():
    f = Formation("sq", np.array([[0, 0], [1, 0], [2, 0.0], [0, 1], [1, 1]]), leaders=(0, 1, 2))
    assert not f.leaders_span()
