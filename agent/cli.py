"""The agent's command line (``python -m rigidswarm.agent``, ``rigidswarm agent``): argparse
to `AgentConfig`, apart from running it (`agent.process.main`)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from rigidswarm.agent.config import AgentConfig
from rigidswarm.agent.lies import Lie
from rigidswarm.model.bodies.arguments import add_body_arguments, body_from_args
from rigidswarm.wire.arguments import coordinates
from rigidswarm.wire.session import add_arguments as session_arguments
from rigidswarm.wire.session import options_from_args as zenoh_options


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Every option of `rigidswarm agent`, in groups by concern (as --help shows them)."""
    for group in (_swarm_arguments, _flight_arguments, _link_arguments, _body_arguments,
                  _robot_arguments, _verify_arguments):
        group(p)
    session_arguments(p, mode="client", mode_flag="--zenoh-mode")


def _swarm_arguments(p: argparse.ArgumentParser) -> None:
    """Which swarm and agent, and where the weights come from."""
    g = p.add_argument_group("swarm")
    g.add_argument("--swarm", required=True, help="swarm name (key prefix rs/<swarm>)")
    g.add_argument("--id", type=int, required=True, help="agent index i in 0..N-1")
    g.add_argument("--weights", type=Path, default=None, metavar="FILE",
                   help="a StressDesign JSON (standalone); default: query rs/<swarm>/weights")
    g.add_argument("--maneuver", type=Path, default=None, metavar="FILE",
                   help="with --weights: a Maneuver JSON for the leaders")


def _flight_arguments(p: argparse.ArgumentParser) -> None:
    """The control loop: mode, rate, step, gain, start and end, when frames are sent."""
    g = p.add_argument_group("flight")
    g.add_argument("--mode", choices=("sync", "async"), default="async",
                   help="sync: lockstep steps; async: free-running at --rate (default)")
    g.add_argument("--rate", type=float, default=20.0,
                   help="Hz: publication/tick rate (sync: maximum step rate, 0 = unlimited)")
    g.add_argument("--dt", type=float, default=None,
                   help="Euler step in s (default: the weights' dt, else 1/rate)")
    g.add_argument("--gain", type=float, default=None,
                   help="control gain g (default: the weights' gain, else 1)")
    g.add_argument("--initial", type=coordinates, default=None, metavar="X,Y[,Z]",
                   help="initial position (default: p_i plus seeded noise of --spread)")
    g.add_argument("--spread", type=float, default=0.5, help="std of the default initial noise")
    g.add_argument("--seed", type=int, default=0, help="seed of the default initial position")
    stop = g.add_mutually_exclusive_group()
    stop.add_argument("--steps", type=int, default=None, help="stop after K steps/ticks")
    stop.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    g.add_argument("--own-phase", action="store_true",
                   help="async: tick on this agent's own clock, not on the wall clock's grid of "
                   "periods (spreads a host's load over the period, ~20 %% more CPU per agent)")
    g.add_argument("--phase-slots", type=phase_slot_count, default=None, metavar="S|auto",
                   help="async grid ticks: cut the period into S slots, each agent ticking in "
                   "its graph neighbourhood's slot (default auto: one slot per 12 agents, at "
                   "most 16)")
    g.add_argument("--event-threshold", type=float, default=None, metavar="X",
                   help="async: send a frame only when the state is off what the neighbours "
                   "hold of it (a point: the last frame moved by its velocity) by more than X "
                   "times the formation's extent, or every --heartbeat (default: every tick; "
                   "docs/running.md)")
    g.add_argument("--heartbeat", type=float, default=0.25, metavar="S",
                   help="with --event-threshold: send at least every S s (default 0.25; "
                   "--stale-after must exceed 2 S)")


def _link_arguments(p: argparse.ArgumentParser) -> None:
    """Neighbours, waits, health, the report and how the agent ends."""
    g = p.add_argument_group("links, waits and report")
    g.add_argument("--stale-after", type=float, default=0.5,
                   help="async: a neighbour not heard for this many s is stale (default 0.5)")
    g.add_argument("--drop-stale", action="store_true",
                   help="async: drop a stale neighbour from the sum (default: use its last value)")
    g.add_argument("--sync-timeout", type=float, default=1.0,
                   help="sync: treat a neighbour as a lost link for a step after this many s")
    g.add_argument("--start-wait", type=float, default=10.0,
                   help="wait up to this many s to hear every neighbour before the first step "
                   "(sync: their step-0 state)")
    g.add_argument("--wait-router", type=float, default=30.0,
                   help="wait up to this many s for the zenoh router")
    g.add_argument("--wait-weights", type=float, default=30.0,
                   help="wait up to this many s for the designer's weights")
    g.add_argument("--health-period", type=float, default=1.0,
                   help="publish link health every this many s")
    g.add_argument("--report", type=Path, default=None, metavar="FILE",
                   help="write a JSON report (counts, final position) here at exit")
    g.add_argument("--comm-range", type=float, default=None, metavar="R",
                   help="radio range: drop frames from agents farther than R from this one")
    g.add_argument("--history", action="store_true",
                   help="include (wall time, step, position) of every step in the report")
    g.add_argument("--hold", type=float, default=0.0, metavar="S",
                   help="after the orchestrator's stop, stay up (idle, report written) up to S "
                   "seconds or until SIGINT/SIGTERM, so the orchestrator exits first (compose)")
    g.add_argument("--watch-orchestrator", action="store_true",
                   help="stop when the orchestrator's liveliness token (alive/orchestrator) has "
                   "been seen and is gone for 1 s while connected (10 s after a reconnect), or no router "
                   "is reached for 30 s (processes it did not start, e.g. compose)")


