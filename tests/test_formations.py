import json
from pathlib import Path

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
        ('{"positions": [[0,0,0],[1,0,1],[0,1,1],[1,1,2],[2,3,5]]}', "coplanar"),  # z = x + y
        # a 2-D formation with its constant z left in: named, with the fix (it said "coplanar")
        ('{"positions": [[0,0,5],[1,0,5],[0,1,5],[1,1,5],[2,3,5]]}',
         "every agent has z = 5, so this is a 2-D formation; drop the z coordinate (write [x, y]"),
        ('{"positions": [[7,0,0],[7,1,0],[7,0,1],[7,1,1],[7,2,3]]}', "drop the x coordinate"),
        (
            '{"positions": [[0,0,0,0],[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1],[1,1,1,1]]}',
            "dimension 4 is not supported",
        ),
        ('{"positions": [[0, 0], [1, 0], [0, 1], [1, 1]], "dimension": 3}', "make them agree"),
        ('{"positions": [[0, 0], [1, 0], [0, 1], [1, 1]], "leaders": [0, 7]}', "out of range"),
        ('{"positions": [[0, 0], [1, 0], [0, 1], [1, 1]], "leaders": [0, 0]}', "repeated"),
        ('{"positions": [[0, 0], [1, 0], [0, 1], [1, 1]], "leaders": [0, 1, 2, 3]}', "follower"),
        ('{"points": [[0, 0]]}', "missing 'positions'"),
        ("[1, 2, 3]", "not a list of coordinates"),
        ('"xiao-6"', "expected an object with 'positions' or a list"),
        ("", "the file is empty"),
        ('{"positions": [[0, 0], [1, 0],\n  [0, 1] [1, 1]]}', "line 2, column"),
    ],
)
def test_bad_files_name_the_problem(tmp_path, text, fragment):
    with pytest.raises(FormationError, match=None) as info:
        load_formation(_write(tmp_path, text))
    assert fragment in str(info.value)


FIVE = [[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 1.6]]


@pytest.mark.parametrize(("name", "text"), [
    ("h.csv", "x,y\n" + "".join(f"{x},{y}\n" for x, y in FIVE)),
    ("nh.csv", "# my swarm\n" + "".join(f"{x}, {y}  # agent\n" for x, y in FIVE)),
    ("ids.csv", "id;y;x\n" + "".join(f"{k};{y};{x}\n" for k, (x, y) in enumerate(FIVE))),
    ("sp.txt", "\n".join(f"{x} {y}" for x, y in FIVE)),
    ("tab.tsv", "X\tY\n" + "".join(f"{x}\t{y}\n" for x, y in FIVE)),
    ("list.json", json.dumps(FIVE)),
    ("f.toml", f"positions = {FIVE}\n"),
])
def test_formation_files_a_user_would_write(tmp_path, name, text):
    """CSV (with or without a header, any column order under x/y names), blank-separated text,
    a bare JSON list and TOML give the same formation."""
    (tmp_path / name).write_text(text)
    f = load_formation(tmp_path / name)
    np.testing.assert_array_equal(f.positions, np.array(FIVE, dtype=float))
    assert f.leaders == () and f.name == Path(name).stem


def test_three_d_table_and_toml_leaders(tmp_path):
    cube = load_formation("cube")
    (tmp_path / "c.xyz").write_text("x y z\n" + "\n".join(" ".join(map(str, p)) for p in
                                                              cube.positions.tolist()))
    np.testing.assert_array_equal(load_formation(tmp_path / "c.xyz").positions, cube.positions)
    (tmp_path / "t.toml").write_text(f"positions = {FIVE}\nleaders = [0, 1, 2]\n")
    assert load_formation(tmp_path / "t.toml").leaders == (0, 1, 2)


@pytest.mark.parametrize(("name", "text", "fragments"), [
    ("a.csv", "x,y\n0,0\n1,zero\n", ["a.csv, line 3", "'zero' is not a number"]),
    ("b.csv", "id,x,y\n0,0,0\n1,1\n2,1,1\n3,0,1\n", ["b.csv, line 3", "header of 3"]),
    ("c.csv", "0,0\n1,0\n1\n0,1\n1,1\n", ["ragged"]),
    ("d.csv", "x,y\n0,0\n1,0\n0,1\n", ["at least D+2 = 4"]),
    ("e.csv", "x,y\n0,0\n1,nan\n0,1\n1,1\n", ["position 1 is not finite"]),
    ("f.csv", "  \n# nothing\nx, y\n", ["f.csv: no agent lines"]),
    ("g.toml", "positions = [[0, 0]\n", ["invalid TOML", "positions = [[x, y], ...]"]),
    ("h.json", "0,0\n1,0\n", ["invalid JSON", "*.csv"]),
])
def test_bad_table_files_name_the_line_and_the_fix(tmp_path, name, text, fragments):
    (tmp_path / name).write_text(text)
    with pytest.raises(FormationError) as info:
        load_formation(tmp_path / name)
    for fragment in fragments:
        assert fragment in str(info.value), str(info.value)


