"""wire.cells / model.sensing: the cell scheme hears every agent within the sensing radius (on
positions at and around cell walls), its keys are valid Zenoh key expressions that select exactly
one cell, and the frame counts of the schemes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from rigidswarm.model.sensing import frames_heard, resubscriptions
from rigidswarm.wire.cells import (
    MAX_CELL,
    block_around,
    cell_key,
    cell_of,
    cell_subscription,
    cells_to_hear,
    covers,
    parse_cell_key,
)
from rigidswarm.wire.keys import KeySpaceError

WALL_OFFSETS = st.sampled_from([0.0, 1e-12, -1e-12, 1e-9, -1e-9, 0.5, 0.999999999])


@st.composite
def near_walls(draw: st.DrawFn) -> tuple[np.ndarray, float, float]:
    """Points on or within an ulp-ish of cell walls (k + offset)·s, and r, s."""
    dim = draw(st.sampled_from([2, 3]))
    s = draw(st.sampled_from([0.1, 0.3, 1.0, 7.0]))
    r = s * draw(st.sampled_from([0.25, 0.5, 1.0, 1.0 - 1e-12, 1.7, 3.0]))
    n = draw(st.integers(2, 12))
    pts = [[(draw(st.integers(-4, 4)) + draw(WALL_OFFSETS)) * s for _ in range(dim)]
           for _ in range(n)]
    return np.array(pts), r, s


@settings(max_examples=400, deadline=None)
@given(near_walls(), st.integers(0, 2**32 - 1))
def test_nobody_within_the_radius_is_missed(case: tuple, seed: int) -> None:
    pts, r, s = case
    rng = np.random.default_rng(seed)
    d = rng.normal(size=pts.shape)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    others = np.vstack([pts, pts[::-1] + d * r * rng.choice([1.0, 1 - 1e-15, 0.5], (len(pts), 1))])
    for p in pts:
        heard = set(cells_to_hear(p.tolist(), r, s))
        block = set(block_around(p.tolist(), s)) if r <= s else None
        for q in others:
            if np.linalg.norm(q - p) <= r:
                assert cell_of(q.tolist(), s) in heard
                if block is not None:
                    assert cell_of(q.tolist(), s) in block


def test_an_agent_exactly_at_the_radius_across_walls_is_heard() -> None:
    # found by Hypothesis: the ball's exact bound -0.6 + (0.9 - 1e-16) rounds to
    # 0.29999999999999993, below the wall at 0.3 where the other agent sits, 0.9 - 1e-16 away
    p, q, r, s = [-0.6, 0.0], [0.3, 0.0], 0.9 - 1e-16, 0.3
    assert np.linalg.norm(np.subtract(q, p)) <= r
    assert cell_of(q, s) in set(cells_to_hear(p, r, s))


@settings(max_examples=200, deadline=None)
@given(near_walls())
def test_cells_to_hear_are_only_cells_meeting_the_ball(case: tuple) -> None:
    pts, r, s = case
    for p in pts:
        for c in cells_to_hear(p.tolist(), r, s):
            nearest = np.clip(p, np.array(c) * s, (np.array(c) + 1) * s)  # box point nearest p
            assert np.linalg.norm(nearest - p) <= r * (1 + 1e-6)
        generic = p + np.random.default_rng(len(p)).uniform(0.01, 0.02, p.size) * s
        if r <= s:  # 3^D at most (a ball touching a wall within round-off may add that cell)
            assert len(cells_to_hear(generic.tolist(), r, s)) <= 3 ** len(p)


@settings(max_examples=200, deadline=None)
@given(near_walls(), st.floats(0.01, 2.0), st.integers(0, 2**32 - 1))
def test_a_margin_keeps_the_cells_until_the_agent_moves_that_far(case: tuple, m: float,
                                                                 seed: int) -> None:
    pts, r, s = case
    rng = np.random.default_rng(seed)
    for p in pts:
        held = cells_to_hear(p.tolist(), r + m * s, s)
        step = rng.normal(size=p.size)
        q = p + step / np.linalg.norm(step) * m * s * rng.uniform(0, 1)
        assert covers(held, q.tolist(), r, s)


def test_resubscriptions_only_after_moving_the_margin() -> None:
    line = np.linspace(0, 10, 1001)[:, None, None] * np.array([[1.0, 0.0]])  # 1 agent, 10 m
    per_tick = resubscriptions(line, radius=1.0, cell_size=1.0, margin=0.25)
    assert 0 < per_tick * 1000 <= 10 / 0.25
    still = np.zeros((50, 3, 2))
    assert resubscriptions(still, 1.0, 1.0, 0.25) == 0.0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(-MAX_CELL, MAX_CELL), min_size=2, max_size=3),
       st.integers(0, 10**6))
def test_cell_keys_round_trip_and_each_subscription_selects_its_cell(cell: list,
                                                                     i: int) -> None:
    c = tuple(cell)
    key = cell_key("sw-1", c, i)
    assert parse_cell_key(key) == (c, i)
    sub = zenoh.KeyExpr(cell_subscription("sw-1", c))
    assert sub.includes(zenoh.KeyExpr(key))
    moved = (*c[:-1], c[-1] + 1 if c[-1] < MAX_CELL else c[-1] - 1)
    assert not sub.intersects(zenoh.KeyExpr(cell_key("sw-1", moved, i)))
    assert not sub.intersects(zenoh.KeyExpr(f"rs/sw-1/pos/{i}"))


def test_bad_cells_and_keys_are_refused_or_dropped() -> None:
    for bad in [lambda: cell_of((0.0, math.nan), 1.0), lambda: cell_of((0.0,), 1.0),
                lambda: cell_of((0.0, 0.0), 0.0), lambda: cell_of((1e12, 0.0), 1.0),
                lambda: cell_key("s", (0, 0), -1), lambda: cell_key("s", (0, 0), True),
                lambda: cell_key("s", (0, 0, 0, 0), 1), lambda: cell_key("s/x", (0, 0), 1),
                lambda: cell_key("s", (0, MAX_CELL + 1), 1), lambda: cells_to_hear((0, 0), -1, 1)]:
        with pytest.raises(KeySpaceError):
            bad()
    for key in ["rs/s/cell/01/2/3", "rs/s/cell/1/2", "rs/s/cell/1/2/3/4/5", "rs/s/pos/1/2/3",
                "xx/s/cell/1/2/3", "rs/s/cell/1/2/x", "rs/s/cell/-0x1/2/3",
                f"rs/s/cell/{10 * MAX_CELL}/2/3"]:
        assert parse_cell_key(key) is None


def test_frame_counts_of_the_schemes() -> None:
    pos = np.array([[0.1, 0.1], [0.9, 0.1], [1.1, 0.1], [5.5, 5.5], [5.6, 5.5]])
    nbrs = [[3], [], [], [0], []]
    everyone = frames_heard(pos, 0.5, 0.5, "everyone", nbrs)
    assert everyone.frames_mean == 4 and everyone.frames_max == 4
    cells = frames_heard(pos, 0.5, 0.5, "cells", nbrs)
    # needed: 0 {3}, 1 {2}, 2 {1}, 3 {0, 4}, 4 {3}; heard: 0 gets 1 (its cell's box is 0.4 away)
    # and 3 (pos), 1 gets 0 and 2, 2 gets 1 (0's box is 0.6 away), 3 gets 4 and 0, 4 gets 3
    assert cells.needed_mean == pytest.approx(6 / 5) and cells.frames_mean == pytest.approx(8 / 5)
    assert cells.frames_max == 2 and everyone.needed_mean == cells.needed_mean
    with pytest.raises(ValueError, match="cell_size"):
        frames_heard(pos, 0.5, 0.25, "block")
    with pytest.raises(ValueError, match="unknown"):
        frames_heard(pos, 0.5, 0.5, "gossip")


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([2, 3]), st.sampled_from([0.5, 1.0]))
def test_every_needed_frame_is_heard(seed: int, dim: int, ratio: float) -> None:
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-2, 2, (25, dim))
    r = 0.8
    for scheme, size in (("cells", r * ratio), ("block", r)):
        c = frames_heard(pos, r, size, scheme)
        assert c.frames_mean >= c.needed_mean - 1e-12
        assert c.frames_max <= 24
