"""One agent as an OS process on Zenoh: the distributed AFC control loop.

Agent i publishes z_i on ``rs/<swarm>/pos/i``, subscribes to the positions of its neighbours
N_i (one polled `RingChannel` subscriber per neighbour, so the router forwards only what i
needs), and applies the law of `model.control` — u_i = −g Σ_{j∈N_i} ω_ij (z_i − z_j),
z_i ← z_i + dt u_i (the paper's eq. 5, forward Euler) — the same functions the reference
simulator `model.simulator.simulate_discrete` calls. Leaders do not run the law: at step k
(time t_k = k dt) they sit on the maneuver target A(t_k) p*_l + b(t_k).

Modes
- ``sync`` (lockstep): z_i(k+1) is computed from the neighbours' step-k states, so a swarm of
  agents reproduces `simulate_discrete` step for step. Agent i waits for the step-k state of
  every neighbour; while waiting it re-sends its own current frame every ``resend`` seconds
  (a neighbour may have missed it), and each frame also carries the state at step − 1, since a
  neighbour can be one step ahead (never more: it waits for i). A neighbour that has not
  delivered within ``sync_timeout`` is treated as a lost link for that step (dropped from the
  sum, counted as ``sync_timeout``) — never a deadlock. After the last step an agent lingers
  until its neighbours have reached the last step too (bounded), so they can finish.
- ``async`` (free-running at ``rate`` Hz; ticks on the wall clock's grid of periods, in this
  agent's phase slot of the period, `agent.phases`): each tick uses the latest state of each
  neighbour. One older than ``stale_after`` seconds (by receipt time) is counted as stale
  and reported so in health (the designer declares a link dead when both ends do); its last
  value is still used (``hold_stale``, the default): a delayed z_j keeps P an equilibrium of
  the sum, a missing term does not (Ω without ω_ij is no longer a stress). A link known to be
  lost (its frames dropped by a cut or the radio range) is not held: that value will not come.
  With ``hold_stale = False`` (``--drop-stale``) every stale neighbour is dropped, as before.

Both modes start with a barrier: before the first step the agent waits (bounded by
``start_wait``) until it has heard from every neighbour (sync: their step-0 state), publishing
meanwhile, so agents that start early do not count late starters as lost links.

Weights: from a StressDesign JSON file (``weights_file``), or by query on ``rs/<swarm>/weights``
(retried, bounded by ``wait_weights``) and then by subscription to new epochs. A newer epoch is
switched to at a step boundary: in sync mode at ``Weights.switch_step`` when it is given (all
agents then switch at the same step, as the simulator would), otherwise at the next boundary;
in async mode at the first tick at which every new neighbour has been heard (they are
subscribed to as soon as the epoch arrives), at most ``stale_after`` seconds later: a new
neighbour without a value would leave its term out of the sum. Subscriptions follow the new N_i.

Robustness: every received frame is validated (`wire.messages`); what does not validate, what
a link fault drops (`agent.faults`), frames from agents that are not neighbours, and frames
whose key and payload ids differ are dropped and counted per reason; nothing received can stop
the loop. SIGINT/SIGTERM (or a ``stop`` on ``rs/<swarm>/ctl``) ends the loop within one poll;
the session is closed (so the liveliness token ``rs/<swarm>/alive/i`` disappears) and a JSON
report is written when asked.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zenoh

from rigidswarm.agent.clocks import split_clock_skew
from rigidswarm.agent.faults import FaultFilter
from rigidswarm.agent.phases import auto_slots, phase_slots, tick_offset
from rigidswarm.model.control import agent_step, euler_stability_problem
from rigidswarm.wire import keys
from rigidswarm.wire.codec import WireError
from rigidswarm.wire.messages import (
    Control,
    Fault,
    Health,
    LinkHealth,
    Position,
    PositionDecoder,
    PositionEncoder,
    Weights,
    encode_position,
)
from rigidswarm.wire.ordering import (
    SenderOrder,
    epoch_plausible,
    new_incarnation,
    sync_step_plausible,
)
from rigidswarm.wire.session import (
    Interrupted,
    SessionError,
    ZenohOptions,
    log,
    make_config,
    open_session,
    stop_on_signals,
)
from rigidswarm.wire.session import add_arguments as session_arguments
from rigidswarm.wire.session import options_from_args as zenoh_options
from rigidswarm.wire.supervise import (
    ORCHESTRATOR,
    LivelinessWatchdog,
    die_with_parent,
    peak_rss_mib,
    set_timer_slack,
)
from rigidswarm.wire.trust import AGENT_USER_PREFIX, agent_user

if TYPE_CHECKING:  # numpy (~14 MiB) loads only for a maneuver or the default seeded start
    from rigidswarm.model.maneuver import Maneuver

RING = 64  # samples kept per neighbour subscription between two polls
# Timer slack: a tick may wake up to this fraction of a period late (at most MAX_TIMER_SLACK_S),
# so the agents of a phase slot wake in one timer interrupt: −5 % CPU per agent, side by side
# at 20 Hz (docs/scale.md). Set before the session opens: Zenoh's threads inherit it.
TIMER_SLACK_PERIODS = 0.02
MAX_TIMER_SLACK_S = 0.001
REQUERY_S = 1.0  # an agent behind the swarm's epoch asks for the weights at most this often
MAX_FORMER = 16  # former neighbours still listened to (their links' health, for a come-back)
POLL_S = 0.0005  # sync mode: sleep between polls while waiting for neighbours
STOP_POLL_S = 0.1  # async mode: a signal ends the loop within this long
DELAY_SAMPLES = 500  # receipt delays kept per neighbour for the report (the most recent ones)
# A process that holds our id's token may be a crashed predecessor whose token is about to go:
# ≈ 3 ms after a SIGKILL on loopback, but only when its lease ends if its link was cut as it
# died. Wait out a lease (and a margin) before calling it a second agent.
ZENOH_DEFAULT_LEASE_S = 10.0
DUPLICATE_MARGIN_S = 1.0
# All zenoh runtime pools handed over to one worker thread (zenoh reads ZENOH_RUNTIME when the
# first session opens): an agent handles ~100 small samples a second, and every hop between
# pools is a thread wake-up. One worker per pool saved ≈ 20 % of an agent's CPU, one worker in
# all ≈ 8 % more (benchmarks/swarm_scaling.py, docs/scale.md). Set ZENOH_RUNTIME to override.
ZENOH_RUNTIME = ("(app: (worker_threads: 1), acc: (handover: app), rx: (handover: app), "
                 "tx: (handover: app), net: (handover: app))")

NO_SHM = {"transport": {"shared_memory": {"enabled": False}}}


@dataclass(frozen=True)
class AgentConfig:
    swarm: str
    id: int
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    mode: str = "async"  # "sync" | "async"
    rate: float = 20.0  # Hz; sync: upper bound on the step rate (0: as fast as possible)
    dt: float | None = None  # Euler step; None: the weights' dt, else 1/rate
    gain: float | None = None  # None: the weights' gain, else 1
    initial: tuple[float, ...] | None = None  # z_i(0); None: p_i + N(0, spread²) seeded
    spread: float = 0.5
    seed: int = 0
    weights_file: Path | None = None
    maneuver_file: Path | None = None  # standalone: a Maneuver JSON for the leaders
    steps: int | None = None  # stop after this many steps/ticks
    duration: float | None = None  # stop after this many seconds of running
    stale_after: float = 0.5  # async: neighbour older than this is stale (health, and dropped
    hold_stale: bool = True  # from the sum unless held: see the module doc)
    sync_timeout: float = 1.0  # sync: wait this long for a neighbour's step-k state
    resend: float = 0.02  # sync: re-send the current frame this often while waiting
    start_wait: float = 10.0  # wait this long to hear every neighbour before the first step
    wait_router: float = 30.0
    wait_weights: float = 30.0
    health_period: float = 1.0
    report: Path | None = None
    history: bool = False  # keep (t, step, z) of every step in the report
    comm_range: float | None = None  # drop frames from agents farther than this (agent.faults)
    hold: float = 0.0  # after a ctl stop, stay up (idle) this long or until SIGINT/SIGTERM
    watch_orchestrator: bool = False  # stop once the orchestrator's liveliness token is gone
    grid_ticks: bool = True  # async: tick on the wall clock's grid of periods (see run_async)
    phase_slots: int | None = None  # grid ticks: slots of the period (agent.phases); None: auto

    def __post_init__(self) -> None:
        keys.check_swarm(self.swarm)
        problems = []
        if self.id < 0:
            problems.append(f"id {self.id}: agent ids are 0 … N−1")
        if self.mode not in ("sync", "async"):
            problems.append(f"mode {self.mode!r}: use sync or async")
        if not self.rate >= 0 or (self.mode == "async" and self.rate <= 0):
            problems.append(f"rate {self.rate}: use a positive rate in Hz (sync allows 0)")
        if self.dt is not None and not self.dt > 0:
            problems.append(f"dt {self.dt}: use a positive time step")
        if self.mode == "sync" and self.rate == 0 and self.dt is None:
            problems.append("sync mode with rate 0 needs --dt")
        if self.gain is not None and not self.gain > 0:
            problems.append(f"gain {self.gain}: use a positive gain")
        if self.steps is not None and self.steps < 0:
            problems.append(f"steps {self.steps}: use a non-negative number")
        if self.initial is not None and not all(math.isfinite(v) for v in self.initial):
            problems.append("initial position must be finite")
        if self.comm_range is not None and not self.comm_range > 0:
            problems.append(f"comm range {self.comm_range}: use a positive distance")
        if self.phase_slots is not None and not self.phase_slots >= 1:
            problems.append(f"{self.phase_slots} phase slots: use auto or at least 1")
        if problems:
            raise ValueError("; ".join(problems))


def inbox_handler(inbox: deque[Any]) -> zenoh.handlers.Callback:
    """A handler for rare messages that appends each sample to ``inbox`` in Zenoh's own thread
    (no Python thread per subscriber: ``indirect=False``); the loop checks it once per tick."""
    return zenoh.handlers.Callback(inbox.append, indirect=False)


class Neighbour:
    """What agent i knows about neighbour j: subscription, received states, counters."""

    def __init__(self, j: int, weight: float, session: zenoh.Session, key: str, rate: float) -> None:
        self.j = j
        self.weight = weight
        self.subscriber = session.declare_subscriber(key, zenoh.handlers.RingChannel(RING))
        self.decoder = PositionDecoder()  # its frames' layout (wire.messages)
        self.states: dict[int, tuple[float, ...]] = {}  # sync: step -> z_j(step)
        self.latest: tuple[float, ...] | None = None
        self.latest_step = -1
        self.latest_rx = -math.inf  # monotonic receipt time of the latest sample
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


class Agent:
    """The control loop of one agent on an open session (see the module docstring)."""

    def __init__(self, config: AgentConfig, session: zenoh.Session, stop: threading.Event):
        self.cfg = config
        self.session = session
        self.stop = stop
        self.name = f"agent {config.id}"
        self.drops: Counter[str] = Counter()
        self.faults = FaultFilter(config.id, comm_range=config.comm_range)
        self.neighbours: dict[int, Neighbour] = {}
        # Neighbours of earlier epochs: still heard and reported in health (never used in the
        # law), so the designer can tell when a link it declared dead works again.
        self.former: dict[int, Neighbour] = {}
        self.weights: Weights | None = None
        self.pending: Weights | None = None
        self.pending_since = -math.inf  # monotonic time the pending epoch arrived
        self.z: tuple[float, ...] | None = None
        self.z_prev: tuple[float, ...] | None = None
        self.step = 0
        self.seq = 0
        self.sent = 0
        self.ticks = 0
        self.late_ticks = 0
        self.health_seq = 0
        self.history: list[list[float]] = []
        self.epochs_seen: list[int] = []
        self.t_start_wall = time.time()
        self.maneuver: Maneuver | None = None
        self.stopped_by = ""
        self.inc = new_incarnation()
        self.behind_since: float | None = None  # a neighbour runs a newer epoch than ours
        self.last_query = -math.inf
        self.replies: Any = None  # a weights query in flight (non-blocking)
        self.startup: dict[str, float] = {}  # phase -> seconds since the process started
        self.phase: tuple[int, int] | None = None  # (slot, slots) of the grid ticks (async)
        sw = config.swarm
        self.token = session.liveliness().declare_token(keys.alive(sw, config.id))
        self.pub = session.declare_publisher(keys.pos(sw, config.id))
        self.encoder = PositionEncoder()  # async frames in their last layout (wire.messages)
        self.health_pub = session.declare_publisher(keys.health(sw, config.id))
        # Rare messages: inboxes like the neighbours' (checked once per tick, no channel calls).
        self.weights_in: deque[Any] = deque(maxlen=4)
        self.faults_in: deque[Any] = deque(maxlen=256)
        self.ctl_in: deque[Any] = deque(maxlen=4)
        self.subs = [session.declare_subscriber(key, inbox_handler(inbox)) for key, inbox in (
            (keys.weights(sw), self.weights_in), (keys.faults(sw), self.faults_in),
            (keys.ctl(sw), self.ctl_in))]
        self.watchdog = LivelinessWatchdog(session, keys.alive(sw, ORCHESTRATOR), stop) \
            if config.watch_orchestrator else None

    # ---- parameters of the current epoch --------------------------------------------------

    @property
    def gain(self) -> float:
        if self.cfg.gain is not None:
            return self.cfg.gain
        return self.weights.gain if self.weights and self.weights.gain else 1.0

    @property
    def dt(self) -> float:
        if self.cfg.dt is not None:
            return self.cfg.dt
        if self.weights and self.weights.dt:
            return self.weights.dt
        return 1.0 / self.cfg.rate

    @property
    def is_leader(self) -> bool:
        return self.weights is not None and self.cfg.id in self.weights.leaders

    def leader_target(self, t: float) -> tuple[float, ...]:
        """A(t) p*_i + b(t) (`model.maneuver.Maneuver.target`; p*_i when no maneuver)."""
        p = self.weights.positions[self.cfg.id]
        if self.maneuver is None:
            return tuple(p)
        return tuple(float(v) for v in self.maneuver.target([p], t)[0])

    # ---- weights ----------------------------------------------------------------------------

    def _decode_weights(self, data: bytes) -> Weights | None:
        n = self.weights.n if self.weights else None
        try:
            w = Weights.decode(data, n_agents=n)
        except WireError as exc:
            self.drops[exc.reason] += 1
            return None
        if self.cfg.id >= w.n:
            self.drops["id_range"] += 1
            if self.weights is None:  # not flying yet: the id is wrong, waiting cannot help
                raise ValueError(f"--id {self.cfg.id}: swarm {self.cfg.swarm}'s design (weights "
                                 f"epoch {w.epoch}) has agents 0..{w.n - 1}; start this agent "
                                 "with one of those ids")
            log(self.name, f"weights epoch {w.epoch} has N = {w.n}: agent {self.cfg.id} is not "
                           "part of it; ignored")
            return None
        if self.weights is not None and w.dim != self.weights.dim:
            self.drops["dimension"] += 1
            return None
        if (unstable := unstable_step(self.cfg, w)) is not None:
            # One such epoch sends z to ±inf, then NaN, which no later epoch can undo.
            self.drops["unstable"] += 1
            log(self.name, f"weights epoch {w.epoch}: {unstable}; ignored")
            return None
        if w.maneuver is not None:
            try:
                check_maneuver(w.maneuver, w.dim)
            except ValueError as exc:
                self.drops["schema"] += 1
                log(self.name, f"weights epoch {w.epoch}: bad maneuver ({exc}); ignored")
                return None
        return w

    @property
    def newest_epoch(self) -> int | None:
        return max((x.epoch for x in (self.weights, self.pending) if x is not None), default=None)

    def _offer(self, w: Weights) -> None:
        """A newer (plausible) epoch becomes pending (switched to at a step boundary)."""
        if epoch_plausible(w.epoch, self.newest_epoch):
            self.pending = w
            self.pending_since = time.monotonic()
            if self.weights is not None:
                self.presubscribe(w)
        elif self.newest_epoch is not None and w.epoch > self.newest_epoch:
            self.drops["implausible"] += 1
        elif self.newest_epoch is not None and w.epoch < self.newest_epoch:
            self.drops["old_epoch"] += 1  # a replay, or one in flight as a newer came

    def requery_weights(self) -> None:
        """Behind the swarm (a neighbour runs a newer epoch: we missed one): ask the designer's
        queryable again, without blocking the loop, at most every `REQUERY_S` seconds."""
        now = time.monotonic()
        while self.replies is not None:
            try:
                r = self.replies.try_recv()
            except zenoh.ZError:  # every reply is in: the query is over
                self.replies = None
                break
            if r is None:
                break
            if r.ok is not None:
                w = self._decode_weights(r.ok.payload.to_bytes())
                if w is not None:
                    self._offer(w)
        if self.behind_since is not None and now - self.last_query >= REQUERY_S:
            self.behind_since = None
            self.last_query = now
            self.replies = self.session.get(keys.weights(self.cfg.swarm),
                                            handler=zenoh.handlers.FifoChannel(8), timeout=1.0)

    def query_weights(self) -> None:
        """Ask the designer's queryable, retrying until ``wait_weights`` (bounded)."""
        deadline = time.monotonic() + self.cfg.wait_weights
        logged = False
        key = keys.weights(self.cfg.swarm)
        while self.pending is None and not self.stop.is_set():
            for reply in self.session.get(key, timeout=1.0):
                if reply.ok is not None:
                    w = self._decode_weights(reply.ok.payload.to_bytes())
                    if w is not None:
                        self._offer(w)
            self.poll_control()
            if self.pending is not None or self.stop.is_set():
                break
            if time.monotonic() >= deadline:
                raise SessionError(f"no weights on {key} after {self.cfg.wait_weights:g} s: "
                                   f"start the designer of swarm {self.cfg.swarm!r} (is --swarm "
                                   "its name?) or give --weights FILE")
            if not logged:
                log(self.name, f"waiting up to {self.cfg.wait_weights:g} s for weights on {key} "
                               "(designer not up yet?) ...")
                logged = True
            self.stop.wait(0.2)

    def switch_epoch(self, w: Weights) -> None:
        """Make ``w`` current: new neighbour set, weights, leaders, maneuver."""
        old = {**self.former, **self.neighbours}
        new = w.neighbours(self.cfg.id)
        self.former = {j: old[j] for j in old if j not in new}
        for j in list(self.former)[: max(0, len(self.former) - MAX_FORMER)]:
            self.former.pop(j).subscriber.undeclare()
        for nb in self.former.values():
            nb.states.clear()
        self.neighbours = {}
        for j, wij in sorted(new.items()):
            if j in old:
                nb = old[j]
                nb.weight = wij
            else:
                nb = Neighbour(j, wij, self.session, keys.pos(self.cfg.swarm, j), self.cfg.rate)
            self.neighbours[j] = nb
        self.weights = w
        self.maneuver = check_maneuver(w.maneuver, w.dim) if w.maneuver else self.maneuver
        if w.t_start is not None and self.ticks == 0:  # flying: keep its clock (no jump)
            self.t_start_wall = w.t_start
        self.epochs_seen.append(w.epoch)
        log(self.name, f"epoch {w.epoch}: {len(new)} neighbours {sorted(new)}"
                       + (" (leader)" if self.is_leader else "") + f", step {self.step}")

    def presubscribe(self, w: Weights) -> None:
        """Listen to the new neighbours of a pending epoch before switching to it (as former
        neighbours: heard, not yet used). A neighbour with no value at the switch would leave
        its term out of u_i, so Ω's rows would no longer sum to a stress: a jump of δ."""
        for j, wij in w.neighbours(self.cfg.id).items():
            if j not in self.neighbours and j not in self.former:
                self.former[j] = Neighbour(j, wij, self.session, keys.pos(self.cfg.swarm, j),
                                           self.cfg.rate)

    def heard_all(self, w: Weights) -> bool:
        """Whether every neighbour of ``w`` has a value (or is known to be cut off)."""
        heard = {**self.former, **self.neighbours}
        return all(j in heard and (heard[j].latest is not None or heard[j].known_lost)
                   for j in w.neighbours(self.cfg.id))

    def maybe_switch(self) -> None:
        """At a step boundary: switch to the pending epoch when it is due. Async: once every new
        neighbour has been heard (see `presubscribe`), or after at most `stale_after`."""
        w = self.pending
        if w is None:
            return
        if self.cfg.mode == "sync" and w.switch_step is not None and self.step < w.switch_step:
            return
        if (self.cfg.mode == "async" and self.weights is not None and not self.heard_all(w)
                and time.monotonic() - self.pending_since < self.cfg.stale_after):
            return
        self.pending = None
        self.switch_epoch(w)

    # ---- receiving --------------------------------------------------------------------------

    def poll_control(self) -> None:
        """Drain weights, faults and ctl (never raises on bad input)."""
        while self.weights_in:
            w = self._decode_weights(self.weights_in.popleft().payload.to_bytes())
            if w is not None:
                self._offer(w)
        n = self.weights.n if self.weights else None
        while self.faults_in:
            try:
                self.faults.apply(Fault.decode(self.faults_in.popleft().payload.to_bytes(),
                                               n_agents=n))
            except WireError as exc:
                self.drops[exc.reason] += 1
        if self.replies is not None or self.behind_since is not None:
            self.requery_weights()
        if self.watchdog is not None and self.watchdog.poll() and not self.stopped_by:
            self.stopped_by = self.watchdog.why
        while self.ctl_in:
            s = self.ctl_in.popleft()
            try:
                if Control.decode(s.payload.to_bytes()).command == "stop":
                    self.stopped_by = "ctl stop"
                    self.stop.set()
            except WireError as exc:
                self.drops[exc.reason] += 1

    def poll_positions(self) -> None:
        """Drain every neighbour subscription: validate, filter faults, store; a frame that is
        not kept is counted under its reason (`drops`) and against its link (``dropped``)."""
        w = self.weights
        now, wall = time.monotonic(), time.time()
        n, dim = w.n, w.dim
        filtering = self.faults.active
        newest = self.newest_epoch
        for nb in (*self.neighbours.values(), *self.former.values()):
            recv, decode = nb.subscriber.try_recv, nb.decoder.decode
            while (s := recv()) is not None:
                try:
                    m = decode(s.payload.to_bytes(), n, dim)
                except WireError as exc:
                    why = exc.reason
                else:
                    # _admit also clears known_lost once the faults that set it are gone
                    why = self._admit(nb, m, now) if filtering or nb.known_lost or m.id != nb.j else ""
                    if not why:
                        why = self._store(nb, m, now, wall, newest)
                if why:
                    self.drops[why] += 1
                    nb.dropped += 1

    def _admit(self, nb: Neighbour, m: Position, now: float) -> str:
        """Why a valid frame on ``nb``'s key is not used ("" when it is): forged, or dropped by
        a link fault or the radio range (which also tell whether the link is known lost)."""
        if m.id not in self.neighbours and m.id not in self.former:
            return "not_neighbour"
        if m.id != nb.j:  # a neighbour's id on another neighbour's key
            return "key_mismatch"
        if self.faults.drops(m.id):
            nb.known_lost = self.faults.links[m.id].cut
            return self._sequence(nb, m, now) or "fault"
        if self.faults.out_of_range(self.z, m.position):
            nb.known_lost = True
            return self._sequence(nb, m, now) or "out_of_range"
        nb.known_lost = False
        return ""

    def _sequence(self, nb: Neighbour, m: Position, now: float) -> str:
        """Extend the span of ``seq`` the sender is known to have published (the link's
        ``expected``; lockstep agents re-publish a step while they wait), also for a frame a
        fault then drops, so that expected >= received + dropped; async: first place ``m`` in
        its sender's order (`wire.ordering`). "" or the reason it is out of order."""
        restarted = False
        if self.cfg.mode == "async":
            restarts = nb.order.restarts
            why = nb.order.accept(m.inc, m.seq, now)
            if why:
                return why
            restarted = restarts != nb.order.restarts
        if restarted or nb.first_seq is None:
            if nb.first_seq is not None:  # the sender restarted: a new count begins
                nb.expected_before += nb.last_seq - nb.first_seq + 1
            nb.first_seq = nb.last_seq = m.seq
        nb.last_seq = max(nb.last_seq, m.seq)
        return ""

    def _store(self, nb: Neighbour, m: Position, now: float, wall: float,
               newest: int | None) -> str:
        """Keep a frame that passed `_admit` ("" ), or say why it is out of order."""
        if self.cfg.mode == "sync" and not sync_step_plausible(m.step, self.step):
            return "implausible"
        if why := self._sequence(nb, m, now):
            return why
        nb.received += 1
        if nb.j in self.former:  # heard for its link's health only
            nb.latest, nb.latest_step, nb.latest_rx = m.position, m.step, now
            return ""
        if newest is not None and m.epoch > newest and self.behind_since is None:
            self.behind_since = now
        nb.delays.append(wall - m.t)
        if self.cfg.mode == "sync":
            nb.states.setdefault(m.step, m.position)
            if m.prev is not None and m.step > 0:
                nb.states.setdefault(m.step - 1, m.prev)
            if m.step < nb.latest_step:
                return ""
        nb.latest, nb.latest_step, nb.latest_rx = m.position, m.step, now
        return ""

    # ---- sending ------------------------------------------------------------------------------

    def publish(self) -> None:
        if self.cfg.mode == "sync" and self.z_prev is not None:
            self.pub.put(encode_position(self.cfg.id, self.seq, time.time(), self.weights.epoch,
                                         self.z, self.step, self.z_prev, self.inc))
        else:
            self.pub.put(self.encoder.encode(self.cfg.id, self.seq, time.time(), self.weights.epoch,
                                             self.z, self.step, self.inc))
        self.seq += 1
        self.sent += 1
        if self.sent == 1:
            self.mark("first_frame")
            ph = self.startup
            log(self.name, f"first frame on epoch {self.weights.epoch} {ph['first_frame']:.2f} s after "
                           "the process started: " + ", ".join(
                               f"{k} {v - prev:.2f}" for (k, v), prev in zip(
                                   ph.items(), (0.0, *ph.values()), strict=False)))

    def mark(self, phase: str) -> None:
        """Record that start-up ``phase`` ended now (`process_age`; for the report and log)."""
        age = process_age()
        if age is not None:
            self.startup[phase] = age

    def link_health(self) -> tuple[LinkHealth, ...]:
        now = time.monotonic()
        out = []
        links = (*self.neighbours.values(), *self.former.values())
        # Async: a neighbour is stale only while some other one is fresh. When every neighbour
        # is silent at once, it is this agent's own connection that stalls (TCP under loss), not
        # a link; a dead agent or host is found by its liveliness token instead.
        hearing = any(now - nb.latest_rx <= self.cfg.stale_after
                      for nb in links if math.isfinite(nb.latest_rx))
        for nb in links:
            age = now - nb.latest_rx if math.isfinite(nb.latest_rx) else None
            expected = nb.expected_before + (
                0 if nb.first_seq is None else nb.last_seq - nb.first_seq + 1)
            if self.cfg.mode == "sync":
                stale = nb.latest_step < self.step - 1
            else:
                stale = hearing and (age is None or age > self.cfg.stale_after)
            out.append(LinkHealth(nb.j, age, nb.received, expected, nb.dropped, stale))
        return tuple(out)

    def publish_health(self) -> None:
        h = Health(id=self.cfg.id, seq=self.health_seq, t=time.time(), epoch=self.weights.epoch,
                   step=self.step, mode=self.cfg.mode, position=self.z,
                   links=self.link_health(), drops=dict(self.drops), ticks=self.ticks,
                   late_ticks=self.late_ticks,
                   t_start=self.t_start_wall if self.cfg.mode == "async" and self.ticks else None)
        self.health_pub.put(h.encode())
        self.health_seq += 1

    # ---- the law ----------------------------------------------------------------------------

    def advance(self, terms: list[tuple[float, tuple[float, ...]]]) -> None:
        """z(k) → z(k+1) from the pairs (ω_ij, z_j) used this step, in ascending j
        (`model.control`; the simulator sums in that order too)."""
        self.z_prev = self.z
        if self.is_leader:
            self.z = self.leader_target(self._maneuver_time((self.step + 1) * self.dt))
        else:
            self.z = agent_step(self.z, terms, self.gain, self.dt)
        self.step += 1
        if self.cfg.history:
            self.history.append([time.time(), self.step, *self.z])

    def _maneuver_time(self, t_sync: float) -> float:
        """Maneuver time: t_k = k dt in sync mode, wall time since the start in async mode."""
        return t_sync if self.cfg.mode == "sync" else time.time() - self.t_start_wall

    def initial_state(self) -> tuple[float, ...]:
        w = self.weights
        if self.cfg.initial is not None:
            if len(self.cfg.initial) != w.dim:
                raise ValueError(f"--initial has {len(self.cfg.initial)} coordinates, the swarm "
                                 f"is {w.dim}-D")
            return tuple(float(v) for v in self.cfg.initial)
        import numpy as np  # the seeded default start (the orchestrator passes --initial)

        rng = np.random.default_rng([self.cfg.seed, self.cfg.id])
        z = np.asarray(w.positions[self.cfg.id]) + self.cfg.spread * rng.standard_normal(w.dim)
        return tuple(float(v) for v in z)

    # ---- loops ------------------------------------------------------------------------------

    def done(self, t0: float) -> bool:
        if self.stop.is_set():
            return True
        if self.cfg.steps is not None and self.step >= self.cfg.steps:
            return True
        return self.cfg.duration is not None and time.monotonic() - t0 >= self.cfg.duration

    def run(self, weights: Weights | None = None) -> dict[str, Any]:
        """Run with ``weights`` (standalone, from a file) or the designer's (query)."""
        if weights is not None:
            self.pending = weights
        else:
            self.query_weights()
        self.mark("weights")
        if self.stop.is_set():
            return self.report(0.0)
        self.maybe_switch()
        self.z = self.initial_state()
        if self.is_leader:
            self.z = self.leader_target(0.0)
        if self.cfg.history:
            self.history.append([time.time(), 0, *self.z])
        t0 = time.monotonic()
        if self.cfg.mode == "sync":
            self.run_sync(t0)
        else:
            self.run_async()
        return self.report(time.monotonic() - t0)

    def _tick_health(self, last: float) -> float:
        now = time.monotonic()
        if now - last >= self.cfg.health_period:
            self.publish_health()
            return now
        return last

    def run_sync(self, t0: float) -> None:
        period = 1.0 / self.cfg.rate if self.cfg.rate > 0 else 0.0
        health_t = time.monotonic()
        self.publish()
        last_send = next_step = time.monotonic()
        while not self.done(t0):
            # Step 0 is the start barrier: neighbours may still be starting up.
            wait = self.cfg.start_wait if self.ticks == 0 else self.cfg.sync_timeout
            deadline = time.monotonic() + max(wait, self.cfg.sync_timeout)
            k = self.step
            while True:
                self.poll_control()
                self.poll_positions()
                missing = [j for j, nb in self.neighbours.items() if k not in nb.states]
                now = time.monotonic()
                if (not missing and now >= next_step) or now >= deadline or self.stop.is_set():
                    break
                if now - last_send >= self.cfg.resend:
                    self.publish()
                    last_send = now
                health_t = self._tick_health(health_t)
                time.sleep(POLL_S)
            if self.stop.is_set():
                break
            for j in missing:
                self.neighbours[j].missed += 1
                self.drops["sync_timeout"] += 1
            terms = []
            for nb in self.neighbours.values():  # ascending j (`switch_epoch`)
                if k in nb.states:
                    terms.append((nb.weight, nb.states[k]))
                    nb.used += 1
            self.ticks += 1
            if period and time.monotonic() > next_step + period:
                self.late_ticks += 1
            next_step = max(next_step + period, time.monotonic() - period)
            self.advance(terms)
            for nb in self.neighbours.values():
                for s in [s for s in nb.states if s < self.step - 1]:
                    del nb.states[s]
            self.maybe_switch()
            self.publish()
            last_send = time.monotonic()
        self.linger()

    def linger(self) -> None:
        """Sync mode, after the last step: keep answering until every neighbour has reached our
        last step (it may still need our state), bounded by 2 sync timeouts."""
        deadline = time.monotonic() + 2 * self.cfg.sync_timeout
        last_send = time.monotonic()
        while time.monotonic() < deadline and not self.stop.is_set():
            self.poll_control()
            self.poll_positions()
            if all(nb.latest_step >= self.step for nb in self.neighbours.values()):
                break
            if time.monotonic() - last_send >= self.cfg.resend:
                self.publish()
                last_send = time.monotonic()
            time.sleep(POLL_S)

    def run_async(self) -> None:
        period = 1.0 / self.cfg.rate
        health_t = time.monotonic()
        # Start barrier (bounded): hear every neighbour once, publishing meanwhile.
        barrier = time.monotonic() + self.cfg.start_wait
        while not self.stop.is_set() and time.monotonic() < barrier:
            # An epoch published since the query (a re-design taking a restarted agent back in)
            # is switched to before the first frame, so it is not sent on the superseded one.
            self.poll_control()
            self.maybe_switch()
            self.publish()
            self.poll_positions()
            if all(nb.latest is not None for nb in self.neighbours.values()):
                break
            self.stop.wait(period)
        if self.weights.t_start is None:
            self.t_start_wall = time.time()
        # Ticks fall on the wall clock's grid of periods, in this agent's phase slot: agents of
        # a slot (graph neighbourhoods) publish together and the router hands each its
        # neighbours' frames in one batch, one wake-up instead of one per neighbour (≈ 20 % of
        # an agent's CPU), while the slots spread a host's burst over the period (agent.phases).
        # --own-phase: tick on this agent's own clock.
        t0 = time.monotonic()
        next_tick = t0
        if self.cfg.grid_ticks:
            next_tick += (self.phase_offset(period) - time.time()) % period
        self.sleep_until(next_tick)
        stale_after, hold = self.cfg.stale_after, self.cfg.hold_stale
        while not self.done(t0):
            self.poll_control()
            self.poll_positions()
            self.maybe_switch()
            now = time.monotonic()
            terms = []
            for nb in self.neighbours.values():  # ascending j (`switch_epoch`)
                z_j = nb.latest
                if z_j is None or now - nb.latest_rx > stale_after:
                    nb.missed += 1
                    self.drops["stale"] += 1
                    if not (hold and z_j is not None and not nb.known_lost):
                        continue
                terms.append((nb.weight, z_j))
                nb.used += 1
            self.advance(terms)
            self.ticks += 1
            self.publish()
            health_t = self._tick_health(health_t)
            next_tick += period
            now = time.monotonic()
            if now > next_tick:  # this tick overran into the next one: catch up one, keep the grid
                self.late_ticks += 1
                next_tick += period * max(0, math.floor((now - next_tick) / period))
            self.sleep_until(next_tick)

    def phase_offset(self, period: float) -> float:
        """Seconds after the grid instant at which this agent ticks: its slot of the period in
        the current design (`agent.phases`), fixed for the run."""
        w = self.weights
        slots = self.cfg.phase_slots or auto_slots(w.n)
        self.phase = (phase_slots(w.n, ((i, j) for i, j, _ in w.edges), slots)[self.cfg.id], slots)
        return tick_offset(*self.phase, period)

    def sleep_until(self, deadline: float) -> None:
        """Sleep until ``deadline`` (monotonic) or `stop`. ``time.sleep`` is one system call where
        ``Event.wait`` runs two locks and a condition in Python every tick; a signal sets `stop`
        without cutting a sleep short, so the sleep comes in slices of at most `STOP_POLL_S`."""
        while not self.stop.is_set() and (left := deadline - time.monotonic()) > 0:
            time.sleep(min(left, STOP_POLL_S))

    # ---- report -----------------------------------------------------------------------------

    def report(self, elapsed: float) -> dict[str, Any]:
        ru = resource.getrusage(resource.RUSAGE_SELF)
        nbs = self.neighbours.values()
        delays, skew = split_clock_skew({nb.j: nb.delays for nb in (*self.former.values(), *nbs)})
        lat = [v * 1e3 for v in delays]
        return {
            "swarm": self.cfg.swarm, "id": self.cfg.id, "mode": self.cfg.mode,
            "epoch": None if self.weights is None else self.weights.epoch,
            "epochs": self.epochs_seen, "leader": self.is_leader,
            "step": self.step, "ticks": self.ticks, "late_ticks": self.late_ticks,
            "dt": self.dt if self.weights else None, "gain": self.gain,
            "position": None if self.z is None else [float(v) for v in self.z],
            "sent": self.sent,
            "received": {str(nb.j): nb.received for nb in nbs},
            "expected": {str(h.neighbour): h.expected for h in self.link_health()}
            if self.weights else {},
            "dropped": {str(nb.j): nb.dropped for nb in nbs},
            "used": {str(nb.j): nb.used for nb in nbs},
            "missed": {str(nb.j): nb.missed for nb in nbs},
            "drops": dict(self.drops),
            "latency_ms": {"n": len(lat), "p50": quantile(lat, 0.5) if lat else None,
                           "p99": quantile(lat, 0.99) if lat else None},
            "clock_skew_s": {str(j): v for j, v in skew.items()},
            "elapsed_s": elapsed, "cpu_s": ru.ru_utime + ru.ru_stime,
            "max_rss_mib": peak_rss_mib(), "stopped_by": self.stopped_by or "done",
            "startup_s": self.startup, "phase_slot": self.phase,
            **({"history": self.history} if self.cfg.history else {}),
        }


