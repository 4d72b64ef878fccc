"""What an agent sends: its position frames and link health (`Outbox`), when an async agent
sends a frame with ``--event-threshold`` (`EventTrigger`), and its queries for the weights when
it finds itself behind the swarm (`WeightsQuery`)."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Sequence
from typing import Any

import zenoh

from rigidswarm.model.control import State, first_order_hold
from rigidswarm.wire import cells, keys
from rigidswarm.wire.inputs import StepInputs
from rigidswarm.wire.messages import Health, LinkHealth, PositionEncoder, encode_position
from rigidswarm.wire.ordering import new_incarnation

REQUERY_S = 1.0  # an agent behind the swarm's epoch asks for the weights at most this often
RELATIVE = 1.0  # σ of `EventTrigger`: a moving agent's frame held at most about σ ticks


def formation_extent(positions: Sequence[Sequence[float]]) -> float:
    """max_i ‖p_i − p̄‖, the extent of the target P (`model.formations.formation_extent`, in
    pure Python: a point agent does not load numpy).

    >>> formation_extent([(0.0, 0.0), (2.0, 0.0), (0.0, 2.0), (2.0, 2.0)])
    1.4142135623730951
    """
    n = len(positions)
    centre = [sum(c) / n for c in zip(*positions, strict=True)]
    return max(math.dist(p, centre) for p in positions)


class EventTrigger:
    """When an async agent sends its frame (``--event-threshold``): a mixed trigger, at a tick
    where the state x_i (its position, and velocity for a body) is off what its neighbours
    hold of it, x̂_i(t), by

        ‖x_i − x̂_i(t)‖ > max(θ · extent(P), σ · ‖x_i(k) − x_i(k−1)‖),

    or ``heartbeat`` s after the last frame, or on a new epoch. What neighbours hold
    (``predictive``, a point agent): the first-order hold x̂_i(t) = x_s + v_s (t − t_s) of the
    last frame's position x_s and velocity v_s (the frame's ``vel``, its motion over the last
    tick per second; receivers extrapolate it, `agent.loops.async_values`), so a steady
    maneuver or a smooth decay sends little; a body: the zero-order hold x_s. The constant part
    θ · extent(P) (send-on-delta, Miskowicz 2006; the constant threshold of Seyboth, Dimarogonas
    & Johansson 2013) lets a still swarm fall quiet and bounds what a receiver's x̂_j is off
    by; the part relative to the agent's own motion (Dimarogonas, Frazzoli & Johansson 2012
    bound the error by the local disagreement, which one tick's motion is h times) keeps that
    error within σ = `RELATIVE` ticks of motion, inside the delay margin the pre-flight prints.
    The heartbeat keeps a quiet link fresh (``stale_after`` > 2 heartbeats, `agent.config`)
    and refreshes the exact value."""

    def __init__(self, threshold: float, heartbeat: float, relative: float = RELATIVE,
                 predictive: bool = False) -> None:
        self.fraction, self.heartbeat, self.relative = threshold, heartbeat, relative
        self.predictive = predictive
        self.threshold = math.inf  # θ · extent(P), from the epoch (`scale`)
        self.value: tuple[float, ...] | None = None  # of the last frame
        self.rate: tuple[float, ...] | None = None  # predictive: the last frame's velocity
        self.last: tuple[float, ...] | None = None  # at the previous tick
        self.last_t = -math.inf
        self.velocity: tuple[float, ...] | None = None  # predictive: over the last tick, per s
        self.epoch: int | None = None
        self.t = -math.inf
        self.skipped = 0  # ticks without a frame

    def scale(self, positions: Sequence[Sequence[float]]) -> None:
        """Set θ · extent(P) for an epoch's target positions P."""
        self.threshold = self.fraction * formation_extent(positions)

    def held(self, now: float) -> tuple[float, ...] | None:
        """x̂_i(now): what the neighbours hold of this agent (None before the first frame)."""
        if self.value is None or self.rate is None:
            return self.value
        return first_order_hold(self.value, self.rate, now - self.t)

    def due(self, value: tuple[float, ...], epoch: int, now: float) -> bool:
        """Whether the tick at monotonic ``now`` sends (see the class docstring); counts the
        ticks that do not in ``skipped``."""
        last, last_t, self.last, self.last_t = self.last, self.last_t, value, now
        motion = 0.0 if last is None else math.dist(value, last)
        self.velocity = None if not self.predictive or last is None or now <= last_t else \
            tuple((a - b) / (now - last_t) for a, b in zip(value, last, strict=True))
        if self.value is None or epoch != self.epoch or now - self.t >= self.heartbeat:
            return True
        held = self.held(now)
        assert held is not None
        if math.dist(value, held) > max(self.threshold, self.relative * motion):
            return True
        self.skipped += 1
        return False

    def sent(self, value: tuple[float, ...], epoch: int, now: float) -> None:
        self.value, self.epoch, self.t = value, epoch, now
        self.rate = self.velocity


