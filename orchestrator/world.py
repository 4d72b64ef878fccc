"""`rigidswarm world`: N simulated robots that speak only ROS 2 (poses out, velocity commands in),
the stand-in for a fleet the agents fly with ``--pose-from`` / ``--command-to`` (`agent.robot`).

Robot i is ROS 2 node ``/<name><i>`` on the world's Zenoh session (`wire.ros2_node`): it
publishes geometry_msgs/PoseStamped on ``/<name><i>/pose`` (frame ``world``, stamped with the
wall-clock time its state describes) and takes geometry_msgs/Twist on ``/<name><i>/cmd_vel``.
Every tick of ``dt`` s (real time since the last, at most `MAX_TICK_PERIODS` periods) the world
steps all N bodies at once with the model the simulator uses (`model.bodies`), within the body's
limits:

- ``single`` (holonomic: a Crazyflie under a velocity controller, an omni base): the Twist's
  linear part is the velocity, u_i = (linear.x, linear.y[, linear.z]);
- ``unicycle`` (a TurtleBot): (v, ω) = (linear.x, angular.z) in the robot's frame, given to
  `model.bodies.unicycle` as the look-ahead velocity u = v e_θ + ℓ ω e_⊥, which that model maps
  back to exactly (v, ω) (U1); its pose is the axle centre and its yaw.

A robot whose newest Twist is older than ``command_timeout`` s (or that never had one) stops,
as real robots' command watchdogs do. A Twist that does not decode is dropped and counted
(`Ros2Subscription.drops`). SIGINT/SIGTERM end the loop within one tick; the nodes leave the
graph and ``report`` (JSON: ticks, each robot's final state, commands heard and dropped,
ticks stopped by the watchdog, the robots' true closest approach over the ticks' motion) is
written.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rigidswarm.model.bodies import BodySpec, make_body
from rigidswarm.model.bodies.base import Body
from rigidswarm.model.safety_swarm import closest_along_step
from rigidswarm.wire.ros2_cdr import PoseStamped, Twist
from rigidswarm.wire.ros2_keys import check_node_name
from rigidswarm.wire.ros2_node import Ros2Node, Ros2Publisher, Ros2Subscription
from rigidswarm.wire.ros2_qos import Qos
from rigidswarm.wire.session import SessionError, ZenohOptions, log, open_session, stop_on_signals
from rigidswarm.wire.supervise import die_with_parent

WORLD_KINDS = ("single", "unicycle")
MAX_TICK_PERIODS = 3.0  # a tick integrates at most this many periods of wall time
COMMAND_DEPTH = 8


@dataclass(frozen=True)
class WorldConfig:
    """What `main` simulates: robots starting with their formation points at ``positions``
    (N rows of D coordinates; a unicycle's look-ahead point, facing ``headings`` rad), of body
    ``body`` (single or unicycle), stepped at ``rate`` Hz; robot i is ``/<name><i>``."""

    positions: tuple[tuple[float, ...], ...]
    body: BodySpec = field(default_factory=lambda: BodySpec.default("single"))
    headings: tuple[float, ...] | None = None
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    rate: float = 50.0
    name: str = "robot"
    command_timeout: float = 0.5
    domain_id: int = 0
    frame: str = "world"
    duration: float | None = None
    report: Path | None = None
    wait_router: float = 30.0

    def __post_init__(self) -> None:
        problems = []
        if not self.positions or len({len(p) for p in self.positions}) != 1 \
                or not 1 <= len(self.positions[0]) <= 3:
            problems.append("positions: give N ≥ 1 rows of 1 to 3 coordinates each")
        elif not all(math.isfinite(v) for p in self.positions for v in p):
            problems.append("positions must be finite")
        if self.body.kind not in WORLD_KINDS:
            problems.append(f"body {self.body.kind!r}: the world takes velocity commands, so its "
                            f"robots are {' or '.join(WORLD_KINDS)}")
        if self.headings is not None and (self.body.kind != "unicycle"
                                          or len(self.headings) != len(self.positions)):
            problems.append("headings: one per robot, for unicycles")
        for what, v in (("rate", self.rate), ("command timeout", self.command_timeout)):
            if not (v > 0 and math.isfinite(v)):
                problems.append(f"{what} {v}: use a positive number")
        if self.duration is not None and not self.duration > 0:
            problems.append(f"duration {self.duration}: use a positive number of s")
        if not 0 <= self.domain_id <= 232:
            problems.append(f"ROS domain id {self.domain_id}: use 0 … 232")
        try:
            check_node_name(f"{self.name}0")
        except ValueError as exc:
            problems.append(f"name {self.name!r}: {exc}")
        if problems:
            raise ValueError("; ".join(problems))

    @property
    def dim(self) -> int:
        return len(self.positions[0])


def body_commands(body: Body, state: np.ndarray, twists: np.ndarray) -> np.ndarray:
    """The (N, D) commands `Body.step` takes from N twists (rows linear x, y, z, angular x, y,
    z): a single integrator's velocity is the linear part; a unicycle's look-ahead velocity is
    u = v e_θ + ℓ ω e_⊥ with (v, ω) = (linear.x, angular.z) (the inverse of U1).

    Parameters
    ----------
    body : Body
        The robots' body (`model.bodies.make_body`; single or unicycle).
    state : numpy.ndarray
        (N, S) body states.
    twists : numpy.ndarray
        (N, 6) twists.
    """
    twists = np.asarray(twists, dtype=float)
    if body.kind == "single":
        return twists[:, :body.dim]
    theta = state[:, 2]
    e = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    e_perp = np.stack([-np.sin(theta), np.cos(theta)], axis=1)
    return twists[:, :1] * e + body.lookahead * twists[:, 5:6] * e_perp


def body_poses(body: Body, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(positions (N, 3), quaternions x, y, z, w (N, 4)) of the robots: a single integrator at
    its point with no rotation, a unicycle at its axle centre turned by its yaw about z.

    Parameters
    ----------
    body : Body
        The robots' body.
    state : numpy.ndarray
        (N, S) body states.
    """
    n = len(state)
    q = np.zeros((n, 4))
    if body.kind == "unicycle":
        pos = np.column_stack([state[:, :2], np.zeros(n)])
        q[:, 2], q[:, 3] = np.sin(state[:, 2] / 2), np.cos(state[:, 2] / 2)
        return pos, q
    pos = np.zeros((n, 3))
    pos[:, :body.dim] = body.position(state)
    q[:, 3] = 1.0
    return pos, q


class World:
    """The robots of ``config`` on an open ``session`` (see the module docstring)."""

    def __init__(self, config: WorldConfig, session: Any) -> None:
        self.cfg = config
        self.body = make_body(config.body, config.dim)
        self.state = self.body.initial_state(
            np.array(config.positions, dtype=float),
            None if config.headings is None else np.array(config.headings))
        n = len(config.positions)
        self.nodes = [Ros2Node(session, f"{config.name}{i}", domain_id=config.domain_id)
                      for i in range(n)]
        self.poses: list[Ros2Publisher[PoseStamped]] = [
            node.publisher("~/pose", PoseStamped) for node in self.nodes]
        self.commands: list[Ros2Subscription[Twist]] = [
            node.subscription("~/cmd_vel", Twist, Qos(depth=COMMAND_DEPTH)) for node in self.nodes]
        self.twists = np.zeros((n, 6))
        self.twist_rx = np.full(n, -math.inf)  # monotonic receipt time of each newest twist
        self.stopped = np.zeros(n, dtype=int)  # ticks a robot was stopped by the watchdog
        self.ticks = self.late_ticks = 0
        self.saturated = np.zeros(n, dtype=int)
        # Stamps come from the clock the integration steps by (monotonic), offset to the wall
        # clock once: a pose's stamp is then the instant its state describes, not when it was sent.
        self.wall_ns_at_mono0 = time.time_ns() - round(time.monotonic() * 1e9)
        self.t0 = time.monotonic()
        # the robots' true closest approach (what frames paired by step only estimate):
        # (distance, pair, s since the start), over every tick's straight-line motion
        self.closest: tuple[float, tuple[int, int], float] | None = None
        self.published = body_poses(self.body, self.state)[0]  # the poses last sent

    def take_commands(self, now: float) -> np.ndarray:
        """The (N, 6) twists in force at ``now``: each robot's newest, zero once older than the
        command timeout."""
        for i, sub in enumerate(self.commands):
            if got := sub.poll():
                t = got[-1].message
                self.twists[i] = (*t.linear.xyz, *t.angular.xyz)
                self.twist_rx[i] = now
        fresh = now - self.twist_rx <= self.cfg.command_timeout
        self.stopped += ~fresh
        return np.where(fresh[:, None], self.twists, 0.0)

    def tick(self, dt: float, now: float) -> None:
        """Step every robot over ``dt`` s under its command, then publish the poses."""
        command = body_commands(self.body, self.state, self.take_commands(now))
        step = self.body.step(self.state, command, dt, self.cfg.body.limits)
        before = self.published
        self.state = step.state
        self.saturated += step.saturated
        self.ticks += 1
        self.publish(now)
        if len(self.nodes) > 1:
            d, pair = closest_along_step(before, self.published)
            if self.closest is None or d < self.closest[0]:
                self.closest = (d, pair, now - self.t0)

    def publish(self, now: float) -> None:
        """Publish every pose, stamped with the wall-clock time of ``now`` (monotonic s)."""
        stamp = self.wall_ns_at_mono0 + round(now * 1e9)
        pos, q = body_poses(self.body, self.state)
        self.published = pos
        for pub, p, r in zip(self.poses, pos.tolist(), q.tolist(), strict=True):
            pub.publish(PoseStamped.at(p, stamp, self.cfg.frame, r), source_timestamp_ns=stamp)

    def run(self, stop: threading.Event) -> None:
        """Tick at the configured rate until ``stop`` (or the duration)."""
        period = 1.0 / self.cfg.rate
        t0 = last = next_tick = self.t0 = time.monotonic()
        self.publish(t0)
        while not stop.is_set():
            now = time.monotonic()
            if self.cfg.duration is not None and now - t0 >= self.cfg.duration:
                break
            self.tick(min(now - last, MAX_TICK_PERIODS * period), now)
            last = now
            next_tick += period
            if time.monotonic() > next_tick:
                self.late_ticks += 1
                next_tick = time.monotonic()
            stop.wait(max(0.0, next_tick - time.monotonic()))

    def report(self) -> dict[str, Any]:
        """What the world did, JSON-ready."""
        pos, q = body_poses(self.body, self.state)
        return {"robots": len(self.nodes), "body": self.cfg.body.to_dict(), "rate": self.cfg.rate,
                "ticks": self.ticks, "late_ticks": self.late_ticks,
                "closest_approach": None if self.closest is None else {
                    "distance": self.closest[0], "pair": list(self.closest[1]),
                    "t": self.closest[2]},
                "agents": {
                    str(i): {"pose": pos[i].tolist(), "orientation": q[i].tolist(),
                             "state": self.state[i].tolist(), "commands": sub.received,
                             "command_drops": dict(sub.drops),
                             "stopped_ticks": int(self.stopped[i]),
                             "saturated_ticks": int(self.saturated[i]),
                             "pose_topic": pub.topic, "command_topic": sub.topic}
                    for i, (pub, sub) in enumerate(zip(self.poses, self.commands, strict=True))}}

    def close(self) -> None:
        for node in self.nodes:
            node.close()


def main(config: WorldConfig) -> int:
    """Run the world until SIGINT/SIGTERM or its duration; the exit code (0, or 3 when no
    router was reached in ``wait_router`` s).

    Parameters
    ----------
    config : WorldConfig
        What to simulate and where.
    """
    with stop_on_signals() as stop:
        die_with_parent()
        try:
            session = open_session(config.zenoh, wait_s=config.wait_router, name="world",
                                   stop=stop)
        except SessionError as exc:
            log("world", f"error: {exc}")
            return 0 if stop.is_set() else 3
        with session:
            world = World(config, session)
            log("world", f"{len(config.positions)} {config.body.kind} robots: poses on "
                         f"/{config.name}<i>/pose, commands on /{config.name}<i>/cmd_vel, "
                         f"domain {config.domain_id}, {config.rate:g} Hz")
            try:
                world.run(stop)
            finally:
                rep = world.report()
                world.close()
    if config.report is not None:
        tmp = config.report.with_name(f".{config.report.name}.tmp")
        tmp.write_text(json.dumps(rep) + "\n")
        tmp.replace(config.report)
    log("world", f"stopped after {rep['ticks']} ticks ({rep['late_ticks']} late)")
    return 0
