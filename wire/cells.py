"""Spatial cells in the key space: hear the agents within a sensing radius, not everyone.

A safety filter needs the positions of all agents within its sensing radius r, not only of its
stress neighbours; subscribing to every agent (``rs/<swarm>/pos/*``) costs N − 1 frames per agent
per tick, N² for the swarm. Instead, space is cut into cubes of side s (``cell_size``), cell
c = ⌊p / s⌋ (component-wise), and every agent also publishes its position frame on its cell:

| key                                   | from → to                                   |
|---------------------------------------|---------------------------------------------|
| ``rs/<swarm>/cell/<cx>/<cy>/<i>``     | agent i in cell (cx, cy) → the agents whose |
| ``rs/<swarm>/cell/<cx>/<cy>/<cz>/<i>``| sensing ball meets that cell (2-D / 3-D)    |

An agent at p subscribes to ``rs/<swarm>/cell/<c>/*`` for every cell c whose box meets the ball
B(p, r) (`cells_to_hear`): any agent j with ‖p_j − p‖ ≤ r lies in its own cell's box, which then
meets the ball, so nobody within r is missed, whatever s is. With s ≥ r these are at most 3^D
cells (2^D when p is far from the cell's walls); smaller s hugs the ball closer (fewer frames
from outside r) at the price of more subscriptions. The set changes when the ball crosses a
cell wall: an agent subscribes with a margin, to the cells meeting B(p, r + m), and re-subscribes
only when that set no longer covers B(p, r) (`covers`), i.e. after moving about m.

Cell coordinates are signed decimal integers (``-3``), at most MAX_CELL in size; the agent id is
the last chunk, as in ``pos/<i>``, so `wire.keys.last_id` reads it. Pure: no zenoh, no numpy.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Iterable, Sequence

from rigidswarm.wire.keys import PREFIX, KeySpaceError, last_id, swarm_prefix

CELL = "cell"
MAX_CELL = 10**9  # |cell coordinate| bound: keeps keys short and float → int exact
_COORD_RE = re.compile(r"^-?(0|[1-9][0-9]{0,9})$")
EDGE_TOL = 1e-9  # relative slack on a box's distance to the ball: floor(x/s)·s rounds

Cell = tuple[int, ...]


def _cell_size(cell_size: float) -> float:
    s = float(cell_size)
    if not (s > 0 and math.isfinite(s)):
        raise KeySpaceError(f"cell_size = {cell_size!r} must be a positive finite distance")
    return s


def _point(position: Sequence[float]) -> tuple[float, ...]:
    p = tuple(float(x) for x in position)
    if len(p) not in (2, 3) or not all(math.isfinite(x) for x in p):
        raise KeySpaceError(f"position {tuple(position)!r} must be 2 or 3 finite coordinates")
    return p


def _coord(c: int) -> str:
    if isinstance(c, bool) or not isinstance(c, int) or abs(c) > MAX_CELL:
        raise KeySpaceError(f"cell coordinate {c!r} is invalid: use an integer of size at most "
                            f"{MAX_CELL} (a larger cell_size, or positions nearer the origin)")
    return str(c)


def cell_of(position: Sequence[float], cell_size: float) -> Cell:
    """The cell ⌊p / s⌋ of a position.

    >>> cell_of((0.5, -0.5), 1.0), cell_of((2.0, 0.0, 9.99), 2.0)
    ((0, -1), (1, 0, 4))
    """
    s = _cell_size(cell_size)
    cell = tuple(math.floor(x / s) for x in _point(position))
    for c in cell:
        _coord(c)
    return cell


def _box_distance2(cell: Cell, p: tuple[float, ...], s: float) -> float:
    d2 = 0.0
    for c, x in zip(cell, p, strict=True):
        lo, hi = c * s, (c + 1) * s
        gap = lo - x if x < lo else (x - hi if x > hi else 0.0)
        d2 += gap * gap
    return d2


def cells_to_hear(position: Sequence[float], radius: float, cell_size: float) -> tuple[Cell, ...]:
    """The cells whose box meets the closed ball B(p, r), sorted: the cells to subscribe to.

    >>> cells_to_hear((0.5, 0.5), 0.4, 1.0)    # well inside its cell
    ((0, 0),)
    >>> len(cells_to_hear((0.1, 0.1), 1.0, 1.0)), len(cells_to_hear((0.1, 0.1, 0.1), 1.0, 1.0))
    (8, 20)
    """
    s, p = _cell_size(cell_size), _point(position)
    r = float(radius)
    if not (r >= 0 and math.isfinite(r)):
        raise KeySpaceError(f"radius = {radius!r} must be a finite distance >= 0")
    tolerant = r * (1 + EDGE_TOL) + EDGE_TOL * s
    # the candidates with the same tolerance as the test below: from p = -0.6, r = 0.9 - 1e-16
    # the exact bound was 0.29999999999999993, and the cell of q = 0.3 was not a candidate
    ranges = [range(math.floor((x - tolerant) / s), math.floor((x + tolerant) / s) + 1) for x in p]
    out = tuple(c for c in itertools.product(*ranges) if _box_distance2(c, p, s) <= tolerant ** 2)
    for c in out:
        for k in c:
            _coord(k)
    return out


def block_around(position: Sequence[float], cell_size: float) -> tuple[Cell, ...]:
    """The 3^D cells around the agent's own (complete for radii up to cell_size): the simple
    scheme, re-subscribed whenever the agent changes cell."""
    own = cell_of(position, cell_size)
    return tuple(tuple(c + d for c, d in zip(own, off, strict=True))
                 for off in itertools.product((-1, 0, 1), repeat=len(own)))


def covers(cells: Iterable[Cell], position: Sequence[float], radius: float,
           cell_size: float) -> bool:
    """Whether the subscribed ``cells`` include every cell meeting B(p, r) (else re-subscribe).

    >>> held = cells_to_hear((0.5, 0.5), 0.45, 1.0)       # subscribed with a margin of 0.05
    >>> covers(held, (0.52, 0.5), 0.4, 1.0), covers(held, (0.7, 0.5), 0.4, 1.0)
    (True, False)
    """
    held = set(cells)
    return all(c in held for c in cells_to_hear(position, radius, cell_size))


def _cell_path(cell: Cell) -> str:
    if len(cell) not in (2, 3):
        raise KeySpaceError(f"cell {cell!r} must have 2 or 3 coordinates")
    return "/".join(_coord(c) for c in cell)


def cell_key(swarm: str, cell: Cell, i: int) -> str:
    """``rs/<swarm>/cell/<cx>/<cy>[/<cz>]/<i>``: where agent i in ``cell`` publishes.

    >>> cell_key("s", (3, -1), 7)
    'rs/s/cell/3/-1/7'
    """
    if isinstance(i, bool) or not isinstance(i, int) or i < 0:
        raise KeySpaceError(f"agent id {i!r} is invalid: use an integer >= 0")
    return f"{swarm_prefix(swarm)}/{CELL}/{_cell_path(cell)}/{i}"


def cell_subscription(swarm: str, cell: Cell) -> str:
    """``rs/<swarm>/cell/<cx>/<cy>[/<cz>]/*``: every agent in ``cell``."""
    return f"{swarm_prefix(swarm)}/{CELL}/{_cell_path(cell)}/*"


def parse_cell_key(key: str) -> tuple[Cell, int] | None:
    """(cell, agent id) of a cell key, or None for anything else (a frame to drop and count).

    >>> parse_cell_key("rs/s/cell/3/-1/7"), parse_cell_key("rs/s/cell/3/x/7")
    (((3, -1), 7), None)
    """
    parts = str(key).split("/")
    if len(parts) not in (6, 7) or parts[0] != PREFIX or parts[2] != CELL:
        return None
    i = last_id(key)
    coords = parts[3:-1]
    if i is None or not all(_COORD_RE.match(c) for c in coords):
        return None
    cell = tuple(int(c) for c in coords)
    if any(abs(c) > MAX_CELL for c in cell):
        return None
    return cell, i
