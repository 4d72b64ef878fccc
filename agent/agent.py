"""One agent on an open Zenoh session: its state, what it hears and sends, and one step.

Agent i publishes z_i on ``rs/<swarm>/pos/i`` and hears its neighbours (`agent.links`); each
step it applies the law of `model.control` — ``afc_command`` then ``single_integrator_step``,
the functions the reference simulator's law is checked against — for the neighbours' values
the loop (`agent.loops`) hands it. Leaders do not run the law: they sit on the maneuver target
A(t) p*_l + b(t), with t = (k+1) dt in sync mode and the wall time since the start in async.

Weights: from a file (``weights_file``), or by query on ``rs/<swarm>/weights`` (retried,
bounded by ``wait_weights``) and then by subscription to new epochs (`agent.epochs`); an agent
that hears a neighbour on a newer epoch than its own asks again (it missed one). Faults
(``rs/<swarm>/faults``) and ``stop`` on ``rs/<swarm>/ctl`` arrive in inboxes checked once per
tick; nothing received can stop the loop but a stop.

With ``--verify`` each frame names the inputs of the step that produced it (`wire.inputs`) and
the agent checks its neighbours' steps (`agent.verifier`); ``--lie`` makes it lie
(`agent.lies`): it flies and publishes what the lie says, naming its inputs as before.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from typing import TYPE_CHECKING, Any

import zenoh

from rigidswarm.agent import loops
from rigidswarm.agent.config import AgentConfig
from rigidswarm.agent.drops import DropCounts
from rigidswarm.agent.epochs import (
    Epochs,
    check_maneuver,
    epoch_dt,
    epoch_gain,
    judge_weights,
    law_of,
)
from rigidswarm.agent.faults import FaultFilter
from rigidswarm.agent.links import Links
from rigidswarm.agent.outbox import EventTrigger, Outbox, WeightsQuery
from rigidswarm.agent.reporting import agent_report, process_age, process_cpu
from rigidswarm.model.control import (
    AfcLaw,
    Command,
    State,
    afc_command,
    single_integrator_step,
)
from rigidswarm.model.verify import SwarmLaw
from rigidswarm.wire import keys
from rigidswarm.wire.codec import WireError
from rigidswarm.wire.inputs import StepInputs
from rigidswarm.wire.messages import Control, Fault, Position, Weights
from rigidswarm.wire.report import AgentReport
from rigidswarm.wire.session import SessionError, log
from rigidswarm.wire.supervise import ORCHESTRATOR, LivelinessWatchdog

if TYPE_CHECKING:  # numpy (~14 MiB) loads only for a body, a maneuver, the default start or
    from rigidswarm.agent.body import BodyDriver  # the safety filter; ROS 2 only for a robot
    from rigidswarm.agent.guard import Guard
    from rigidswarm.agent.robot import PosePublisher, Robot
    from rigidswarm.agent.verifier import Verifier
    from rigidswarm.model.maneuver import Maneuver
    from rigidswarm.wire.ros2_node import Ros2Node


def inbox_handler(inbox: deque[Any]) -> zenoh.handlers.Callback:
    """A handler for rare messages that appends each sample to ``inbox`` in Zenoh's own thread
    (no Python thread per subscriber: ``indirect=False``); the loop checks it once per tick."""
    return zenoh.handlers.Callback(inbox.append, indirect=False)


class Agent:
    """The control loop of one agent on an open session (see the module docstring)."""

    def __init__(self, config: AgentConfig, session: zenoh.Session, stop: threading.Event):
        self.cfg = config
        self.session = session
        self.stop = stop
        self.name = f"agent {config.id}"
        self.drops = DropCounts()
        self.faults = FaultFilter(config.id, comm_range=config.comm_range)
        sw = config.swarm
        self.links = Links(session, sw, config.id, config.mode, config.rate, self.faults,
                           self.drops, config.body is not None and config.body.kind == "double")
        self.body: BodyDriver | None = None  # with --body, from the first epoch (agent.body)
        self.robot: Robot | None = None  # with --pose-from, at the start (agent.robot)
        self.ros2_node: Ros2Node | None = None  # --pose-from or --ros2-pose: /<swarm>/agent<i>
        self.ros2_pose: PosePublisher | None = None
        if config.pose_from is not None or config.ros2_pose:
            from rigidswarm.agent.robot import PosePublisher, agent_node

            self.ros2_node = agent_node(session, config)
            self.ros2_pose = PosePublisher(self.ros2_node) if config.ros2_pose else None
        self.v_prev: State | None = None  # sync: the body's shared velocity at step − 1
        self.last_advance: float | None = None  # monotonic time of the last body tick
        self.epochs = Epochs()
        self.weights_taken = b""  # the last weights message offered without a drop
        self.law: AfcLaw | None = None
        self.maneuver: Maneuver | None = None
        self.z: State | None = None
        self.z_prev: State | None = None
        self.step = 0
        self.ticks = 0
        self.late_ticks = 0
        self.health_t = -math.inf  # monotonic time of the last health message
        self.history: list[list[float]] = []
        self.epochs_seen: list[int] = []
        self.t_start_wall = time.time()
        self.stopped_by = ""
        self.startup: dict[str, float] = {}  # phase -> seconds since the process started
        self.flight_cpu0: float | None = None  # process CPU (s) at the first step
        self.phase: tuple[int, int] | None = None  # (slot, slots) of the grid ticks (async)
        self.token = session.liveliness().declare_token(keys.alive(sw, config.id))
        self.outbox = Outbox(session, sw, config.id)
        self.events = None if config.event_threshold is None else EventTrigger(
            config.event_threshold, config.heartbeat,  # async: frames on events
            predictive=config.body is None)  # a body's frames carry its velocity state
        self.query = WeightsQuery(session, sw)
        self.guard: Guard | None = None  # --min-distance: the safety filter (agent.guard)
        if config.min_distance is not None:
            from rigidswarm.agent.guard import Guard

            self.guard = Guard(session, sw, config.id, config.min_distance, config.body,
                               config.sensing_radius, config.stale_after, self.drops)
        # Rare messages: inboxes like the neighbours' (checked once per tick, no channel calls).
        self.weights_in: deque[Any] = deque(maxlen=4)
        self.faults_in: deque[Any] = deque(maxlen=256)
        self.ctl_in: deque[Any] = deque(maxlen=4)
        self.subs = [session.declare_subscriber(key, inbox_handler(inbox)) for key, inbox in (
            (keys.weights(sw), self.weights_in), (keys.faults(sw), self.faults_in),
            (keys.ctl(sw), self.ctl_in))]
        self.verifier: Verifier | None = None
        self.step_inputs: StepInputs | None = None  # --verify: what the last step used
        self.frozen: State | None = None  # --lie freeze: the state shown from then on
        if config.verify:
            from rigidswarm.agent.verifier import Verifier

            self.verifier = Verifier(session, sw, config.id, config.rate, self.faults, self.drops)
            self.links.tap = self.verifier.take
        self.watchdog = LivelinessWatchdog(session, keys.alive(sw, ORCHESTRATOR), stop) \
            if config.watch_orchestrator else None

    # ---- parameters of the current epoch --------------------------------------------------

    @property
    def weights(self) -> Weights | None:
        return self.epochs.current

    @property
    def gain(self) -> float:
        return epoch_gain(self.cfg, self.weights)

    @property
    def dt(self) -> float:
        return epoch_dt(self.cfg, self.weights)

    @property
    def is_leader(self) -> bool:
        return self.weights is not None and self.cfg.id in self.weights.leaders

    # ---- weights ----------------------------------------------------------------------------

    def take_weights(self, data: bytes) -> None:
        """Weights received: judged (`agent.epochs.judge_weights`), counted and logged when
        dropped, else offered as the next epoch; raises ValueError when this agent cannot fly.
        The designer re-announces its epoch every second: a copy of the last message taken
        changes nothing and is not decoded again (200 agents decoding and checking a 200-agent
        design each second took more than the 2 cores)."""
        if data == self.weights_taken:
            return
        verdict = judge_weights(data, self.cfg, self.weights, self.epochs.pending)
        if verdict.reason:
            self.drops[verdict.reason] += 1
        if verdict.fatal:
            raise ValueError(verdict.note)
        if verdict.note:
            log(self.name, verdict.note)
        w = verdict.weights
        if w is None:
            return
        if self.verifier is not None:
            self.verifier.weights(w)
        if why := self.epochs.offer(w, time.monotonic()):
            self.drops[why] += 1
            return
        self.weights_taken = data
        if self.epochs.pending is w and self.weights is not None:
            self.links.presubscribe(w.neighbours(self.cfg.id))

    def query_weights(self) -> None:
        """Ask the designer's queryable, retrying until ``wait_weights`` (bounded)."""
        deadline = time.monotonic() + self.cfg.wait_weights
        logged = False
        key = keys.weights(self.cfg.swarm)
        while self.epochs.pending is None and not self.stop.is_set():
            for reply in self.session.get(key, timeout=1.0):
                if reply.ok is not None:
                    self.take_weights(reply.ok.payload.to_bytes())
            self.poll_control()
            if self.epochs.pending is not None or self.stop.is_set():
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

    def maybe_switch(self) -> None:
        """At a step boundary: switch to the pending epoch when it is due (`Epochs.due`): new
        neighbour set, law, leaders, maneuver."""
        if self.epochs.due(self.cfg.mode, self.step, time.monotonic(), self.cfg.stale_after,
                           lambda w: self.links.heard_all(w.neighbours(self.cfg.id))) is None:
            return
        w = self.epochs.switch()
        new = w.neighbours(self.cfg.id)
        self.links.follow(new)
        self.maneuver = check_maneuver(w.maneuver, w.dim) if w.maneuver else self.maneuver
        self.law = law_of(w, self.cfg.id, self.gain, self.maneuver)
        if self.verifier is not None:
            self.verifier.follow(w)
        if self.cfg.body is not None and self.cfg.pose_from is None:  # a robot is not simulated
            from rigidswarm.agent.body import BodyDriver

            self.body = self.body or BodyDriver(self.cfg.body, w.dim)
            self.body.epoch(w, self.gain)
        if self.events is not None:
            self.events.scale(w.positions)
        if self.guard is not None:
            self.guard.epoch(self.dt)
            self.outbox.cell_size = self.guard.sensing.cell_size
        if w.t_start is not None and self.ticks == 0:  # flying: keep its clock (no jump)
            self.t_start_wall = w.t_start
        self.epochs_seen.append(w.epoch)
        log(self.name, f"epoch {w.epoch}: {len(new)} neighbours {sorted(new)}"
                       + (" (leader)" if self.is_leader else "") + f", step {self.step}")

    # ---- receiving --------------------------------------------------------------------------

    def poll_control(self) -> None:
        """Drain weights, faults and ctl (never raises on bad input)."""
        while self.weights_in:
            self.take_weights(self.weights_in.popleft().payload.to_bytes())
        n = self.weights.n if self.weights else None
        while self.faults_in:
            try:
                self.faults.apply(Fault.decode(self.faults_in.popleft().payload.to_bytes(),
                                               n_agents=n))
            except WireError as exc:
                self.drops[exc.reason] += 1
        if self.query.active:  # behind the swarm: ask again (`WeightsQuery`)
            for data in self.query.replies(time.monotonic()):
                self.take_weights(data)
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
        """Drain the neighbours' frames (`Links.poll`); note when one runs a newer epoch. With
        the safety filter, a follower (or a robot) also drains its cells (`agent.sensing`)."""
        w, now = self.weights, time.monotonic()
        if self.links.poll(w.n, w.dim, self.step, self.z, self.epochs.newest, now, time.time()):
            self.query.behind(now)
        if self.guard is not None and self.z is not None \
                and (not self.is_leader or self.robot is not None):  # a robot leader drives
            if not self.guard.sensing.subs:  # then after each step (`advance`)
                self.guard.sensing.follow(self.z)
            self.guard.sensing.poll(w.n, w.dim, now)
        if self.verifier is not None:
            self.verifier.poll(w.n, w.dim, now, SwarmLaw(self.gain, self.dt,
                                                          self.cfg.mode == "sync", self.maneuver))

    # ---- sending ------------------------------------------------------------------------------

    def publish(self) -> None:
        """The own frame at the current step (`Outbox.position`); the first one is logged."""
        sync, body = self.cfg.mode == "sync", self.body
        if body is None:
            z, z_prev = self.z, self.z_prev if sync else None
            lie, flood = self.cfg.lie, ()
            if lie is not None:
                if lie.kind == "freeze" and self.frozen is None and self.step >= lie.after:
                    self.frozen = z
                if lie.kind == "accuse" and self.verifier is not None:
                    self.verifier.accuse = self.step >= lie.after
                z, flood = lie.shown(z, self.step, self.frozen), lie.flood(z, self.step)
                z_prev = None if z_prev is None else lie.shown(z_prev, self.step - 1, self.frozen)
            rate = None if self.events is None else self.events.velocity  # the frame's vel
            for shown in (z, *flood):
                t = self.outbox.position(self.weights.epoch, shown, self.step, z_prev,
                                         velocity=rate, inputs=self.step_inputs)
                if self.verifier is not None:  # its neighbours' steps name the own frames too
                    self.verifier.store.add(Position(self.cfg.id, self.outbox.seq - 1, t,
                                                     self.weights.epoch, shown, self.step, z_prev,
                                                     self.outbox.inc, self.step_inputs))
        else:
            prev = sync and self.z_prev is not None
            self.outbox.position(self.weights.epoch, self.z, self.step,
                                 self.z_prev if prev else None, body.velocity,
                                 self.v_prev if prev and body.shares_velocity else None,
                                 body.attitude)
        if self.ros2_pose is not None:
            self.ros2_pose.publish(self.z, None if body is None else body.attitude)
        if self.events is not None:
            self.events.sent(self.event_value(), self.weights.epoch, time.monotonic())
        if self.outbox.seq == 1:
            self.mark("first_frame")
            ph = self.startup
            log(self.name, f"first frame on epoch {self.weights.epoch} {ph['first_frame']:.2f} s after "
                           "the process started: " + ", ".join(
                               f"{k} {v - prev:.2f}" for (k, v), prev in zip(
                                   ph.items(), (0.0, *ph.values()), strict=False)))

    def event_value(self) -> tuple[float, ...]:
        """What a neighbour's law takes of this agent: its position, and a body's velocity."""
        v = None if self.body is None else self.body.velocity
        return tuple(self.z) if v is None else (*self.z, *v)

    def publish_tick(self) -> None:
        """An async tick's frame: every tick, or when `EventTrigger.due` (``--event-threshold``;
        the ROS 2 pose still every tick)."""
        if self.events is None or self.events.due(self.event_value(), self.weights.epoch,
                                                  time.monotonic()):
            self.publish()
        elif self.ros2_pose is not None:
            self.ros2_pose.publish(self.z, None if self.body is None else self.body.attitude)

    def mark(self, phase: str) -> None:
        """Record that start-up ``phase`` ended now (`process_age`; for the report and log)."""
        age = process_age()
        if age is not None:
            self.startup[phase] = age

    def tick_health(self) -> None:
        """Publish link health when ``health_period`` has passed since the last time."""
        now = time.monotonic()
        if now - self.health_t < self.cfg.health_period:
            return
        self.health_t = now
        self.outbox.health(self.weights.epoch, self.step, self.cfg.mode, self.z,
                           self.links.health(now, self.step, self.cfg.stale_after),
                           dict(self.drops), self.ticks, self.late_ticks,
                           self.t_start_wall if self.cfg.mode == "async" and self.ticks else None)

    # ---- the step ---------------------------------------------------------------------------

    def law_time(self) -> float:
        """The time of the state the next step produces: t_{k+1} = (k+1) dt in sync mode, the
        wall time since the start in async mode (a leader's maneuver time)."""
        if self.cfg.mode == "sync":
            return (self.step + 1) * self.dt
        return time.time() - self.t_start_wall

    def advance(self, values: dict[int, State]) -> None:
        """z(k) → z(k+1) from the neighbours' values used this step (`model.control`; with a
        body, `agent.body.BodyDriver.advance` over `body_tick` seconds; a robot,
        `agent.robot.Robot.steer` from its newest pose)."""
        self.z_prev = self.z
        guard = self.guard if self.law.leader is None else None  # a leader is placed
        t = self.law_time()
        if self.verifier is not None:
            self.step_inputs = self.inputs_of(values, t)
        if self.robot is not None:
            # a holonomic robot is a single integrator, filtered alike; a robot leader too, as
            # it drives to its target instead of being placed
            guard = self.guard
            self.robot.poll()
            self.z = self.robot.z
            u = self.robot.velocity(afc_command(self.z, values, self.law, t), self.gain)
            self.robot.steer(self._filtered(guard, Command(u)).velocity)
        elif self.body is None:
            command = self._filtered(guard, afc_command(self.z, values, self.law, t))
            self.z = single_integrator_step(self.z, command, self.dt)
            if self.cfg.lie is not None:
                self.z = self.cfg.lie.flown(self.z_prev, self.z, self.step + 1)
        else:
            self.v_prev = self.body.velocity
            body = self.body
            shape = None if guard is None else lambda u: guard.filter(
                u, body.position, body.own_velocity, body.heading, self.weights.leaders)
            body.advance(values, self.law, t, self.body_tick(), shape)
            self.z = self.body.position
        self.step += 1
        if guard is not None:
            guard.sensing.follow(self.z)
        if self.cfg.history:
            self.history.append([time.time(), self.step, *self.z])

    def inputs_of(self, values: dict[int, State], t: float) -> StepInputs | None:
        """What the step from the current state with neighbour ``values`` at law time ``t``
        uses (`wire.inputs`): the epoch, t, the last own frame (it carries the current state)
        and each value's frame; None when a value's frame is not known (no claim is better
        than a wrong one)."""
        nbs, sync, uses = self.links.neighbours, self.cfg.mode == "sync", []
        for j in sorted(values):
            ref = nbs[j].refs.get(self.step) if sync else nbs[j].latest_ref
            if ref is None:
                return None
            uses.append(ref)
        return StepInputs(self.weights.epoch, t, self.outbox.seq - 1 if self.outbox.seq else None,
                          tuple(uses))

    def _filtered(self, guard: Guard | None, command: Command) -> Command:
        """A single integrator's velocity command through the safety filter at z (unchanged
        without one)."""
        if guard is None:
            return command
        return Command(tuple(guard.filter(command.velocity, self.z, None, None,
                                          self.weights.leaders).tolist()))

    def body_tick(self) -> float:
        """A body's tick (s): sync, the epoch's dt; async, the wall-clock time since the last
        tick (the period for the first), at most `agent.body.MAX_TICK_PERIODS` periods."""
        if self.cfg.mode == "sync":
            return self.dt
        from rigidswarm.agent.body import MAX_TICK_PERIODS

        now, period = time.monotonic(), 1.0 / self.cfg.rate
        last, self.last_advance = self.last_advance, now
        return period if last is None else min(now - last, MAX_TICK_PERIODS * period)

    def initial_state(self) -> State:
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

    # ---- the run ----------------------------------------------------------------------------

    def done(self, t0: float) -> bool:
        if self.stop.is_set():
            return True
        if self.cfg.steps is not None and self.step >= self.cfg.steps:
            return True
        return self.cfg.duration is not None and time.monotonic() - t0 >= self.cfg.duration

    def run(self, weights: Weights | None = None) -> AgentReport:
        """Run with ``weights`` (standalone, from a file) or the designer's (query)."""
        if weights is not None:
            self.epochs.offer(weights, time.monotonic())
        else:
            self.query_weights()
        self.mark("weights")
        if self.stop.is_set():
            return agent_report(self, 0.0)
        self.maybe_switch()
        if self.cfg.pose_from is not None:
            try:
                return self.fly_robot()
            finally:
                if self.robot is not None:
                    self.robot.close()
                self.ros2_node.close()
        self.z = self.initial_state()
        if self.law.leader is not None:
            self.z = self.law.leader.target(0.0)
        if self.body is not None:
            self.body.start(self.z, self.cfg.heading)
            if self.law.leader is not None:
                self.body.advance({}, self.law, 0.0, 0.0)  # placed: moving with its maneuver
            self.z = self.body.position
        if self.cfg.history:
            self.history.append([time.time(), 0, *self.z])
        t0 = self.take_off()
        try:
            if self.cfg.mode == "sync":
                loops.run_sync(self, t0)
            else:
                loops.run_async(self)
        finally:
            if self.ros2_node is not None:
                self.ros2_node.close()
        return agent_report(self, time.monotonic() - t0)

    def take_off(self) -> float:
        """Mark the first step: the health clock and the process CPU start here (the report's
        ``elapsed_s`` and ``flight_cpu_s``); returns its monotonic time."""
        self.health_t = time.monotonic()
        self.flight_cpu0 = process_cpu()
        return self.health_t

    def fly_robot(self) -> AgentReport:
        """Fly the robot of ``--pose-from`` from its first pose (waited for up to
        `agent.robot.FIRST_POSE_WAIT_S` s, or ``start_wait`` if longer), async."""
        from rigidswarm.agent.robot import FIRST_POSE_WAIT_S, Robot

        self.robot = Robot(self.ros2_node, self.cfg, self.weights.dim)
        z = self.robot.wait_pose(max(self.cfg.start_wait, FIRST_POSE_WAIT_S), self.stop)
        if z is None:
            return agent_report(self, 0.0)
        self.z = z
        self.mark("pose")
        if self.cfg.history:
            self.history.append([time.time(), 0, *self.z])
        t0 = self.take_off()
        loops.run_async(self)
        return agent_report(self, time.monotonic() - t0)
