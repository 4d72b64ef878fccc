"""The one edge (communication link) type of rigidswarm and its normal form.

A link between agents i and j is undirected: it is written ``(min(i, j), max(i, j))`` everywhere,
in messages, stress matrices, fault schedules and recordings. This module is the lowest layer's
(it imports nothing), so every other layer can name the same type.
"""

from __future__ import annotations

Edge = tuple[int, int]


def normalise_edge(i: int, j: int) -> Edge:
    """The undirected link {i, j} as the pair (min(i, j), max(i, j)).

    >>> normalise_edge(5, 3)
    (3, 5)
    """
    i, j = int(i), int(j)
    return (i, j) if i <= j else (j, i)
