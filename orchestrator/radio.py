"""Radio range before a run: which designed links a maneuver stretches beyond ``comm_range``.

Under the leaders' maneuver the target is A(t) P + b(t), so link (i, j) has length
‖A(t) (p_i − p_j)‖ (b cancels). A link the maneuver takes beyond ``[run].comm_range`` will be
dropped by the agents' radio filter (`agent.faults`) and die; the orchestrator warns before the
run so that the re-designs that follow are expected. Pure: numpy in, numbers out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rigidswarm.model.maneuver import Maneuver
from rigidswarm.wire.edges import Edge

SAMPLES = 400  # maneuver times checked (the via-points plus a uniform grid)


@dataclass(frozen=True)
class StretchedLink:
    link: Edge
    t: float  # first sampled time at which it is longer than the range
    longest: float  # its longest length during the maneuver


def stretched_links(positions: np.ndarray, edges: Sequence[Edge], maneuver: Maneuver,
                    comm_range: float) -> list[StretchedLink]:
    """The links of ``edges`` that the target A(t) P + b(t) takes beyond ``comm_range``.

    Examples
    --------
    >>> p = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    >>> grow = Maneuver.scaling(2.0, duration=10.0)
    >>> [(s.link, round(s.longest, 3)) for s in stretched_links(p, [(0, 1), (1, 2)], grow, 2.5)]
    [((1, 2), 2.828)]
    """
    pos = np.asarray(positions, dtype=float)
    times = np.union1d(maneuver.times, np.linspace(maneuver.t_start, maneuver.t_end, SAMPLES))
    diffs = np.array([pos[i] - pos[j] for i, j in edges]).reshape(len(edges), pos.shape[1])
    lengths = np.array([np.linalg.norm(diffs @ maneuver.transform(t)[0].T, axis=1)
                        for t in times])  # (times, links)
    out = []
    for k, link in enumerate(edges):
        beyond = np.flatnonzero(lengths[:, k] > comm_range)
        if beyond.size:
            out.append(StretchedLink(tuple(link), float(times[beyond[0]]),
                                     float(lengths[:, k].max())))
    return sorted(out, key=lambda s: s.t)


def range_warning(positions: np.ndarray, edges: Sequence[Edge], maneuver: Maneuver,
                  comm_range: float) -> str | None:
    """One line for the run's log, or None when every designed link stays within range."""
    bad = stretched_links(positions, edges, maneuver, comm_range)
    if not bad:
        return None
    named = ", ".join(f"{s.link[0]}-{s.link[1]} (t = {s.t:g} s, up to {s.longest:.3g})"
                      for s in bad[:6])
    return (f"the maneuver stretches {len(bad)} designed link(s) beyond comm_range = "
            f"{comm_range:g}: {named}{', …' if len(bad) > 6 else ''}; they will break and the "
            "designer will re-design within range")
