"""The orchestrator's view of a running swarm: everything under ``rs/<swarm>/**`` turned into
frames (one per control step), epochs, link statistics and events, fed to the recorder and to
the run history.

Frames: positions are grouped by the step k they carry (t_k = k·dt). Frame k is complete when
every agent of the current epoch has reported step k, or when the swarm's clock (the median
of the agents' latest steps) is already ``lag`` steps ahead (then the last known position of
a missing agent as of step k is used: a quiet, event-triggered agent's last frame, not one
from a later step, moved by the velocity it carried). No single frame can drag that clock: a
frame is taken only when it is newer in its sender's order (`wire.ordering.SenderOrder`:
incarnation and sequence) and its step is at most ``max_ahead`` steps ahead of the median of
the other agents; the rest is counted in ``bad``, by reason in ``bad_reasons``. Likewise a
weights epoch is taken only when it is plausible. The tracking
error of a frame is ‖Z − target(t)‖_F over the epoch's agents that have reported, whichever they
are (`Monitor._target`): with leaders the maneuver's target (as `model.simulator.tracking_error`),
leaderless the nearest affine image of their P (a projection, so it is defined even while too
few agents have reported to span R^D).

Closest approach: async agents' step k is not one instant (each counts its own ticks), so it is
taken as the frames arrive: each position against the latest of every other live agent (at
most a tick or a latency old), O(N) per frame; the run's minimum, its pair and the sender's
time go to the history; to the recording, each frame k's minimum over the positions that
carry step k (one arriving after its frame goes to the next: however many frames one poll
completes, each has its own).
"""

from __future__ import annotations

import math
import statistics
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rigidswarm.model.formations import (
    Formation,
    FormationError,
    affine_rank,
    augmented_configuration,
)
from rigidswarm.model.maneuver import Maneuver
from rigidswarm.model.stress import design_from_weights
from rigidswarm.orchestrator.jumps import Cause
from rigidswarm.orchestrator.recorder import RunRecorder
from rigidswarm.orchestrator.summary import EpochRecord, Event, LinkStats, RunHistory
from rigidswarm.wire.edges import Edge, normalise_edge
from rigidswarm.wire.ordering import SenderOrder, epoch_plausible

CLOCK_QUORUM = 3  # agents whose steps set a late-joining monitor's first frame
QUORUM_WAIT_S = 2.0  # s after the first position: a late joiner then starts with those it heard


def nearest_affine_image(z: np.ndarray, positions: np.ndarray,
                         onto: np.ndarray | None = None) -> np.ndarray:
    """argmin over A, b of ‖Z − (P Aᵀ + 1 bᵀ)‖_F: the least-squares fit P̄ᵀ X ≈ Z, evaluated at
    ``onto`` (default ``positions``): the image of ``onto`` under the fitted map."""
    basis = augmented_configuration(positions).T  # (N, D+1)
    coef, *_ = np.linalg.lstsq(basis, z, rcond=None)
    return (basis if onto is None else augmented_configuration(onto).T) @ coef


# s a quiet agent's position is moved by its frame's velocity at most (its heartbeats come
# sooner; a dead agent's last velocity must not carry it off)
HOLD_MAX_S = 2.0
MAX_CAUSES = 200_000  # health-reported causes kept (a flapping link adds one per report)


