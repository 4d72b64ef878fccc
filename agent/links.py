"""Agent i's links: one subscription per neighbour, each frame admitted, ordered and stored.

Agent i subscribes to the positions of its neighbours N_i, one polled `RingChannel` subscriber
per neighbour, so the router forwards only what i needs. Neighbours of earlier epochs
(``former``, at most `MAX_FORMER`) are still heard and reported in health, never used in the
law, so the designer can tell when a link it declared dead works again; the new neighbours of a
pending epoch are heard the same way before the switch (`Links.presubscribe`).

A neighbour's value is its position, followed by its velocity (the frame's ``vel``) when this
agent flies a double integrator (``velocities``), whose law needs both; a frame without one is
then dropped (``dimension``). A point agent keeps a frame's ``vel`` (``latest_rate``: an
event-triggered sender's, `agent.outbox.EventTrigger`) to hold the value first-order.
Every frame is validated (`wire.messages.PositionDecoder`); what does not validate, what a link
fault or the radio range drops (`agent.faults`), frames from agents that are not neighbours,
frames whose key and payload ids differ, and frames out of their sender's order
(`wire.ordering`) are dropped and counted per reason (`agent.drops`) and against the link.
A frame on a delayed link (`agent.faults`, ``delay``) is held in the neighbour's ``held`` queue
and stored only once its release time has passed, in the order it came (counted in
``delayed``; at most `MAX_HELD` held per link, the rest dropped as ``fault``).

With ``--verify`` (`agent.verifier`) each value remembers the frame it came in (`InputRef`:
the step's inputs name it) and every frame kept goes to the verifier too (``tap``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Sequence

import zenoh

from rigidswarm.agent.drops import DropCounts
from rigidswarm.agent.faults import FaultFilter
from rigidswarm.wire import keys
from rigidswarm.wire.codec import WireError
from rigidswarm.wire.inputs import InputRef
from rigidswarm.wire.messages import LinkHealth, Position, PositionDecoder
from rigidswarm.wire.ordering import SenderOrder, sync_step_plausible

RING = 64  # samples kept per neighbour subscription between two polls
MAX_FORMER = 16  # former neighbours still listened to (their links' health, for a come-back)
DELAY_SAMPLES = 500  # receipt delays kept per neighbour for the report (the most recent ones)
MAX_HELD = 4096  # frames a delayed link holds at once (60 s at 68 Hz); beyond, dropped


class Neighbour:
    """What agent i knows about neighbour j: subscription, received states, counters."""

    def __init__(self, j: int, session: zenoh.Session, key: str, rate: float) -> None:
        self.j = j
        self.subscriber = session.declare_subscriber(key, zenoh.handlers.RingChannel(RING))
        self.decoder = PositionDecoder()  # its frames' layout (wire.messages)
        self.states: dict[int, tuple[float, ...]] = {}  # sync: step -> z_j(step)
        self.latest: tuple[float, ...] | None = None
        self.latest_step = -1
        self.latest_rx = -math.inf  # monotonic receipt time of the latest sample
        self.latest_rate: tuple[float, ...] | None = None  # a point's vel: held first-order
        self.latest_ref: InputRef | None = None  # --verify: the frame ``latest`` came in
        self.refs: dict[int, InputRef] = {}  # --verify, sync: the frame of each of ``states``
        self.order = SenderOrder(rate)  # async: inc/seq plausibility (wire.ordering)
        self.first_seq: int | None = None  # of the sender's current incarnation
        self.known_lost = False  # its frames are dropped by a cut or the radio range: no hold
        self.last_seq = -1
        self.expected_before = 0  # frames expected from earlier incarnations
        self.received = 0
        self.dropped = 0
        self.used = 0  # steps/ticks in which z_j entered the sum
        self.missed = 0  # steps/ticks in which z_j was missing (sync timeout or stale)
        self.delays: deque[float] = deque(maxlen=DELAY_SAMPLES)  # receipt time − its frame's t
        self.held: deque[tuple[float, Position]] = deque()  # (release time, frame), delay fault
        self.delayed = 0  # frames held by a delay fault before they were stored

    @property
    def expected(self) -> int:
        """Frames the sender published on this link: the span of its ``seq``, summed over its
        incarnations."""
        return self.expected_before + (
            0 if self.first_seq is None else self.last_seq - self.first_seq + 1)

    def sequence(self, m: Position, now: float, ordered: bool) -> str:
        """Extend the span of ``seq`` the sender is known to have published (`expected`;
        lockstep agents re-publish a step while they wait), also for a frame a fault then
        drops, so that expected >= received + dropped; ``ordered`` (async): first place ``m``
        in its sender's order (`wire.ordering`). "" or the reason it is out of order."""
        restarted = False
        if ordered:
            restarts = self.order.restarts
            why = self.order.accept(m.inc, m.seq, now)
            if why:
                return why
            restarted = restarts != self.order.restarts
        if restarted or self.first_seq is None:
            if self.first_seq is not None:  # the sender restarted: a new count begins
                self.expected_before += self.last_seq - self.first_seq + 1
            self.first_seq = self.last_seq = m.seq
        self.last_seq = max(self.last_seq, m.seq)
        return ""