class Outbox:
    """Agent ``own``'s publishers: ``pos/<own>`` (its frames numbered by ``seq`` within this
    process's incarnation ``inc``, `wire.ordering`) and ``health/<own>``; with a ``cell_size``
    (the safety filter's sensing, `agent.sensing`) each frame also on its cell's key
    (`wire.cells.cell_key`), the publisher declared again when the agent changes cell."""

    def __init__(self, session: zenoh.Session, swarm: str, own: int,
                 cell_size: float | None = None) -> None:
        self.own, self.session, self.swarm = own, session, swarm
        self.cell_size = cell_size
        self.cell: cells.Cell | None = None
        self.cell_pub: zenoh.Publisher | None = None
        self.pub = session.declare_publisher(keys.pos(swarm, own))
        self.encoder = PositionEncoder()  # async frames in their last layout (wire.messages)
        self.health_pub = session.declare_publisher(keys.health(swarm, own))
        self.inc = new_incarnation()
        self.seq = 0  # = frames sent
        self.health_seq = 0

    def position(self, epoch: int, z: State, step: int, z_prev: State | None,
                 velocity: State | None = None, prev_velocity: State | None = None,
                 attitude: State | None = None, inputs: StepInputs | None = None) -> float:
        """One frame of z at ``step``; with ``z_prev`` (lockstep) the state at step − 1 too; a
        body's ``velocity`` (and ``prev_velocity`` with ``z_prev``) and ``attitude``; the
        step's ``inputs`` (``--verify``, `agent.verifier`). Returns the frame's ``t``."""
        now = time.time()
        if z_prev is not None or velocity is not None or attitude is not None \
                or inputs is not None:
            frame = encode_position(self.own, self.seq, now, epoch, z, step, z_prev,
                                    self.inc, inputs, velocity=velocity,
                                    prev_velocity=prev_velocity, attitude=attitude)
        else:
            frame = self.encoder.encode(self.own, self.seq, now, epoch, z, step, self.inc)
        self.pub.put(frame)
        if self.cell_size is not None:
            self._cell_publisher(z).put(frame)
        self.seq += 1
        return now

    def _cell_publisher(self, z: State) -> zenoh.Publisher:
        cell = cells.cell_of(z, self.cell_size)
        if cell != self.cell:
            if self.cell_pub is not None:
                self.cell_pub.undeclare()
            self.cell = cell
            self.cell_pub = self.session.declare_publisher(
                cells.cell_key(self.swarm, cell, self.own))
        return self.cell_pub

    def health(self, epoch: int, step: int, mode: str, position: State,
               links: tuple[LinkHealth, ...], drops: dict[str, int], ticks: int,
               late_ticks: int, t_start: float | None) -> None:
        """One `wire.messages.Health` message, numbered and timed here."""
        h = Health(id=self.own, seq=self.health_seq, t=time.time(), epoch=epoch, step=step,
                   mode=mode, position=position, links=links, drops=drops, ticks=ticks,
                   late_ticks=late_ticks, t_start=t_start, inc=self.inc)
        self.health_pub.put(h.encode())
        self.health_seq += 1


class WeightsQuery:
    """The designer's weights queryable, asked again without blocking the loop when a
    neighbour runs a newer epoch than this agent (it missed one): `behind` notes it, `replies`
    hands over what came in and asks at most every `REQUERY_S` seconds."""

    def __init__(self, session: zenoh.Session, swarm: str) -> None:
        self.session, self.key = session, keys.weights(swarm)
        self.behind_since: float | None = None
        self.last_query = -math.inf
        self.in_flight: Any = None  # the replies of a query not over yet

    @property
    def active(self) -> bool:
        return self.in_flight is not None or self.behind_since is not None

    def behind(self, now: float) -> None:
        if self.behind_since is None:
            self.behind_since = now

    def replies(self, now: float) -> Iterator[bytes]:
        """The weights payloads received since the last call; a new query when it is due."""
        while self.in_flight is not None:
            try:
                r = self.in_flight.try_recv()
            except zenoh.ZError:  # every reply is in: the query is over
                self.in_flight = None
                break
            if r is None:
                break
            if r.ok is not None:
                yield r.ok.payload.to_bytes()
        if self.behind_since is not None and now - self.last_query >= REQUERY_S:
            self.behind_since = None
            self.last_query = now
            self.in_flight = self.session.get(self.key, handler=zenoh.handlers.FifoChannel(8),
                                              timeout=1.0)