def _body_arguments(p: argparse.ArgumentParser) -> None:
    """The body (docs/bodies.md) and the safety filter (docs/safety.md)."""
    g = p.add_argument_group("body and safety")
    add_body_arguments(g)
    g.add_argument("--heading", type=float, default=None, metavar="RAD",
                   help="--body unicycle: the initial heading in rad (default 0, facing +x)")
    g.add_argument("--min-distance", type=float, default=None, metavar="D",
                   help="the safety filter: keep every agent at least D away (docs/safety.md; "
                   "default: off)")
    g.add_argument("--sensing-radius", type=float, default=None, metavar="R",
                   help="with --min-distance: sense the agents within R (default: 5 D, or "
                   "what the body's speed limit needs)")


def _robot_arguments(p: argparse.ArgumentParser) -> None:
    """A ROS 2 robot to fly (docs/robots.md)."""
    g = p.add_argument_group("robots (ROS 2)")
    g.add_argument("--pose-from", default=None, metavar="ros2:TOPIC",
                   help="fly a robot: its pose, geometry_msgs/PoseStamped on ROS 2 TOPIC "
                   "(docs/robots.md); needs --command-to")
    g.add_argument("--command-to", default=None, metavar="ros2:TOPIC",
                   help="with --pose-from: send the robot geometry_msgs/Twist on ROS 2 TOPIC "
                   "(world-frame velocity; --body unicycle: forward speed and yaw rate)")
    g.add_argument("--pose-timeout", type=float, default=0.5, metavar="S",
                   help="with --pose-from: a pose older than S s stops the robot (zero Twist; "
                   "default 0.5)")
    g.add_argument("--ros2-pose", action="store_true",
                   help="also publish the state as ROS 2 topic /<swarm>/agent<i>/pose "
                   "(geometry_msgs/PoseStamped, frame world; docs/robots.md)")
    g.add_argument("--ros-domain-id", type=int, default=None, metavar="N",
                   help="with --pose-from or --ros2-pose: the ROS 2 domain (default "
                   "$ROS_DOMAIN_ID, else 0)")


def _verify_arguments(p: argparse.ArgumentParser) -> None:
    """Verified frames and, for tests, lies (docs/security.md)."""
    g = p.add_argument_group("verification")
    g.add_argument("--verify", action="store_true",
                   help="name each step's inputs in the frames and check the neighbours' steps, "
                   "reporting a lie to the designer (docs/security.md)")
    g.add_argument("--lie", default=None, metavar="KIND[:VALUE]",
                   help="tests and benchmarks, with --verify: lie (offset:A, drift:A, freeze, "
                   "gain:A, some:A, flood:A, accuse; agent/lies.py)")
    g.add_argument("--lie-after", type=int, default=0, metavar="K",
                   help="with --lie: the first step that lies (default 0)")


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
    """The `AgentConfig` of parsed arguments (a ValueError, e.g. a `BodyError`, names a bad
    one)."""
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
        phase_slots=args.phase_slots, body=body_from_args(args), heading=args.heading,
        min_distance=args.min_distance, sensing_radius=args.sensing_radius,
        pose_from=args.pose_from, command_to=args.command_to, pose_timeout=args.pose_timeout,
        ros_domain_id=ros_domain_id(args.ros_domain_id), ros2_pose=args.ros2_pose,
        verify=args.verify,
        lie=None if args.lie is None else Lie.parse(args.lie, args.lie_after),
        event_threshold=args.event_threshold, heartbeat=args.heartbeat,
    )


def ros_domain_id(flag: int | None) -> int:
    """``--ros-domain-id``, else ``$ROS_DOMAIN_ID`` (as ROS 2 reads it), else 0."""
    if flag is not None:
        return flag
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return 0
    if not text.isdigit():
        raise ValueError(f"ROS_DOMAIN_ID={text!r}: set a number 0 … 232 or give --ros-domain-id")
    return int(text)