class Links:
    """Agent ``own``'s current neighbours (``neighbours``, ascending id) and former ones, on
    ``session``; drops are counted in ``drops``."""

    def __init__(self, session: zenoh.Session, swarm: str, own: int, mode: str, rate: float,
                 faults: FaultFilter, drops: DropCounts, velocities: bool = False) -> None:
        self.session, self.swarm, self.own = session, swarm, own
        self.velocities = velocities  # a double integrator's law needs the neighbours' v too
        self.ordered = mode == "async"
        self.sync = mode == "sync"
        self.rate = rate
        self.faults = faults
        self.drops = drops
        self.neighbours: dict[int, Neighbour] = {}
        self.former: dict[int, Neighbour] = {}
        self.tap: Callable[[Position, float], None] | None = None  # --verify: frames kept

    def _subscribe(self, j: int) -> Neighbour:
        return Neighbour(j, self.session, keys.pos(self.swarm, j), self.rate)

    def follow(self, new: Iterable[int]) -> None:
        """Make ``new`` the neighbours (kept links keep their state); the others become former
        neighbours, the oldest beyond `MAX_FORMER` unsubscribed."""
        old = {**self.former, **self.neighbours}
        ids = sorted(new)
        self.former = {j: old[j] for j in old if j not in ids}
        for j in list(self.former)[: max(0, len(self.former) - MAX_FORMER)]:
            self.former.pop(j).subscriber.undeclare()
        for nb in self.former.values():
            nb.states.clear()
            nb.refs.clear()
        self.neighbours = {j: old[j] if j in old else self._subscribe(j) for j in ids}

    def presubscribe(self, ids: Iterable[int]) -> None:
        """Listen to the new neighbours of a pending epoch before switching to it (as former
        neighbours: heard, not yet used). A neighbour with no value at the switch would leave
        its term out of u_i, so Ω's rows would no longer sum to a stress: a jump of δ."""
        for j in ids:
            if j not in self.neighbours and j not in self.former:
                self.former[j] = self._subscribe(j)

    def heard_all(self, ids: Iterable[int]) -> bool:
        """Whether every agent of ``ids`` has a value (or is known to be cut off)."""
        heard = {**self.former, **self.neighbours}
        return all(j in heard and (heard[j].latest is not None or heard[j].known_lost)
                   for j in ids)

    def all(self) -> tuple[Neighbour, ...]:
        return (*self.neighbours.values(), *self.former.values())

    def poll(self, n: int, dim: int, step: int, own: Sequence[float] | None, newest: int | None,
             now: float, wall: float) -> bool:
        """Drain every subscription: validate, filter faults, store; a frame that is not kept
        is counted under its reason and against its link (``dropped``). ``step`` and ``own``
        are this agent's step and position, ``newest`` its newest epoch; True when a current
        neighbour's frame is on a newer epoch (this agent missed one)."""
        filtering = self.faults.active
        behind = False
        for nb in self.all():
            recv, decode = nb.subscriber.try_recv, nb.decoder.decode
            while (s := recv()) is not None:
                try:
                    m = decode(s.payload.to_bytes(), n, dim)
                except WireError as exc:
                    why = exc.reason
                else:
                    # admit also clears known_lost once the faults that set it are gone
                    why = self.admit(nb, m, now, own) if filtering or nb.known_lost \
                        or m.id != nb.j else ""
                    release = self.faults.release_time(m.id, now) if filtering and not why \
                        else None
                    if release is not None:
                        why = "fault" if len(nb.held) >= MAX_HELD else ""
                        if not why:
                            nb.held.append((release, m))
                            continue
                    if not why:
                        why = self.store(nb, m, now, wall, step)
                        behind = behind or self._newer(nb, m, why, newest)
                if why:
                    self.drops[why] += 1
                    nb.dropped += 1
            while nb.held and nb.held[0][0] <= now:  # the delayed frames now due, in order
                m = nb.held.popleft()[1]
                nb.delayed += 1
                why = self.store(nb, m, now, wall, step)
                behind = behind or self._newer(nb, m, why, newest)
                if why:
                    self.drops[why] += 1
                    nb.dropped += 1
        return behind

    def _newer(self, nb: Neighbour, m: Position, why: str, newest: int | None) -> bool:
        """Whether the frame just stored (``why`` "") shows a current neighbour on an epoch
        newer than ``newest``."""
        return not why and newest is not None and m.epoch > newest and nb.j in self.neighbours

    def admit(self, nb: Neighbour, m: Position, now: float, own: Sequence[float] | None) -> str:
        """Why a valid frame on ``nb``'s key is not used ("" when it is): forged, or dropped by
        a link fault or the radio range (which also tell whether the link is known lost)."""
        if m.id not in self.neighbours and m.id not in self.former:
            return "not_neighbour"
        if m.id != nb.j:  # a neighbour's id on another neighbour's key
            return "key_mismatch"
        if self.faults.drops(m.id):
            nb.known_lost = self.faults.links[m.id].cut
            return nb.sequence(m, now, self.ordered) or "fault"
        if self.faults.out_of_range(own, m.position):
            nb.known_lost = True
            return nb.sequence(m, now, self.ordered) or "out_of_range"
        nb.known_lost = False
        return ""

    def store(self, nb: Neighbour, m: Position, now: float, wall: float, step: int) -> str:
        """Keep a frame that passed `admit` (""), or say why it is out of order. Its ``seq``
        counts in `expected` before the lockstep check: a swarm that timed out of step drops
        frames as implausible, which the sender did publish (expected >= received + dropped).
        A frame without the velocity a double integrator needs is dropped first, as a frame
        that does not decode is (``dimension``; its ``seq`` is not taken either)."""
        if self.velocities and (m.velocity is None or (m.prev is not None
                                                       and m.prev_velocity is None)):
            return "dimension"  # a point's frame: no velocity for the double integrator's law
        if why := nb.sequence(m, now, self.ordered):
            return why
        if self.sync and not sync_step_plausible(m.step, step):
            return "implausible"
        nb.received += 1
        value = m.position + m.velocity if self.velocities else m.position
        tap = self.tap
        if tap is not None:
            tap(m, now)
        rate = None if self.velocities else m.velocity
        if nb.j in self.former:  # heard for its link's health only (and its value at a switch)
            nb.latest, nb.latest_step, nb.latest_rx, nb.latest_rate = value, m.step, now, rate
            if tap is not None:
                nb.latest_ref = InputRef(m.id, m.inc, m.seq)
            return ""
        nb.delays.append(wall - m.t)
        if self.sync:
            if nb.states.setdefault(m.step, value) is value and tap is not None:
                nb.refs[m.step] = InputRef(m.id, m.inc, m.seq)
            if m.prev is not None and m.step > 0:
                prev = m.prev + m.prev_velocity if self.velocities else m.prev
                if nb.states.setdefault(m.step - 1, prev) is prev and tap is not None:
                    nb.refs[m.step - 1] = InputRef(m.id, m.inc, m.seq, prev=True)
            if m.step < nb.latest_step:
                return ""
        nb.latest, nb.latest_step, nb.latest_rx, nb.latest_rate = value, m.step, now, rate
        if tap is not None:
            nb.latest_ref = InputRef(m.id, m.inc, m.seq)
        return ""

    def health(self, now: float, step: int, stale_after: float) -> tuple[LinkHealth, ...]:
        """Every link's health (current neighbours first). Sync: a neighbour is stale when it
        is more than a step behind; async: when not heard for ``stale_after`` s while some
        other one is fresh. When every neighbour is silent at once, it is this agent's own
        connection that stalls (TCP under loss), not a link; a dead agent or host is found by
        its liveliness token instead."""
        links = self.all()
        hearing = any(now - nb.latest_rx <= stale_after
                      for nb in links if math.isfinite(nb.latest_rx))
        out = []
        for nb in links:
            age = now - nb.latest_rx if math.isfinite(nb.latest_rx) else None
            stale = (nb.latest_step < step - 1 if self.sync
                     else hearing and (age is None or age > stale_after))
            out.append(LinkHealth(nb.j, age, nb.received, nb.expected, nb.dropped, stale))
        return tuple(out)
