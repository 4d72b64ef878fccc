"""Awkward formations through the cluster design and the radio-range design (a new user's sweep,
docs/scale.md "New-user sweep"): agents on a few lines, a non-generic grid, a ring within a
range. Real fast-P1 and γ_max solves, every design checked by `check_stress`; N ≤ 150."""

import re

import numpy as np
import pytest

from rigidswarm import design
from rigidswarm.designer.cluster import design_multicluster, hierarchical_cover
from rigidswarm.designer.problem import DesignError
from rigidswarm.designer.range import range_up
from rigidswarm.designer.range_cover import range_verdict
from rigidswarm.model.formations import affine_rank, as_formation
from rigidswarm.model.stress import check_stress


def lines(n_lines: int, per_line: int, seed: int = 0) -> np.ndarray:
    """``per_line`` agents on each of ``n_lines`` random lines of the plane (many collinear
    triples: the tiles of one line do not span R²)."""
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(n_lines):
        start, direction = rng.uniform(-1, 1, 2), rng.normal(size=2)
        rows.append(start + np.outer(rng.uniform(-1, 1, per_line), direction / np.linalg.norm(direction)))
    return np.vstack(rows)


def grid(k: int) -> np.ndarray:
    x, y = np.meshgrid(np.arange(k), np.arange(k))
    return np.c_[x.ravel(), y.ravel()].astype(float)


def ring(n: int) -> np.ndarray:
    t = 2 * np.pi * np.arange(n) / n
    return np.c_[np.cos(t), np.sin(t)]


def test_agents_on_a_few_lines_get_a_valid_cluster_design():
    # before: "cluster 3 (20 agents) does not affinely span R^2; use larger clusters" although
    # the formation spans (and the CLI has no tile size to raise)
    positions = lines(5, 40)
    cover = hierarchical_cover(positions)
    assert all(affine_rank(positions[list(c.members)]) == 3 for c in cover)
    d = design(positions, method="cluster")
    verdict = check_stress(d.omega, positions, list(d.edges))
    assert verdict.valid, verdict.explain()
    assert d.metrics.rank == len(positions) - 3
    assert d.metrics.convergence_ratio > 1e-5


def test_lines_at_another_scale_and_offset_give_the_same_rate():
    # collinear agents make P1's optimum non-unique, so the links may differ (356-358 of ~357
    # measured at 1e3 x and + 5e3), the cover and the rate may not
    positions = lines(5, 40)
    a = design_multicluster(as_formation(positions), workers=1)
    b = design_multicluster(as_formation(1e3 * positions + 5e3), workers=1)
    assert a.extra["clusters"] and [c["members"] for c in a.extra["clusters"]] == \
        [c["members"] for c in b.extra["clusters"]]
    assert b.check().valid
    assert abs(a.metrics.convergence_ratio / b.metrics.convergence_ratio - 1) < 1e-3
    assert abs(a.n_edges - b.n_edges) <= 0.05 * a.n_edges


def test_the_range_a_refusal_names_is_no_shorter_than_the_one_needed():
    # a 10 x 10 unit grid needs its diagonals (sqrt 2) before every corner is held; the floor
    # was printed as 1.414, which is refused when typed back
    positions = grid(10)
    verdict = range_verdict([positions], range(len(positions)), 1.2)
    assert not verdict.ok
    named = float(re.search(r"at least ([0-9.e+-]+) \(connected", verdict.explain()).group(1))
    assert named >= np.sqrt(2)
    assert range_verdict([positions], range(len(positions)), named).ok
    assert float(range_up(verdict.floor)) >= verdict.floor


@pytest.mark.parametrize("length", [np.sqrt(2), 7.0, 0.0418879, 12345.67, 9.99996])
def test_range_up_rounds_up_to_four_digits(length):
    shown = float(range_up(length))
    assert length <= shown <= length * (1 + 1.1e-3)


def test_a_grid_within_range_two_is_valid_and_within_range():
    # non-generic: within sqrt 2 no stress exists (a fold along any grid line keeps every link),
    # the links of length 2 cross the folds
    positions = grid(10)
    with pytest.raises(DesignError, match="raise the range"):
        design(positions, method="cluster", max_range=1.5)
    d = design(positions, method="cluster", max_range=2.0)
    verdict = check_stress(d.omega, positions, list(d.edges))
    assert verdict.valid, verdict.explain()
    assert max(d.extra["link_lengths"]) <= 2.0 + 1e-12


def test_a_ring_within_a_short_range_says_which_range_to_try():
    # γ_max of all links within R is 5.4e-5, but the balls (arcs) hold the ring's bending modes
    # at 2.5e-8 of λ_max: below the rank tolerance. The error used to suggest
    # design_multicluster's overlap, which the range cover does not use
    positions = ring(150)
    try:
        d = design(positions, method="cluster", max_range=0.2)
    except DesignError as exc:
        assert "raise the range (e.g. to 0.25)" in str(exc)
        assert "method p1" in str(exc)
    else:  # a better cover: then it must be valid
        assert check_stress(d.omega, positions, list(d.edges)).valid


def test_a_range_ball_on_one_line_is_named_not_blamed_on_the_formation():
    # before: FormationError "formation 'positions[cluster]': the points are collinear ...; move
    # at least one agent off that line" for a formation that spans: one ball within R was a line
    with pytest.raises(DesignError) as info:
        design(lines(5, 40), method="cluster", max_range=0.2431)
    text = str(info.value)
    assert "do not affinely span R^2" in text and "raise the range (e.g. to 0.3039" in text
    assert "positions[cluster]" not in text


def test_a_slab_at_the_rank_tolerance_is_called_degenerate():
    # 1e-9 thick: the top cluster's representatives did not span R^3 and the error said "use
    # larger clusters" (no such option on the command line); the top cluster now takes agents
    # off their plane, and what fails is named: a formation close to coplanar
    positions = np.random.default_rng(0).uniform(0, 1, (200, 3)) * [1, 1, 1e-9]
    try:
        d = design(positions, method="cluster")
    except DesignError as exc:
        assert "coplanar" in str(exc) and "larger clusters" not in str(exc)
    else:
        assert check_stress(d.omega, positions, list(d.edges)).valid