@dataclass
class Monitor:
    """Ingests decoded messages; ``recorder`` may be None (no .rrd)."""

    formation: Formation
    maneuver: Maneuver | None
    history: RunHistory
    recorder: RunRecorder | None = None
    lag: int = 3
    rate: float = math.inf  # the agents' publication rate (Hz): bounds their counters' jumps
    max_ahead: int = 256  # steps a frame may be ahead of the other agents' median
    weights: Any = None  # current wire.messages.Weights
    agents: tuple[int, ...] = ()
    alive: set[int] = field(default_factory=set)
    cut: set[Edge] = field(default_factory=set)
    latest: dict[int, np.ndarray] = field(default_factory=dict)
    # each agent's position as of the last frame emitted: a frame uses it for an agent whose
    # latest is from a later step (a quiet, event-triggered one that published ahead)
    as_of: dict[int, np.ndarray] = field(default_factory=dict)
    # the velocity the latest frame carried (a point's event frame, a body's): a quiet agent's
    # position at a later step is held first-order, as its neighbours hold it
    velocities: dict[int, np.ndarray] = field(default_factory=dict)
    # the live agents' latest positions (N, D), NaN rows for the unknown and the dead
    live_positions: np.ndarray | None = None
    approach: dict[int, float] = field(default_factory=dict)  # step → its closest approach
    attitudes: dict[int, tuple[float, ...]] = field(default_factory=dict)  # bodies' (w, x, y, z)
    pending: dict[int, dict[int, np.ndarray]] = field(default_factory=dict)
    health: dict[int, Any] = field(default_factory=dict)
    # what the agents' health said changed (links gone stale, ticks run late): the causes a
    # jump of the error is explained by (`orchestrator.jumps`); the newest MAX_CAUSES
    causes: deque[Cause] = field(default_factory=lambda: deque(maxlen=MAX_CAUSES))
    stale_links: dict[int, set[int]] = field(default_factory=dict)  # per agent, its last health's
    # (receiver, sender) → (expected, received, dropped): the newest counts of each direction
    link_counts: dict[Edge, tuple[int, int, int, int]] = field(default_factory=dict)
    next_step: int = 0
    max_step: int = -1
    steps: dict[int, int] = field(default_factory=dict)  # latest step of each live agent
    last_error: float = float("nan")
    bad_reasons: Counter[str] = field(default_factory=Counter)  # messages dropped, by why
    last_step: int | None = None  # no frames after this step (the end of the run)
    moving: set[int] = field(default_factory=set)  # agents that have taken a step
    gone: set[int] = field(default_factory=set)
    rejoined: list[int] = field(default_factory=list)  # agents back after a death (drained)
    closing: bool = False  # the run is over: tokens that vanish now are exits, not deaths
    # With leaders, target the affine image the leaders are at now instead of the maneuver's
    # (a watcher knows neither the maneuver's clock nor whether the agents run in sync).
    fit_leaders: bool = False
    # A watcher may join a swarm at any step: frames start at the swarm's clock once
    # `CLOCK_QUORUM` agents (or every live one, if fewer) have reported, not at step 0; or,
    # hearing fewer (a partition, agents out of its reach), `QUORUM_WAIT_S` after the first.
    joins_late: bool = False
    clock: Any = time.monotonic  # wall clock of the quorum wait (monotonic s)
    first_heard: float | None = None  # clock() at the first position heard
    order: dict[int, SenderOrder] = field(default_factory=dict)
    last_clock: int = 0  # the clock when the last agent left (exits keep their time)
    # restarted agents not heard from yet: id → (monotonic time of the restart, its z(0))
    restarting: dict[int, tuple[float, np.ndarray]] = field(default_factory=dict)

    @property
    def dt(self) -> float:
        return self.history.dt

    @property
    def t(self) -> float:
        """Simulated time of the newest complete frame."""
        return max(self.next_step - 1, 0) * self.dt

    @property
    def clock_step(self) -> int:
        """The swarm's step: the median of the agents' latest steps (async agents each run on
        their own clock; frames can lag behind it), never going back (agents leaving take their
        steps out of the median); after the last agent left, its last value."""
        if self.steps:
            self.last_clock = max(self.last_clock, int(statistics.median(self.steps.values())))
        return self.last_clock

    @property
    def t_agents(self) -> float:
        """Simulated time of `clock_step`."""
        return self.clock_step * self.dt

    @property
    def bad(self) -> int:
        """Messages dropped as implausible or malformed (`bad_reasons` gives why)."""
        return sum(self.bad_reasons.values())

    def drop(self, reason: str) -> None:
        """Count one dropped message under ``reason`` (e.g. ``pos:ahead``, ``health:shape``)."""
        self.bad_reasons[reason] += 1

    def event(self, kind: str, text: str, level: str = "INFO", t: float | None = None) -> None:
        """Record an event at ``t`` (default: the agents' clock)."""
        t = self.t_agents if t is None else t
        step = round(t / self.dt)
        self.history.events.append(Event(t, step, kind, text))
        if self.recorder is not None:
            self.recorder.log_event(step, t, f"[{kind}] {text}", level)

    # --- inputs ---
    def on_weights(self, w: Any) -> None:
        if not epoch_plausible(w.epoch, None if self.weights is None else self.weights.epoch):
            if self.weights is not None and w.epoch > self.weights.epoch:
                self.drop("weights:epoch_jump")
            return
        try:
            self._take_weights(w)
        except (ValueError, np.linalg.LinAlgError):  # weights no design can be made of (forged)
            self.drop("weights:no_design")

    def _take_weights(self, w: Any) -> None:
        old = set() if self.weights is None else {(i, j) for i, j, _ in self.weights.edges}
        new = {(i, j) for i, j, _ in w.edges}
        edges = [(i, j) for i, j, _ in w.edges]
        weights = np.array([x for _, _, x in w.edges])
        full = design_from_weights(self.formation, edges, weights, w.method or "p1",
                                   normalise=False)
        agents, sub_form = self._epoch_formation(w)
        index = {g: k for k, g in enumerate(agents)}
        sub = design_from_weights(sub_form, [(index[i], index[j]) for i, j in edges], weights,
                                  w.method or "p1", normalise=False)
        m = sub.metrics
        rate = m.follower_lambda_min if m.follower_lambda_min is not None else m.lambda_d2
        t, step = self.t_agents, self.clock_step
        rec = EpochRecord(
            epoch=w.epoch, t=t, step=step, agents=agents, n_edges=m.n_edges,
            n_positive=m.n_positive, n_negative=m.n_negative, rate=float(rate),
            convergence_ratio=float(m.convergence_ratio), valid=bool(sub.check().valid),
            removed_links=tuple(sorted(old - new)) if self.weights is not None else (),
            added_links=tuple(sorted(new - old)) if self.weights is not None else (),
            rate_before=self.history.epochs[-1].rate if self.history.epochs else None,
            leaders=tuple(int(g) for g in w.leaders),
            # followers of the previous epoch that lead now (not a leader back after a death)
            promoted=tuple(sorted((set(w.leaders) & set(self.agents)) - set(self.weights.leaders)))
            if self.weights is not None else (),
        )
        self.weights, self.agents = w, agents
        self._never_heard()
        self.history.epochs.append(rec)
        self.history.designs.append(full)
        text = (f"epoch {w.epoch}: {m.n_edges} edges ({m.n_positive}+/{m.n_negative}-), rate "
                f"{rate:.4g}, {len(agents)} agents")
        if rec.rate_before is not None:
            text += (f" (was {rec.rate_before:.4g}); links removed "
                     f"{' '.join(f'{i}-{j}' for i, j in rec.removed_links) or 'none'}, added "
                     f"{' '.join(f'{i}-{j}' for i, j in rec.added_links) or 'none'}")
        if rec.promoted:
            text += f"; leaders {list(rec.leaders)} ({' '.join(map(str, rec.promoted))} promoted)"
        self.history.events.append(Event(t, step, "epoch", text))
        if self.recorder is not None:
            self.recorder.set_leaders(w.leaders)
            self.recorder.log_epoch(step, t, w.epoch, m.n_edges, rate, f"[epoch] {text}")

    def _epoch_formation(self, w: Any) -> tuple[tuple[int, ...], Formation]:
        """The agents of epoch ``w`` and their sub-formation (FormationError if none).

        The weights name no agents: they are the ends of the links and the leaders, plus, when
        those alone are no formation, the live agents of the previous epoch (of the swarm, for
        the first epoch a watcher sees; none while no token is known: the designer's next
        announcement comes within a second). A design may keep an agent without links: no PSD
        stress reaches an agent off the line of all the others (its row sums to 0, so it is 0),
        e.g. a 2x4 grid that lost three agents of one row."""
        agents = w.members
        try:
            return agents, self._sub_formation(agents, w.leaders)
        except FormationError:
            kept = set(self.agents or range(self.formation.n)) & self.alive
            agents = tuple(sorted(set(agents) | kept))
            return agents, self._sub_formation(agents, w.leaders)

    def _sub_formation(self, agents: tuple[int, ...], leaders: Any) -> Formation:
        index = {g: k for k, g in enumerate(agents)}
        return Formation(self.formation.name, self.formation.positions[list(agents)],
                         tuple(index[g] for g in leaders if g in index))

    def implausible(self, p: Any) -> str:
        """Why frame ``p`` is not taken ("" when it is): not newer in its sender's order, or its
        step far ahead of the others (with no other live agent, of the swarm's clock: step 0
        before any agent reported, unless the monitor ``joins_late``: then nothing is known; the
        last clock once the others left, so the last agent's frames at the end are not bad)."""
        # per frame: statistics.median sorts a short list where numpy's costs ~20 µs a call
        others = [k for i, k in self.steps.items() if i != p.id]
        if (others or not self.joins_late) and \
                p.step > (int(statistics.median(others)) if others else self.clock_step) + self.max_ahead:
            return "ahead"
        order = self.order.setdefault(p.id, SenderOrder(self.rate))
        return order.accept(p.inc, p.seq, time.monotonic())

    def restarted(self, i: int, z0: np.ndarray) -> None:
        """Agent i was restarted from ``z0`` (its last reported position)."""
        self.restarting[i] = (time.monotonic(), np.asarray(z0, dtype=float))

    def on_position(self, p: Any) -> None:
        if why := self.implausible(p):
            self.drop(f"pos:{why}")
            return
        z = np.asarray(p.position, dtype=float)
        if p.id in self.restarting:
            t0, z0 = self.restarting.pop(p.id)
            current = None if self.weights is None else self.weights.epoch
            self.event("join", f"agent {p.id} publishing again {time.monotonic() - t0:.2f} s (wall) "
                       f"after its restart, on epoch {p.epoch} (current {current}), from "
                       f"{np.round(z0, 4).tolist()} (its last reported position)")
        first = p.id not in self.latest
        self.latest[p.id] = z
        if p.velocity is not None and len(p.velocity) == z.size:
            self.velocities[p.id] = np.asarray(p.velocity, dtype=float)
        else:
            self.velocities.pop(p.id, None)
        self._approach(p.id, z, p.step)
        if self.first_heard is None:
            self.first_heard = self.clock()
        if p.attitude is not None:
            self.attitudes[p.id] = p.attitude
        if first:
            self._never_heard()
        if p.step >= 1:
            self.moving.add(p.id)
        if p.step >= self.next_step:
            self.pending.setdefault(p.step, {})[p.id] = z
        else:  # its frame is taken: this is where it is as of every frame still to come
            self.as_of[p.id] = z
        self.max_step = max(self.max_step, p.step)
        self.steps[p.id] = p.step

    def _approach(self, i: int, z: np.ndarray, step: int) -> None:
        """Agent i's new position ``z`` against the other live agents' latest (module
        docstring)."""
        n, d = self.formation.positions.shape
        if self.live_positions is None:
            self.live_positions = np.full((n, d), np.nan)
        if not (0 <= i < n and z.shape == (d,)):
            return
        pos = self.live_positions
        pos[i] = np.nan
        gap = pos - z
        dist = np.sqrt(np.einsum("ij,ij->i", gap, gap))
        pos[i] = z
        if np.isnan(dist).all():
            return
        j = int(np.nanargmin(dist))
        self.approach[step] = min(self.approach.get(step, math.inf), float(dist[j]))
        self.history.add_closest(step, step * self.dt, float(dist[j]), (min(i, j), max(i, j)))

    def _never_heard(self) -> None:
        """The epoch's agents with no position yet: frames (and the final error) lack them."""
        self.history.never_heard = tuple(i for i in self.agents if i not in self.latest)

    def on_health(self, h: Any) -> None:
        prev = self.health.get(h.id)
        stale = {lk.neighbour for lk in h.links if lk.stale}
        if fresh := stale - self.stale_links.get(h.id, set()):
            self.causes.append(Cause(self.t_agents, "stale", f"{h.id}<-"
                                     f"{'/'.join(map(str, sorted(fresh)))}"))
        if prev is not None and h.late_ticks > prev.late_ticks:
            self.causes.append(Cause(self.t_agents, "late",
                                     f"agent {h.id} +{h.late_ticks - prev.late_ticks}"))
        self.health[h.id] = h
        self.stale_links[h.id] = stale
        for lk in h.links:
            self.link_counts[(h.id, lk.neighbour)] = (lk.expected, lk.received, lk.dropped, 0)

    def on_alive(self, i: int, up: bool) -> None:
        if up and self.closing and i in self.gone:
            # the run is over: a token seen again is a copy another router still held (a mesh
            # of site routers shutting down), not an agent back
            return
        if up and i not in self.alive:
            self.alive.add(i)
            if i in self.gone:
                self.gone.discard(i)
                self.rejoined.append(i)
                self.event("join", f"agent {i} is back")
        elif not up and i in self.alive:
            self.alive.discard(i)
            self.gone.add(i)
            # Log at the swarm's clock before dropping i from it (the last agent to leave
            # would otherwise be logged at step 0).
            if self.closing:
                self.event("exit", f"agent {i} left (end of run)")
            elif self.last_step is not None and self.steps.get(i, -1) >= self.last_step:
                # it flew the run's last step: a recording that lags the agents is not yet
                # closing when they finish (149 of swarm-200's were read as deaths)
                self.event("exit", f"agent {i} left after the run's last step {self.last_step}")
            else:
                self.event("death", f"agent {i} liveliness token gone", "WARN")
            self.steps.pop(i, None)
            if self.live_positions is not None and i < len(self.live_positions):
                self.live_positions[i] = np.nan  # a dead agent is no obstacle

    def on_fault(self, kind: str, links: tuple[Edge, ...]) -> None:
        if kind == "cut":
            self.cut |= set(links)
        elif kind == "restore":
            self.cut -= set(links)
        elif kind == "clear":
            self.cut.clear()

    # --- frames ---
    def _ready(self, step: int) -> bool:
        got = self.pending.get(step, {})
        return all(i in got for i in self.agents) or self.clock_step >= step + self.lag

    def advance(self) -> int:
        """Emit every complete frame; returns how many."""
        if self.joins_late and self.next_step == 0:
            quorum = min(CLOCK_QUORUM, len(self.agents), max(len(self.alive), 1))
            waited = self.first_heard is not None and \
                self.clock() - self.first_heard >= QUORUM_WAIT_S
            if len(self.steps) < quorum and not (waited and self.steps):
                return 0
            # the steps before the swarm's clock went by before this monitor joined
            self.next_step = self.clock_step
            self.pending = {k: got for k, got in self.pending.items() if k >= self.next_step}
        count = 0
        while self.weights is not None and self.next_step <= self.max_step \
                and (self.last_step is None or self.next_step <= self.last_step) \
                and self._ready(self.next_step):
            self._frame(self.next_step, self.pending.pop(self.next_step, {}))
            self.next_step += 1
            count += 1
        return count

    def _frame(self, step: int, got: dict[int, np.ndarray]) -> None:
        t = step * self.dt
        n, d = self.formation.positions.shape
        z = np.full((n, d), np.nan)
        self.as_of.update(got)
        for i, zi in self.latest.items():
            z[i] = self.as_of[i] if i in self.as_of and self.steps.get(i, -1) > step else \
                self._held(i, zi, step)
        for i, zi in got.items():
            z[i] = zi
        agents = [i for i in self.agents if np.isfinite(z[i]).all()]
        if not agents:
            return
        target = np.full((n, d), np.nan)
        target[agents] = self._target(agents, z[agents], t)
        error = float(np.linalg.norm(z[agents] - target[agents]))
        self.last_error = error
        if self.history.add_error(step, t, error):
            self.event("unstable", f"t = {t:g}: tracking error {error:.3g} > "
                       f"{self.history.unstable['factor']:g}× its start: the swarm diverges "
                       "(a delay beyond the margin? see model.delay)", "ERROR", t)
        due = [k for k in self.approach if k <= step]
        closest = min((self.approach.pop(k) for k in due), default=None)
        if self.recorder is not None:
            shown = [i for i in range(n) if np.isfinite(z[i]).all() and
                     (i in self.alive or i in got)]
            failed = sorted(self.cut | self._stale_links())
            self.recorder.log_frame(step, t, z, shown, self.weights.edges, failed, target, error,
                                    self.attitudes, closest)

    def _held(self, i: int, zi: np.ndarray, step: int) -> np.ndarray:
        """Agent i's latest position ``zi`` (of step ``steps[i]`` ≤ ``step``) as of ``step``:
        moved by the velocity its frame carried over the ticks since (at ``rate``), at most
        `HOLD_MAX_S`, as the agents hold it (`agent.loops.async_values`)."""
        v = self.velocities.get(i)
        if v is None or not math.isfinite(self.rate) or step <= self.steps.get(i, step):
            return zi
        held = zi + v * min((step - self.steps[i]) / self.rate, HOLD_MAX_S)
        return held if np.isfinite(held).all() else zi

    def targets(self, agents: list[int], z: np.ndarray) -> np.ndarray:
        """The target of ``agents`` at rows ``z`` at the newest frame's time (`_target`)."""
        return self._target(agents, z, self.t)

    def _target(self, agents: list[int], z: np.ndarray, t: float) -> np.ndarray:
        """The target of the reported ``agents`` (rows of ``z``) at time t; any subset of the
        epoch's agents may have reported (the first frames, a watcher joining late, a crash).

        With leaders, the maneuver's A(t)P + b(t), whoever reported (not `tracking_error`, which
        wants followers among them); with ``fit_leaders`` the image of P under the affine map
        fitted to the reported leaders, once they affinely span R^D (fewer fix no unique map:
        a least-squares fit through one leader would turn the others off a translated P).
        Otherwise, and leaderless, the nearest affine image of P to all of them: a projection,
        defined even while fewer than D + 1 agents have reported."""
        pos = self.formation.positions[agents]
        if self.weights.leaders and not self.fit_leaders:
            return (self.maneuver or Maneuver.hold(self.formation.dim)).target(pos, t)
        lead = set(self.weights.leaders)
        leaders = [k for k, g in enumerate(agents) if g in lead]
        if leaders and affine_rank(pos[leaders]) == self.formation.dim + 1:
            return nearest_affine_image(z[leaders], pos[leaders], pos)
        return nearest_affine_image(z, pos)

    def _stale_links(self) -> set[Edge]:
        out = set()
        for i, h in self.health.items():
            for lk in h.links:
                j = lk.neighbour
                other = self.health.get(j)
                if lk.stale and other is not None and j in other.stale:
                    out.add(normalise_edge(i, j))
        return out

    def finish_links(self) -> None:
        """Per-link counts (both directions summed) from the newest counts of each direction:
        health reports during the run (so links of earlier epochs are kept), overridden by the
        agents' exit reports when given."""
        links: dict[Edge, LinkStats] = {}
        for (i, j), (sent, received, dropped, faulted) in sorted(self.link_counts.items()):
            s = links.setdefault(normalise_edge(i, j), LinkStats())
            s.sent += sent
            s.received += received
            s.dropped += dropped
            s.faulted += faulted
        self.history.links = links