def quantile(values: list[float], q: float) -> float:
    """The q-quantile with linear interpolation between order statistics (numpy's default).

    >>> quantile([1.0, 2.0, 3.0, 4.0], 0.5)
    2.5
    """
    xs = sorted(values)
    h = (len(xs) - 1) * q
    lo = math.floor(h)
    return xs[lo] + (h - lo) * (xs[min(lo + 1, len(xs) - 1)] - xs[lo])


def check_maneuver(data: dict[str, Any], dim: int) -> Maneuver:
    """A maneuver dict that `Maneuver.from_dict` accepts, of the swarm's dimension."""
    from rigidswarm.model.maneuver import Maneuver

    man = Maneuver.from_dict(data)
    if man.dim != dim:
        raise ValueError(f"the maneuver is {man.dim}-D but the swarm is {dim}-D")
    return man


def weights_from_file(path: Path, maneuver_file: Path | None = None) -> Weights:
    """Epoch 0 from a StressDesign JSON (``rigidswarm design --out``), optionally with a
    Maneuver JSON for the leaders; validated as if it had arrived on the wire."""
    try:
        w = Weights.from_design_dict(json.loads(Path(path).read_text()), epoch=0)
        w = Weights.decode(w.encode())
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise ValueError(f"weights file {path}: not a usable stress design JSON ({exc}); write "
                         "one with `rigidswarm design FORMATION --out FILE`") from None
    if maneuver_file is None:
        return w
    try:
        man = json.loads(Path(maneuver_file).read_text())
        check_maneuver(man, w.dim)
    except (OSError, ValueError) as exc:
        raise ValueError(f"maneuver file {maneuver_file}: {exc}; write Maneuver.to_dict() as "
                         "JSON") from None
    return replace(w, maneuver=man)


