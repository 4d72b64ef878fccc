"""The safety filter in an agent (``--min-distance``): its AFC command through
`model.safety.safety_filter` against every agent it senses (`agent.sensing`), before the body's
step.

γ (the barrier gain) is 1/(2 dt): half the largest the discrete guarantee allows (γ dt ≤ 1,
`model.safety.barrier_step_problem`), leaving room for a sensed frame one tick old. The sensing
radius r defaults to `DEFAULT_RADIUS` d_s (with the default d_s, 2.5 times the formation's
smallest distance), or for a body with a speed limit to `model.safety.min_sensing_radius` over
two ticks (a tick and a frame's latency), if larger. An agent without a speed limit (a point)
takes `model.safety.certified_speed` of r over two ticks: no agent it does not sense can reach
it within them (as `benchmarks/safety.py`'s *cells* variant). The filter keeps
(1 + `LATENCY_MARGIN`) d_s: the positions it senses are up to a tick old. Until its sensing
sees (`agent.sensing.Sensing.sees`), the agent holds still (`model.safety.hold_command`): an
agent that has just subscribed has heard nobody, and flew blind into a neighbour at its start.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from rigidswarm.agent.sensing import Sensing
from rigidswarm.model.safety import (
    AgentState,
    Nearby,
    SafetyLimits,
    certified_speed,
    hold_command,
    min_sensing_radius,
    safety_filter,
)

if TYPE_CHECKING:
    import zenoh

    from rigidswarm.agent.drops import DropCounts
    from rigidswarm.model.bodies import BodySpec

DEFAULT_RADIUS = 5.0  # sensing radius in units of d_s, without a speed limit to size it
LATENCY_MARGIN = 0.02  # the filter's distance is (1 + this) d_s (module docstring)


def guard_limits(min_distance: float, spec: BodySpec | None, dt: float,
                 radius: float | None) -> SafetyLimits:
    """The filter's `SafetyLimits` for a point agent (``spec`` None) or a body at tick ``dt``
    (module docstring), keeping ``min_distance`` d_s, with sensing radius ``radius`` (None:
    the default).

    >>> lim = guard_limits(0.2, None, 0.5, None)
    >>> lim.barrier_gain, round(lim.min_distance, 9), lim.sensing_radius, lim.max_speed
    (1.0, 0.204, 1.0, 0.398)
    """
    safety = {"barrier_gain": 0.5 / dt, "dt": dt}
    d = min_distance * (1.0 + LATENCY_MARGIN)
    if spec is None:
        base = SafetyLimits(min_distance=d, **safety)
    else:
        base = SafetyLimits.for_body(spec, d, **safety)
    if radius is None:
        radius = DEFAULT_RADIUS * min_distance
        needed = min_sensing_radius(base, dt, latency=dt)
        if math.isfinite(needed):
            radius = max(radius, needed)
    if math.isinf(base.max_speed):
        base = replace(base, max_speed=certified_speed(base, radius, dt, latency=dt))
    return replace(base, sensing_radius=radius)


class Guard:
    """Agent ``own``'s filter: sensing on ``session`` and the counts of the report."""

    def __init__(self, session: zenoh.Session, swarm: str, own: int, min_distance: float,
                 spec: BodySpec | None, radius: float | None, stale_after: float,
                 drops: DropCounts) -> None:
        self.min_distance, self.spec, self.radius = min_distance, spec, radius
        self.limits: SafetyLimits | None = None
        self.sensing: Sensing | None = None
        self.session, self.swarm, self.own = session, swarm, own
        self.stale_after, self.drops = stale_after, drops
        self.ticks = 0  # commands filtered
        self.changed = 0  # of them, held back by a sensed agent (a barrier row), not a limit
        self.closest = math.inf  # the nearest sensed agent over the run
        self.held = 0  # commands held still: its sensing could not see yet

    def epoch(self, dt: float) -> None:
        """The limits of tick ``dt``; the sensing radius is fixed by the first epoch."""
        self.limits = guard_limits(self.min_distance, self.spec, dt, self.radius)
        if self.sensing is None:
            self.sensing = Sensing(self.session, self.swarm, self.own,
                                   self.limits.sensing_radius, self.stale_after, self.drops)

    def filter(self, command: np.ndarray, position: Sequence[float],
               velocity: Sequence[float] | None, heading: float | None,
               leaders: tuple[int, ...]) -> np.ndarray:
        """The filtered ``command`` of an agent at ``position`` (a unicycle's look-ahead point)."""
        p = np.asarray(position, dtype=float)
        v = None if velocity is None else np.asarray(velocity, dtype=float)
        if not self.sensing.sees(time.monotonic()):
            self.held += 1
            return hold_command(self.limits, v, p.size)
        pos, vel, coop = self.sensing.nearby(position, leaders)
        res = safety_filter(command, AgentState(p, v, heading), Nearby(pos, vel, coop),
                            self.limits)
        self.ticks += 1
        self.changed += bool(res.active) or res.escaping or not res.feasible
        self.closest = min(self.closest, res.closest)
        return res.command