class SwarmTap:
    """Zenoh subscriptions of the orchestrator on ``rs/<swarm>/**`` (polled). Ring channels:
    a full FIFO would block the sender, here the router hosted in this very process, so a
    flood would stall the whole swarm; a ring drops the oldest samples instead."""

    def __init__(self, session: Any, swarm: str, monitor: Monitor) -> None:
        import zenoh

        from rigidswarm.wire import keys

        self.monitor = monitor
        self.swarm = swarm
        n = monitor.formation.n
        self._subs = {
            "pos": session.declare_subscriber(keys.pos_all(swarm),
                                              zenoh.handlers.RingChannel(64 * n + 1024)),
            "weights": session.declare_subscriber(keys.weights(swarm),
                                                  zenoh.handlers.RingChannel(64)),
            "health": session.declare_subscriber(keys.health_all(swarm),
                                                 zenoh.handlers.RingChannel(16 * n + 256)),
        }
        self._alive = session.liveliness().declare_subscriber(
            keys.alive_all(swarm), zenoh.handlers.FifoChannel(1024), history=True)
        self._session = session
        self._kind_delete = zenoh.SampleKind.DELETE

    def query_weights(self, timeout: float = 2.0) -> None:
        from rigidswarm.wire import keys
        from rigidswarm.wire.codec import WireError
        from rigidswarm.wire.messages import Weights

        for reply in self._session.get(keys.weights(self.swarm), timeout=timeout):
            if reply.ok is not None:
                try:
                    self.monitor.on_weights(Weights.decode(reply.ok.payload.to_bytes(),
                                                           self.monitor.formation.n))
                except WireError as exc:
                    self.monitor.drop(f"weights:{exc.reason}")

    def poll(self) -> int:
        """Drain every channel (`wire.session.drained`: a flood cannot keep the caller from its
        stop check); returns the number of samples handled."""
        from rigidswarm.wire import keys
        from rigidswarm.wire.codec import WireError
        from rigidswarm.wire.messages import Health, Position, Weights, sender_of
        from rigidswarm.wire.session import drained

        m, n, dim = self.monitor, self.monitor.formation.n, self.monitor.formation.dim
        count = 0
        for s in drained(self._subs["weights"]):
            count += 1
            try:
                m.on_weights(Weights.decode(s.payload.to_bytes(), n))
            except WireError as exc:
                m.drop(f"weights:{exc.reason}")
        for s in drained(self._subs["pos"]):
            count += 1
            try:
                m.on_position(Position.decode(s.payload.to_bytes(), n, dim,
                                              sender_of(s.key_expr)))
            except WireError as exc:
                m.drop(f"pos:{exc.reason}")
        for s in drained(self._subs["health"]):
            count += 1
            try:
                m.on_health(Health.decode(s.payload.to_bytes(), n, sender_of(s.key_expr), dim))
            except WireError as exc:
                m.drop(f"health:{exc.reason}")
        for s in drained(self._alive):
            count += 1
            i = keys.last_id(str(s.key_expr))
            if i is not None and i < n:
                m.on_alive(i, s.kind != self._kind_delete)
        m.advance()
        return count

    def close(self) -> None:
        for sub in (*self._subs.values(), self._alive):
            sub.undeclare()


def wait_for(predicate: Any, tap: SwarmTap, timeout: float, stop: Any = None) -> bool:
    """Poll ``tap`` until ``predicate()`` holds (True) or ``timeout`` wall seconds pass."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        tap.poll()
        if predicate():
            return True
        if stop is not None and stop.is_set():
            return False
        time.sleep(0.01)
    return False