@pytest.mark.parametrize(
    ("spec", "fragment"),
    [
        ("nonsense", "unknown formation"),
        ("XIAO-6", "did you mean 'xiao-6'?"),
        ("octohedron", "did you mean 'octahedron'?"),
        ("polygon", "did you mean 'polygon:N'?"),
        ("polygon:3", "at least 4"),
        ("polygon:x", "not a valid"),
        ("random:5:4", "not supported"),
        ("missing.json", "cannot read"),
        ("missing.csv", "cannot read"),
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


@pytest.mark.parametrize("dim", [2, 3])
def test_coincident_pair_matches_brute_force_and_scales(dim):
    from rigidswarm.model.formations import coincident_pair, validate_positions

    rng = np.random.default_rng(dim)
    for trial in range(20):
        pts = rng.integers(0, 6, size=(12, dim)).astype(float)  # many exact repeats, on a grid
        pts[: trial % 3] += 0.3  # and some sets without any
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(12) * 9
        pair = coincident_pair(pts, 1e-9)
        assert (pair is None) == (d.min() > 1e-9)
        if pair is not None:
            assert pair[0] < pair[1] and d[pair] <= 1e-9
    # 60 000 agents: an N x N distance matrix would need 58 GB in 2-D
    big = rng.standard_normal((60_000, dim))
    assert coincident_pair(big, 1e-9) is None
    big[54_321] = big[17]
    assert coincident_pair(big, 1e-9) == (17, 54_321)
    with pytest.raises(FormationError, match="agents 17 and 54321 are at the same point"):
        validate_positions(big)


def test_leaders_written_as_a_list_elsewhere_are_read():
    from rigidswarm.model.formations import parse_leaders

    assert parse_leaders("0 1 2") == parse_leaders("[0, 1, 2]") == parse_leaders("0,1,2,") == (0, 1, 2)
    for text in ("", " ", "[]", "0;1"):
        with pytest.raises(FormationError, match="or 'none'"):
            parse_leaders(text)


def test_a_bad_leader_list_in_a_file_is_named_and_can_be_replaced(tmp_path):
    path = tmp_path / "f.json"
    path.write_text(json.dumps({"positions": FIVE, "leaders": [0, 9]}))
    with pytest.raises(FormationError, match=r"formation 'f': its 'leaders': leader 9 is out of"):
        load_formation(path)
    assert load_formation(path, leaders=[0, 1, 2]).leaders == (0, 1, 2)


@pytest.mark.parametrize("offset", [1e5, 1e9])
def test_an_offset_changes_neither_spanning_nor_leaders(offset):
    """UTM-like coordinates: a 2 m formation 1e5-1e9 m from the origin is not collinear and its
    leaders span, as at the origin."""
    base = np.random.default_rng(0).uniform(-1.0, 1.0, (8, 2))
    f = Formation("far", base + offset, leaders=(0, 1, 2))
    assert f.leaders_span() and f.leaders_problem() is None
    assert not Formation("far", base + offset, leaders=(0, 1)).leaders_span()
    line = np.c_[np.linspace(0.0, 1.0, 6), np.zeros(6)] + offset
    with pytest.raises(FormationError, match="collinear"):
        Formation("line", line)


def test_coincidence_is_relative_to_the_formation_not_to_the_unit():
    """A formation 2e-9 wide (metres for a nanometre swarm) is a formation; two agents 1e-12 of
    its width apart are still one point."""
    base = np.random.default_rng(0).uniform(-1.0, 1.0, (8, 2))
    assert Formation("nano", base * 1e-9).n == 8
    with pytest.raises(FormationError, match=r"agents 0 and 8 are \S+ apart, within 1e-9 of the formation"):
        Formation("pair", np.vstack([base, base[:1] + 1e-12]) * 1e-9)


@pytest.mark.parametrize("thickness", [1e-8, 2e-9])
def test_a_formation_that_passes_validation_spans_for_every_rank_test(thickness):
    """Nearly collinear/coplanar but accepted: `affine_rank` (leaders, clusters) agrees, so a
    cluster of all agents is not 'not spanning' after the formation was accepted."""
    from rigidswarm.model.formations import affine_rank

    rng = np.random.default_rng(1)
    for pos in (np.c_[np.linspace(0.0, 1.0, 8), thickness * rng.standard_normal(8)],
                np.c_[rng.uniform(-1.0, 1.0, (9, 2)), thickness * rng.standard_normal(9)]):
        f = Formation("thin", pos)
        assert affine_rank(f.positions) == f.dim + 1
