"""The designer service's policy: every decision the service makes, as a pure state machine.

The Zenoh shell (`designer.service.run_service`) decodes what arrives and hands it in as
events, each with ``now`` (its monotonic clock); `ServicePolicy.tick` returns the actions to
carry out (`Publish` a weights frame, `Log` a line, `Stop`). Nothing here opens a session,
reads a clock or sleeps, so every behaviour below is a unit test (tests/test_service_policy.py).

Events: `on_health` (an agent's health report), `on_fault` (a cut or restore on ``faults``),
`on_token` (an agent's liveliness token up or gone), `on_router` (the client session has a
router, asked only while `watching_router`), `on_ctl` (a swarm-wide command), `on_weights_seen`
(a weights frame on the wire, ours or not), `on_bad` (a frame that did not decode),
`on_design_reply` (the reply a design query gets), `adopt` (a design query asks to publish
its design; returns the epoch number), `on_position` (an agent's position frame, kept for
re-checks) and `on_evidence` (an agent reports a neighbour's step as a lie).

The decisions:

- **Epochs.** The first epoch is designed from the formation (`SwarmDesigner.start`), or taken
  from a file, or *resumed*: a designer restarted with the weights frame the swarm flies
  (``ServiceConfig.resume``) announces that same frame and publishes epoch k + 1 only when the
  dead links or gone agents it was told of touch it (a new epoch with the same content made
  every agent switch for nothing). Each new epoch is logged with what changed; the current one
  is announced again every ``announce_s`` (an agent that missed it catches up).
- **Links.** A link is dead when both ends report it stale for ``stale_after`` s (`LinkWatch`),
  when a cut of it is reported, or when it is longer than the radio range where the swarm is;
  a link an epoch adds is not judged for ``new_link_grace`` s (its ends subscribe to each other
  only when they switch: under load a new link was judged dead 0.5 s after the switch and cost
  two extra epochs). A stale- or range-dead link comes back after its hold-down (`HoldDown`).
- **Agents.** A token that goes is an agent gone (re-designed without it, leaders promoted when
  needed), for a client designer only if its router link stayed up (`TokensGone`: a router
  restart takes every token with it). A token that comes back re-joins its agent.
- **Newer epochs.** A foreign epoch on ``weights`` (a forged one, a dead designer's) makes the
  count continue above it; so does an agent's health on a newer epoch (a designer restarted
  by hand, without ``--first-epoch``), once the liveliness history has come: then the agents
  with no token (they died before this designer came) are designed out.
- **Sync switch step.** With ``sync_margin_steps``, a new epoch switches at the median of the
  steps the agents reported, plus one, plus the margin (the median: one forged report must not
  move it). Async: the median of the agents' maneuver origins is announced as ``t_start``, so
  an agent restarted mid-run resumes the maneuver where the swarm is.
- **Stop.** A ``stop`` on ``ctl`` ends the swarm's run: the departing tokens are not deaths, no
  epoch follows, and the service stops too (``ctl`` is addressed to every process).
- **Design queries.** A refused query is counted and logged; a published one becomes the next
  epoch if it is a valid stress of the swarm's formation (`designer.queries.publishable`).
- **Evidence, not votes.** With ``ServiceConfig.verify`` (the swarm's `SwarmLaw`), a reported
  lie is re-checked by `model.verify.verify_step` on the designer's *own* copies of the frames
  (the last ``frames_kept`` of each agent) and the epochs it published. A confirmed liar is
  isolated: designed out as for a death (a leader is replaced by promotion), and its token and
  health no longer count. An accusation whose step verifies, or whose frames differ from those
  the designer heard (forged evidence), is refuted: nothing changes and the accuser is
  reported (``refuted``). Evidence the designer cannot re-check (a frame it did not hear, an
  epoch it does not hold) is unconfirmed: logged, nothing changes. One accusation never
  counts as a vote: a liar is isolated on a step anyone can recompute, or not at all.
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from rigidswarm.designer.problem import DesignError, DesignParams
from rigidswarm.designer.queries import publishable
from rigidswarm.designer.swarm import Epoch, SwarmDesigner, flown_design, rate_of
from rigidswarm.designer.watch import LIVELINESS_S, HoldDown, LinkWatch, TokensGone
from rigidswarm.model.formations import Formation, FormationError
from rigidswarm.model.stress import StressDesign
from rigidswarm.model.verify import OK, VIOLATION, Evidence, FrameKey, SwarmLaw, frame_key, verify_step
from rigidswarm.wire.edges import Edge
from rigidswarm.wire.messages import Control, DesignReply, Fault, Health, Position, Weights
from rigidswarm.wire.ordering import epoch_plausible

# A link an epoch adds is not judged stale for this long after the epoch is published: its ends
# subscribe to each other when they switch (sync: at the switch step), then wait for a frame.
NEW_LINK_GRACE_S = 2.0


@dataclass(frozen=True)
class ServiceConfig:
    """What one designer service serves: the swarm, its formation and design parameters (the
    radio range is ``params.max_range``), how it heals, and how it starts."""

    swarm: str
    formation: Formation
    params: DesignParams = field(default_factory=DesignParams)
    redesign: bool = True
    redesign_mode: str = "minimal"  # `designer.problem.REDESIGN_MODES`
    stale_after: float = 0.5
    maneuver: dict[str, Any] | None = None
    gain: float | None = None
    dt: float | None = None
    sync_margin_steps: int | None = None  # sync mode: switch this many steps after the median
    initial: StressDesign | None = None
    first_epoch: int = 0
    resume: Weights | None = None  # the frame the swarm flies (a restarted designer goes on)
    dead_links: tuple[Edge, ...] = ()  # links known to be cut at start (a restarted designer)
    gone_agents: tuple[int, ...] = ()  # agents known gone at start (a restarted designer)
    parent_pid: int | None = None  # stop when this process is gone (no orphan designer)
    poll_s: float = 0.005
    announce_s: float = 1.0  # re-publish the current epoch this often (late or flooded agents)
    hold_down: float = 3.0  # a stale-dead link is a candidate again after this (doubling)
    new_link_grace: float = NEW_LINK_GRACE_S
    verify: SwarmLaw | None = None  # re-check reported lies with this law (None: not judged)
    frames_kept: int = 256  # position frames kept per agent for re-checks (~5 s at 50 Hz)
    epochs_kept: int = 16  # published epochs kept for re-checks
    last_step: int | None = None  # the run's last step: once the agents' median reaches it,
    # the agents finishing their spare steps are leaving, not dying (no more re-designs)


@dataclass(frozen=True)
class Publish:
    """Put ``weights`` on ``rs/<swarm>/weights``: a new epoch, or the current one again."""

    weights: Weights


@dataclass(frozen=True)
class Log:
    """Write ``text`` to the service's log (stderr)."""

    text: str