def process_age() -> float | None:
    """Seconds since this process started (``starttime`` of /proc/self/stat, 10 ms steps, so
    the interpreter's own start-up is included), None where there is no /proc."""
    try:
        ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        uptime = float(Path("/proc/uptime").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None
    return max(0.0, uptime - ticks / os.sysconf("SC_CLK_TCK"))


def gershgorin_bound(w: Weights) -> float:
    """max_i Σ_j |Ω_ij| ≥ max |λ(Ω)| (Gershgorin's discs), in plain floats from the links."""
    diag = [0.0] * w.n
    off = [0.0] * w.n
    for i, j, x in w.edges:
        diag[i] += x
        diag[j] += x
        off[i] += abs(x)
        off[j] += abs(x)
    return max(abs(d) + o for d, o in zip(diag, off, strict=True))


def unstable_step(config: AgentConfig, w: Weights) -> str | None:
    """Why this agent's Euler step would diverge on design ``w`` (`euler_stability_problem`
    with the design's own λ_max), or None; None too when dt is not known yet (sync, rate 0).
    Gershgorin's bound decides the usual case without numpy (14 MiB an agent does not load)."""
    gain = config.gain if config.gain is not None else (w.gain or 1.0)
    dt = config.dt if config.dt is not None else (w.dt or (1.0 / config.rate if config.rate > 0
                                                             else None))
    if dt is None or not w.edges or euler_stability_problem(gain, dt, gershgorin_bound(w)) is None:
        return None
    import numpy as np  # not model.stress: agents stay free of scipy (pyproject's contracts)

    # the twin of `model.stress.stress_matrix`, which costs an agent ≈ 82 ms of imports
    omega = np.zeros((w.n, w.n))
    for i, j, x in w.edges:  # Ω = Σ ω_ij (e_i − e_j)(e_i − e_j)ᵀ
        omega[[i, j, i, j], [j, i, i, j]] += (-x, -x, x, x)
    return euler_stability_problem(gain, dt, float(np.linalg.eigvalsh(omega)[-1]))


def id_taken(session: zenoh.Session, token: str, wait_s: float, stop: threading.Event) -> bool:
    """Whether another process holds liveliness ``token`` (this agent's id) for ``wait_s``."""
    deadline = time.monotonic() + wait_s
    while True:
        held = any(r.ok is not None for r in session.liveliness().get(token, timeout=1.0))
        if not held or time.monotonic() >= deadline or stop.wait(0.1):
            return held


def main(config: AgentConfig) -> int:
    """Run one agent until done or stopped; returns the exit code (0 ok, 3 no router/weights,
    2 bad input)."""
    imported = process_age()  # interpreter start-up and imports
    name = f"agent {config.id}"
    try:  # a bad weights file is the user's error: say so before touching the network
        weights = None if config.weights_file is None else weights_from_file(
            config.weights_file, config.maneuver_file)
        creds = config.zenoh.credentials
        if creds is not None and creds.user.startswith(AGENT_USER_PREFIX) \
                and creds.user != agent_user(config.id):
            # the router's access control would drop everything it publishes, without a word
            raise ValueError(f"--id {config.id} with the credentials of {creds.user}: give agent "
                             f"{config.id} its own ({agent_user(config.id)}.cred)")
        if weights is not None and config.id >= weights.n:
            raise ValueError(f"--id {config.id}: the design in {config.weights_file} has "
                             f"agents 0..{weights.n - 1}")
        if weights is not None and (unstable := unstable_step(config, weights)):
            raise ValueError(f"{unstable} for the design in {config.weights_file}; lower "
                             "--gain or --dt")
        # Zenoh's shared memory (on by default) wakes its thread ~30 times a second even when
        # idle; agents' frames (< 100 bytes) never go through it.
        zopts = replace(config.zenoh, fragments=(*config.zenoh.fragments, NO_SHM))
        make_config(zopts)  # a malformed endpoint or config file is bad input, not "no router"
    except (ValueError, SessionError) as exc:
        log(name, f"error: {exc}")
        return 2
    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    if config.rate > 0:
        set_timer_slack(min(MAX_TIMER_SLACK_S, TIMER_SLACK_PERIODS / config.rate))
    with stop_on_signals() as stop:
        die_with_parent()
        try:
            session = open_session(zopts, wait_s=config.wait_router, name=name, stop=stop)
        except Interrupted as exc:
            log(name, f"stopped (signal): {exc}")
            return 0
        except SessionError as exc:
            log(name, f"error: {exc}")
            return 3
        with session:
            lease = (ZENOH_DEFAULT_LEASE_S if config.zenoh.lease_ms is None
                     else config.zenoh.lease_ms / 1000)
            if id_taken(session, keys.alive(config.swarm, config.id), lease + DUPLICATE_MARGIN_S,
                        stop):
                log(name, f"error: agent {config.id} of swarm {config.swarm} is already running "
                          f"(it holds {keys.alive(config.swarm, config.id)}); stop it first or "
                          "start this one with another --id")
                return 2
            agent = Agent(config, session, stop)
            if imported is not None:
                agent.startup["imports"] = imported
            agent.mark("session")
            try:
                rep = agent.run(weights)
                if stop.is_set() and not agent.stopped_by:
                    rep["stopped_by"] = "signal"
            except SessionError as exc:
                log(name, f"error: {exc}")
                return 3
            except ValueError as exc:
                log(name, f"error: {exc}")
                return 2
    if config.report is not None:
        Path(config.report).write_text(json.dumps(rep) + "\n")
    log(name, f"stopped ({rep['stopped_by']}) at step {rep['step']}, sent {rep['sent']}, "
              f"dropped {sum(rep['drops'].values())}")
    if config.hold > 0 and rep["stopped_by"] == "ctl stop":
        # Under docker compose `--exit-code-from orchestrator` stops every container as soon as
        # one exits: the orchestrator, still writing its run folder, must be the first to go.
        with stop_on_signals() as gone:
            gone.wait(config.hold)
    return 0


# ---- command line (shared by `python -m rigidswarm.agent` and `rigidswarm agent`) -------------------------


def _floats(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        msg = f"{text!r}: give comma-separated numbers, e.g. 1,-2"
        raise argparse.ArgumentTypeError(msg) from None
    if not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"{text!r}: coordinates must be finite")
    return vals


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--swarm", required=True, help="swarm name (key prefix rs/<swarm>)")
    p.add_argument("--id", type=int, required=True, help="agent index i in 0..N-1")
    p.add_argument("--weights", type=Path, default=None, metavar="FILE",
                   help="a StressDesign JSON (standalone); default: query rs/<swarm>/weights")
    p.add_argument("--maneuver", type=Path, default=None, metavar="FILE",
                   help="with --weights: a Maneuver JSON for the leaders")
    p.add_argument("--mode", choices=("sync", "async"), default="async",
                   help="sync: lockstep steps; async: free-running at --rate (default)")
    p.add_argument("--rate", type=float, default=20.0,
                   help="Hz: publication/tick rate (sync: maximum step rate, 0 = unlimited)")
    p.add_argument("--dt", type=float, default=None,
                   help="Euler step in s (default: the weights' dt, else 1/rate)")
    p.add_argument("--gain", type=float, default=None,
                   help="control gain g (default: the weights' gain, else 1)")
    p.add_argument("--initial", type=_floats, default=None, metavar="X,Y[,Z]",
                   help="initial position (default: p_i plus seeded noise of --spread)")
    p.add_argument("--spread", type=float, default=0.5, help="std of the default initial noise")
    p.add_argument("--seed", type=int, default=0, help="seed of the default initial position")
    stop = p.add_mutually_exclusive_group()
    stop.add_argument("--steps", type=int, default=None, help="stop after K steps/ticks")
    stop.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    p.add_argument("--stale-after", type=float, default=0.5,
                   help="async: a neighbour not heard for this many s is stale (default 0.5)")
    p.add_argument("--drop-stale", action="store_true",
                   help="async: drop a stale neighbour from the sum (default: use its last value)")
    p.add_argument("--sync-timeout", type=float, default=1.0,
                   help="sync: treat a neighbour as a lost link for a step after this many s")
    p.add_argument("--start-wait", type=float, default=10.0,
                   help="wait up to this many s to hear every neighbour before the first step "
                   "(sync: their step-0 state)")
    p.add_argument("--wait-router", type=float, default=30.0,
                   help="wait up to this many s for the zenoh router")
    p.add_argument("--wait-weights", type=float, default=30.0,
                   help="wait up to this many s for the designer's weights")
    p.add_argument("--health-period", type=float, default=1.0,
                   help="publish link health every this many s")
    p.add_argument("--report", type=Path, default=None, metavar="FILE",
                   help="write a JSON report (counts, final position) here at exit")
    p.add_argument("--comm-range", type=float, default=None, metavar="R",
                   help="radio range: drop frames from agents farther than R from this one")
    p.add_argument("--history", action="store_true",
                   help="include (wall time, step, position) of every step in the report")
    p.add_argument("--hold", type=float, default=0.0, metavar="S",
                   help="after the orchestrator's stop, stay up (idle, report written) up to S "
                   "seconds or until SIGINT/SIGTERM, so the orchestrator exits first (compose)")
    p.add_argument("--watch-orchestrator", action="store_true",
                   help="stop when the orchestrator's liveliness token (alive/orchestrator) has "
                   "been seen and is gone for 1 s while connected (10 s after a reconnect), or no router "
                   "is reached for 30 s (processes it did not start, e.g. compose)")
    p.add_argument("--own-phase", action="store_true",
                   help="async: tick on this agent's own clock, not on the wall clock's grid of "
                   "periods (spreads a host's load over the period, ~20 %% more CPU per agent)")
    p.add_argument("--phase-slots", type=phase_slot_count, default=None, metavar="S|auto",
                   help="async grid ticks: cut the period into S slots, each agent ticking in "
                   "its graph neighbourhood's slot (default auto: one slot per 12 agents, at "
                   "most 16)")
    session_arguments(p, mode="client", mode_flag="--zenoh-mode")


def phase_slot_count(text: str) -> int | None:
    """``--phase-slots``: "auto" (None) or a count ≥ 1."""
    if text == "auto":
        return None
    try:
        slots = int(text)
    except ValueError:
        slots = 0
    if slots < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: use auto or a whole number of slots ≥ 1")
    return slots


def config_from_args(args: argparse.Namespace) -> AgentConfig:
    return AgentConfig(
        swarm=args.swarm, id=args.id, zenoh=zenoh_options(args), mode=args.mode,
        rate=args.rate, dt=args.dt, gain=args.gain, initial=args.initial, spread=args.spread,
        seed=args.seed, weights_file=args.weights, maneuver_file=args.maneuver,
        steps=args.steps, duration=args.duration, stale_after=args.stale_after,
        hold_stale=not args.drop_stale, sync_timeout=args.sync_timeout,
        start_wait=args.start_wait, wait_router=args.wait_router,
        wait_weights=args.wait_weights, health_period=args.health_period, report=args.report,
        history=args.history, comm_range=args.comm_range, hold=args.hold,
        watch_orchestrator=args.watch_orchestrator, grid_ticks=not args.own_phase,
        phase_slots=args.phase_slots,
    )
