"""What the safety filter senses: every agent within the sensing radius, heard on spatial cells.

Agent i publishes each position frame also on its cell's key (`wire.cells.cell_key`) and
subscribes to the cells meeting B(z_i, r + m), m = `MARGIN` r, re-subscribing only when they
stop covering B(z_i, r) (`wire.cells.covers`, after moving about m). Cells have side s = r, so an
agent holds at most 3^D subscriptions and hears the agents within r whether or not they are
stress neighbours, not the whole swarm (docs/safety.md, the frames per agent per tick).
Leaders publish on their cells but sense nothing: they are placed on the maneuver.

Each sensed agent keeps its latest frame (by the sender's time ``t``); one older than
``stale_after`` s by receipt time is forgotten (a killed agent drops out). Velocities: the
frame's ``vel`` (a double integrator's), else the difference of its last two positions over
their times. Until a frame comes on its cells, or for ``stale_after`` s, an agent cannot see
(`sees`), and its filter holds it still (`model.safety.hold_command`). Frames that do not decode are dropped
and counted (``drops``); a cell frame is not a link, so link faults do not apply to it (the
filter models a range sensor).
"""

from __future__ import annotations

import math
import time

import numpy as np
import zenoh

from rigidswarm.agent.drops import DropCounts
from rigidswarm.model.control import State
from rigidswarm.wire import cells
from rigidswarm.wire.codec import WireError
from rigidswarm.wire.messages import Position

RING = 256  # cell frames kept per subscription between two polls
MARGIN = 0.25  # subscribe to B(z, r (1 + MARGIN)): re-subscribe after moving about r/4


class Sensed:
    """One sensed agent: its latest position and velocity, the sender's time, the receipt."""

    __slots__ = ("position", "rx", "t", "velocity")

    def __init__(self, m: Position, rx: float) -> None:
        self.position, self.t, self.rx = m.position, m.t, rx
        self.velocity = m.velocity

    def update(self, m: Position, rx: float) -> None:
        if m.t <= self.t:
            return
        if m.velocity is None:  # a finite difference of the sender's own times
            dt = m.t - self.t
            self.velocity = tuple((a - b) / dt for a, b in zip(m.position, self.position,
                                                                 strict=True))
        else:
            self.velocity = m.velocity
        self.position, self.t, self.rx = m.position, m.t, rx


class Sensing:
    """Agent ``own``'s cell subscriptions on ``session`` and what it heard on them."""

    def __init__(self, session: zenoh.Session, swarm: str, own: int, radius: float,
                 stale_after: float, drops: DropCounts) -> None:
        self.session, self.swarm, self.own = session, swarm, own
        self.radius, self.stale_after, self.drops = radius, stale_after, drops
        self.cell_size = radius
        self.subs: dict[cells.Cell, zenoh.Subscriber] = {}
        self.agents: dict[int, Sensed] = {}
        self.received = 0  # cell frames taken (the measured cost: per tick, docs/safety.md)
        self.resubscriptions = 0
        self.since: float | None = None  # monotonic time of the first subscriptions

    def sees(self, now: float) -> bool:
        """Whether the cells carry what is near: a frame has come on them (the subscriptions
        reached the publishers), or they have been held for ``stale_after`` s (the bound by
        which a sensed agent is forgotten: every agent near that publishes has been heard).
        An agent just subscribed hears nobody, whoever is near."""
        return self.since is not None and (self.received > 0 or
                                           now - self.since >= self.stale_after)

    def follow(self, z: State) -> None:
        """Hold the cells around ``z`` (module docstring)."""
        if self.subs and cells.covers(self.subs, z, self.radius, self.cell_size):
            return
        want = set(cells.cells_to_hear(z, self.radius * (1 + MARGIN), self.cell_size))
        for c in [c for c in self.subs if c not in want]:
            self.subs.pop(c).undeclare()
        for c in want - set(self.subs):
            self.subs[c] = self.session.declare_subscriber(
                cells.cell_subscription(self.swarm, c), zenoh.handlers.RingChannel(RING))
        self.resubscriptions += 1
        if self.since is None:
            self.since = time.monotonic()

    def poll(self, n: int, dim: int, now: float) -> None:
        """Drain the cell subscriptions; forget agents not heard for ``stale_after`` s."""
        for sub in self.subs.values():
            while (s := sub.try_recv()) is not None:
                try:
                    m = Position.decode(s.payload.to_bytes(), n, dim)
                except WireError as exc:
                    self.drops[exc.reason] += 1
                    continue
                if m.id == self.own:
                    continue
                self.received += 1
                if (known := self.agents.get(m.id)) is None:
                    self.agents[m.id] = Sensed(m, now)
                else:
                    known.update(m, now)
        for j in [j for j, a in self.agents.items() if now - a.rx > self.stale_after]:
            del self.agents[j]

    def nearby(self, z: State, leaders: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray,
                                                                  np.ndarray]:
        """(positions (K, D), velocities (K, D), cooperative (K,)) of the agents within the
        radius of ``z``; leaders do not filter (they are placed on the maneuver)."""
        p = np.asarray(z, dtype=float)
        ids = [j for j, a in self.agents.items()
               if math.dist(a.position, z) <= self.radius]
        pos = np.array([self.agents[j].position for j in ids], dtype=float).reshape(-1, p.size)
        vel = np.array([self.agents[j].velocity or (0.0,) * p.size for j in ids],
                       dtype=float).reshape(-1, p.size)
        return pos, vel, np.array([j not in leaders for j in ids], dtype=bool)