@dataclass(frozen=True)
class Stop:
    """End the service (close the session, exit 0)."""

    reason: str


Action = Publish | Log | Stop


def weights_message(cfg: ServiceConfig, epoch: Epoch, switch_step: int | None,
                    t_start: float | None = None, isolated: tuple[int, ...] = ()) -> Weights:
    """The weights frame of ``epoch``: its links, the leaders among its agents, the target P,
    the maneuver, gain and dt the agents fly, the sync switch step, the async ``t_start`` and
    the agents ``isolated`` as liars (so that a designer resuming this frame keeps them out)."""
    d = epoch.design
    return Weights(
        epoch=epoch.number, n=cfg.formation.n, dim=cfg.formation.dim,
        edges=tuple((i, j, float(w)) for (i, j), w in zip(d.edges, d.weights, strict=True)),
        leaders=tuple(i for i in d.formation.leaders if i in epoch.agents),
        positions=tuple(tuple(float(x) for x in p) for p in cfg.formation.positions),
        maneuver=cfg.maneuver, gain=cfg.gain, dt=cfg.dt, switch_step=switch_step,
        t_start=t_start, name=cfg.formation.name, method=d.method, isolated=isolated,
    )


class ServicePolicy:
    """The designer service's decisions (module doc). Construct it (the first design is solved
    here, before any query can wait on it), feed it events, call `tick` every loop turn and
    carry out the actions it returns; ``weights`` is the frame a weights query gets."""

    def __init__(self, cfg: ServiceConfig, client: bool = False) -> None:
        self.cfg = cfg
        self.client = client  # a Zenoh client: a token may go with the router link
        self.swarm = SwarmDesigner(cfg.formation, cfg.params, cfg.redesign, mode=cfg.redesign_mode)
        self._outbox: list[Action] = []
        epoch, resumed = self._first_epoch()
        self.weights: Weights = resumed or weights_message(cfg, epoch, None)
        self.watch = LinkWatch(cfg.stale_after)
        self.hold = HoldDown(cfg.hold_down)
        self.tokens = TokensGone()
        self.steps: dict[int, int] = {}  # the latest step each agent reported in its health
        self.origins: dict[int, float] = {}  # async: each agent's maneuver origin (health.t0)
        self.seen_alive: set[int] = set()
        self.live: set[int] = set()  # agents whose token is up now
        self.router_up = True
        self.resume_above: int | None = None  # an agent's health showed this newer epoch
        self.stopped: str | None = None
        self.bad = 0
        self.t_ready: float | None = None
        self.announced = 0.0
        self._last_edges, self._last_rate = epoch.design.edges, rate_of(epoch.design, epoch.agents)
        self.heard: dict[FrameKey, Position] = {}  # the designer's own copies, for re-checks
        self._heard_order: dict[int, deque[FrameKey]] = {}
        self.epochs: dict[int, Weights] = {self.weights.epoch: self.weights}
        # confirmed liars, with the violation; those of a resumed frame stay out
        self.isolated: dict[int, str] = {i: "isolated in the frame this designer resumed"
                                         for i in self.weights.isolated}
        self.refuted: Counter[int] = Counter()  # refuted accusations per accuser
        self.unconfirmed = 0

    def _first_epoch(self) -> tuple[Epoch, Weights | None]:
        """The first epoch, and the frame it resumes (None: designed here)."""
        cfg, swarm = self.cfg, self.swarm
        if cfg.maneuver and swarm.max_range is not None:
            from rigidswarm.model.maneuver import Maneuver

            swarm.destination = Maneuver.from_dict(cfg.maneuver).target(cfg.formation.positions,
                                                                        float("inf"))
        w, number = cfg.resume, cfg.first_epoch
        if w is not None:
            try:
                flown = flown_design(cfg.formation, w.edges, w.leaders, w.method)
            except (DesignError, FormationError) as exc:
                self._log(f"the frame to resume (epoch {w.epoch}) is {exc}: designing above it")
                w, number = None, w.epoch + 1
            else:
                epoch = swarm.resume(flown, w.epoch, cfg.dead_links, cfg.gone_agents)
        if w is None:
            epoch = swarm.start(cfg.initial, number, cfg.dead_links, cfg.gone_agents)
            if set(epoch.agents) & set(cfg.gone_agents):
                self._log(f"agents {list(cfg.gone_agents)} are gone, but no design holds the "
                          "others: designing over every agent")
        if cfg.redesign and cfg.redesign_mode == "minimal":
            from rigidswarm.designer.healing import support_rate

            # The heal's rate SDP once now (its imports take seconds on a busy machine), not at
            # the first heal, and before any query can wait on it.
            support_rate(cfg.formation.positions, epoch.design.edges)
        self._log(f"epoch {epoch.number} ({'designed' if w is None else 'resumed'}): "
                  f"{epoch.design.n_edges} edges, rate {rate_of(epoch.design, epoch.agents):.4f} "
                  f"({cfg.formation.name}, N = {cfg.formation.n})")
        return epoch, w

    # --- events ----------------------------------------------------------------------------

    def on_health(self, h: Health, now: float) -> None:
        """An agent's health report: its step, epoch, position, maneuver origin and the
        staleness of each link it listens to."""
        if self.stopped or h.id in self.isolated:
            return
        self.steps[h.id] = h.step
        if self.cfg.last_step is not None and h.step >= self.cfg.last_step and np.median(
                [self.steps.get(i, 0) for i in self.live | {h.id}]) >= self.cfg.last_step:
            self._finish(f"the agents reached the run's last step ({self.cfg.last_step})",
                         stop_service=False)  # the orchestrator stops it: no restart wanted
            return
        if epoch_plausible(h.epoch, max(self.weights.epoch, self.resume_above or 0)):
            self.resume_above = h.epoch  # the swarm flew under a designer before this one
        if h.t_start is not None and h.id not in self.origins:
            self.origins[h.id] = h.t_start
            self.weights = replace(self.weights,
                                   t_start=float(np.median(list(self.origins.values()))))
        self.swarm.reported[h.id] = h.position
        stale = {lk.neighbour: lk.stale for lk in h.links}
        self.watch.report(h.id, stale, now)
        self.hold.report(h.id, stale, now)

    def on_fault(self, f: Fault, now: float) -> None:
        """A link fault the orchestrator announced: a cut kills the links at once, a restore
        makes them candidates again."""
        if self.stopped:
            return
        for link in f.links:
            if f.action == "cut":
                self.swarm.link_dead(link, "cut reported")
            elif f.action == "restore":
                self.swarm.link_restored(link)
                self.watch.forget({link})

    def on_token(self, agent: int, present: bool, now: float) -> None:
        """Agent ``agent``'s liveliness token came (``present``) or went."""
        if self.stopped or not 0 <= agent < self.cfg.formation.n or agent in self.isolated:
            return
        if present:
            self.live.add(agent)
            self.seen_alive.add(agent)
            self.swarm.agent_joined(agent)
            return
        self.live.discard(agent)
        if self._finished(agent):
            self._finish(f"agent {agent} finished the run's last step ({self.cfg.last_step})",
                         stop_service=False)
            return
        if agent in self.seen_alive:
            if self.client:
                self.tokens.vanished(agent, now)  # weighed in `tick`: the router may have gone
            else:
                self.swarm.agent_left(agent)

    @property
    def watching_router(self) -> bool:
        """Should the shell tell `on_router` whether its session has a router?"""
        return self.tokens.watching

    def on_router(self, up: bool) -> None:
        self.router_up = up

    def on_ctl(self, c: Control, now: float) -> None:
        """A swarm-wide command: ``stop`` ends the run, and this service with it."""
        if c.command == "stop" and not self.stopped:
            self._finish("stop on ctl", stop_service=True)

    def _finished(self, agent: int) -> bool:
        """Whether agent ``agent``, leaving, finished the run: it reported the last step and the
        live agents' median is within 10 % of it (async agents count their steps from their own
        start, which a paced start of 200 spreads over seconds; one forged report mid-run is
        not the run's end)."""
        last = self.cfg.last_step
        return last is not None and self.steps.get(agent, -1) >= last and \
            np.median([self.steps.get(i, 0) for i in self.live | {agent}]) >= 0.9 * last

    def _finish(self, why: str, stop_service: bool) -> None:
        """The swarm's run ends: no more epochs (the agents leaving are no deaths), and the
        service stops if ``stop_service``."""
        self.stopped = why
        self._log(f"{why}: the swarm's run ends; epoch {self.weights.epoch} is the last, the "
                  "agents leaving are no deaths")
        if stop_service:
            self._outbox.append(Stop(why))

    def on_weights_seen(self, w: Weights, now: float) -> None:
        """A weights frame on the wire: an epoch newer than ours is not this designer's."""
        if not self.stopped and epoch_plausible(w.epoch, self.weights.epoch):
            self._continue_above(w.epoch, f"foreign epoch {w.epoch} on weights", now)

    def on_position(self, p: Position, now: float) -> None:
        """Agent ``p.id``'s position frame, kept (the last ``frames_kept`` per agent) as this
        designer heard it: the copies evidence is re-checked on."""
        if self.cfg.verify is None:
            return
        order = self._heard_order.setdefault(p.id, deque())
        key = frame_key(p)
        if key in self.heard:
            return
        self.heard[key] = p
        order.append(key)
        if len(order) > self.cfg.frames_kept:
            del self.heard[order.popleft()]

    def on_evidence(self, ev: Evidence, now: float) -> None:
        """Agent ``ev.accuser`` reports the step to ``ev.claim`` as a lie: re-check it on the
        designer's own copies (module doc, "Evidence, not votes")."""
        accused, law = ev.claim.id, self.cfg.verify
        if self.stopped or law is None or accused in self.isolated:
            return
        who = f"agent {ev.accuser}'s evidence against agent {accused} (frame seq {ev.claim.seq})"
        forged = [f for f in (ev.claim, *ev.frames)
                  if (own := self.heard.get(frame_key(f))) is not None and own != f]
        claim = self.heard.get(frame_key(ev.claim))
        if forged:
            self._refute(ev.accuser, f"{who}: frames {[(f.id, f.seq) for f in forged]} differ "
                                     "from those the designer heard")
            return
        if claim is None or claim.inputs is None:
            self._unconfirmed(f"{who}: the designer did not hear that frame")
            return
        v = verify_step(claim, self.heard, self.epochs.get(claim.inputs.epoch), law)
        if v.status == OK:
            self._refute(ev.accuser, f"{who}: the step verifies")
        elif v.status == VIOLATION:
            self.isolated[accused] = f"{v.reason}: {v.detail}"
            self.live.discard(accused)
            self.swarm.agent_left(accused)
            self._log(f"agent {accused} isolated: its step to seq {claim.seq} breaks the law "
                      f"({v.reason}: {v.detail}), reported by agent {ev.accuser} and re-checked")
        else:
            self._unconfirmed(f"{who}: cannot re-check ({v.detail})")

    def _refute(self, accuser: int, why: str) -> None:
        """A refuted accusation: nothing changes, the accuser is reported (logged at its 1st,
        2nd, 4th, 8th … refutation: a flood of them cannot flood the log)."""
        self.refuted[accuser] += 1
        n = self.refuted[accuser]
        if n & (n - 1) == 0:
            self._log(f"false accusation #{n} by agent {accuser} refuted, nothing changes: {why}")

    def _unconfirmed(self, why: str) -> None:
        self.unconfirmed += 1
        if self.unconfirmed & (self.unconfirmed - 1) == 0:
            self._log(f"unconfirmed evidence #{self.unconfirmed}, nothing changes: {why}")

    def on_bad(self) -> None:
        """A frame that did not decode (dropped and counted)."""
        self.bad += 1

    def on_design_reply(self, reply: DesignReply) -> None:
        """The reply a design query gets: a refusal is counted and logged."""
        if not reply.ok:
            self.bad += 1
            self._log(f"design query refused ({self.bad} so far): {reply.error}")

    def adopt(self, design: StressDesign, now: float) -> int:
        """A design query's design for this swarm's full configuration, as the next epoch;
        its number, or a DesignError (not a valid stress of the swarm's formation)."""
        epoch = self.swarm.epoch
        assert epoch is not None
        if self.stopped:
            raise DesignError("the swarm's run has stopped: nothing to publish to")
        new = Epoch(epoch.number + 1, publishable(design, self.cfg.formation),
                    tuple(range(self.cfg.formation.n)), (), "published by a design query")
        self.swarm.epoch = new
        self._publish(new, now)
        return new.number

    # --- time ------------------------------------------------------------------------------

    def tick(self, now: float) -> list[Action]:
        """Decide what ``now`` calls for (the first tick announces epoch and readiness)."""
        if self.t_ready is None:
            self.t_ready = self.announced = now
            self._outbox += [Publish(self.weights), Log("ready")]
        if not self.stopped:
            self._tokens_gone(now)
            self._resume_above(now)
            self._links(now)
            self._update(now)
            if now - self.announced >= self.cfg.announce_s:
                self._outbox.append(Publish(self.weights))
                self.announced = now
        out, self._outbox = self._outbox, []
        return out

    def _tokens_gone(self, now: float) -> None:
        """A client's tokens gone for TOKEN_GRACE_S with its router up are agents gone."""
        if self.tokens.watching:
            gone, notes = self.tokens.left(now, self.router_up, self.live)
            for text in notes:
                self._log(text)
            for i in gone:
                self.swarm.agent_left(i)

    def _resume_above(self, now: float) -> None:
        """Restarted by hand (no --first-epoch): the agents fly an epoch of a designer before
        us, and those without a token (the history has come by now) died before we came: we
        would never see their tokens go."""
        assert self.t_ready is not None
        if self.resume_above is None or now - self.t_ready < LIVELINESS_S:
            return
        above, self.resume_above = self.resume_above, None
        gone = sorted(self.swarm.agents - self.live)
        self._log(f"the agents fly epoch {above}, newer than ours: resuming above it"
                  f"{f' without agents {gone} (no token)' if gone else ''}")
        for i in gone:
            self.swarm.agent_left(i)
        epoch = self.swarm.epoch
        assert epoch is not None
        self.swarm.epoch = replace(epoch, number=above)  # re-designs go above it
        new = self.swarm.update() if gone else None
        if new is not None:
            self._publish(new, now)
        else:
            self._continue_above(above, f"the agents fly epoch {above}", now)

    def _links(self, now: float) -> None:
        swarm = self.swarm
        for link in self.watch.dead(now):
            if link[0] in swarm.agents and link[1] in swarm.agents \
                    and link not in swarm.dead_links:
                swarm.link_dead(link, f"stale on both ends for {self.cfg.stale_after:g} s")
                self.hold.died(link, now)
        before = set(swarm.dead_links)
        swarm.check_range()
        # A link dead by the range comes back as a stale-dead one does (one report of a
        # far-off position used to kill links for good), once within the range again.
        for link in swarm.dead_links - before:
            self.hold.died(link, now)
        self.watch.forget(swarm.dead_links)
        for link in self.hold.due(now):
            if swarm.beyond_range([link]):
                self.hold.died(link, now)
            else:
                swarm.link_restored(link, f"both ends fresh for {self.hold.hold[link]:g} s")

    def _update(self, now: float) -> None:
        new = self.swarm.update()
        for text in self.swarm.notes:
            self._log(text)
        self.swarm.notes.clear()
        if new is not None:
            self._publish(new, now)
        elif self.swarm.refusal:
            self._log(self.swarm.refusal)
            self.swarm.refusal = ""

    def _continue_above(self, foreign: int, why: str, now: float) -> None:
        """Agents may fly ``foreign``, an epoch this designer did not make: re-publish the
        current design above it, or they would ignore every epoch of ours up to it."""
        epoch = self.swarm.epoch
        assert epoch is not None
        self._log(f"{why}: re-publishing epoch {epoch.number} as {foreign + 1}")
        self.swarm.epoch = replace(epoch, number=foreign + 1,
                                   reason=f"continuing above foreign epoch {foreign}")
        self._publish(self.swarm.epoch, now)

    def _publish(self, new: Epoch, now: float) -> None:
        """Publish ``new``: its frame (switch step in sync mode), its log line, and the grace
        of the links it adds."""
        switch = None
        if self.cfg.sync_margin_steps is not None and self.steps:
            # The median: one forged health report must not move the switch step.
            switch = int(np.median(list(self.steps.values()))) + 1 + self.cfg.sync_margin_steps
        self.weights = weights_message(self.cfg, new, switch, self.weights.t_start,
                                       tuple(sorted(self.isolated)))
        self.epochs[new.number] = self.weights
        while len(self.epochs) > self.cfg.epochs_kept:
            del self.epochs[min(self.epochs)]
        self._outbox.append(Publish(self.weights))
        self.announced = now
        d = new.design
        rate = rate_of(d, new.agents)
        added = sorted(set(d.edges) - set(self._last_edges))
        removed = sorted(set(self._last_edges) - set(d.edges))
        self.watch.grace(set(added), now + self.cfg.new_link_grace)
        self._log(f"epoch {new.number}: {d.n_edges} edges (removed {removed}, added {added}), "
                  f"rate {self._last_rate:.4f} -> {rate:.4f}, agents {list(new.agents)}, leaders "
                  f"{list(d.formation.leaders)}, dead links {list(new.dead_links)} ({new.reason})")
        self._last_edges, self._last_rate = d.edges, rate

    def _log(self, text: str) -> None:
        self._outbox.append(Log(text))

