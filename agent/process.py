"""One agent as an OS process on Zenoh: `main(config)` runs `agent.agent.Agent` to its end.

The agent is split by concern: `agent.config` (what it is told), `agent.cli` (the command line),
`agent.epochs` (which weights it takes and when it switches), `agent.links` (what it hears),
`agent.loops` (sync and async steps and their timing), `agent.agent` (its state and one step),
`agent.reporting` (the exit report, `wire.report.AgentReport`), `agent.drops` (why it drops
what it drops), `agent.faults`, `agent.phases`, `agent.clocks`.

Start-up: bad input (a weights file, the credentials of another agent, an id outside the
design, an unstable Euler step) is reported before the network is touched (exit 2); the router
is waited for (bounded, exit 3); an id that another live process holds is refused (exit 2).
SIGINT/SIGTERM (or a ``stop`` on ``rs/<swarm>/ctl``) ends the loop within one poll; the report
is written when asked, then the session is closed (so the liveliness token
``rs/<swarm>/alive/i`` disappears) within `wire.session.CLOSE_WAIT_S`: a close that hangs
(30 % netns loss) is logged and the process exits without it.
"""

from __future__ import annotations

import faulthandler
import os
import sys
import threading
import time
from dataclasses import replace

import zenoh

from rigidswarm.agent.agent import Agent
from rigidswarm.agent.config import AgentConfig
from rigidswarm.agent.epochs import unstable_step, weights_from_file
from rigidswarm.agent.reporting import process_age
from rigidswarm.wire import keys
from rigidswarm.wire.messages import Weights
from rigidswarm.wire.report import AgentReport
from rigidswarm.wire.session import (
    Interrupted,
    SessionError,
    ZenohOptions,
    close_quietly,
    log,
    make_config,
    open_session,
    stop_on_signals,
)
from rigidswarm.wire.supervise import die_with_parent, set_timer_slack
from rigidswarm.wire.trust import AGENT_USER_PREFIX, agent_user

# Timer slack: a tick may wake up to this fraction of a period late (at most MAX_TIMER_SLACK_S),
# so the agents of a phase slot wake in one timer interrupt: −5 % CPU per agent, side by side
# at 20 Hz (docs/scale.md). Set before the session opens: Zenoh's threads inherit it.
TIMER_SLACK_PERIODS = 0.02
MAX_TIMER_SLACK_S = 0.001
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


def id_taken(session: zenoh.Session, token: str, wait_s: float, stop: threading.Event) -> bool:
    """Whether another process holds liveliness ``token`` (this agent's id) for ``wait_s``."""
    deadline = time.monotonic() + wait_s
    while True:
        held = any(r.ok is not None for r in session.liveliness().get(token, timeout=1.0))
        if not held or time.monotonic() >= deadline or stop.wait(0.1):
            return held


def checked_inputs(config: AgentConfig) -> tuple[Weights | None, ZenohOptions]:
    """The weights file (if any) and the Zenoh options, every input checked before the network
    is touched: a bad one is the user's error (ValueError or SessionError, exit 2)."""
    weights = None if config.weights_file is None else weights_from_file(
        config.weights_file, config.maneuver_file)
    creds = config.zenoh.credentials
    if creds is not None and creds.user.startswith(AGENT_USER_PREFIX) \
            and creds.user != agent_user(config.id):
        # the router's access control would drop everything it publishes, without a word
        raise ValueError(f"--id {config.id} with the credentials of {creds.user}: give agent "
                         f"{config.id} its own ({agent_user(config.id)}.cred)")
    if config.pose_from is not None:
        from rigidswarm.agent.robot import check_robot_topics

        check_robot_topics(config)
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
    return weights, zopts


def failed(name: str, exc: SessionError | ValueError) -> int:
    """Log why the agent stopped before its end; the exit code: 0 a signal while it waited for
    the router, 3 no router or no weights in time, 2 bad input."""
    if isinstance(exc, Interrupted):
        log(name, f"stopped (signal): {exc}")
        return 0
    log(name, f"error: {exc}")
    return 3 if isinstance(exc, SessionError) else 2


def conclude(config: AgentConfig, rep: AgentReport) -> None:
    """Write the report (when asked) and the last log line: before the session closes, since
    a close under heavy loss can outlast the launcher's grace."""
    if config.report is not None:
        rep.save(config.report)
    log(f"agent {config.id}", f"stopped ({rep.stopped_by}) at step {rep.step}, sent {rep.sent}, "
                              f"dropped {sum(rep.drops.values())}")


def flight(config: AgentConfig, session: zenoh.Session, weights: Weights | None,
           stop: threading.Event, imported: float | None) -> AgentReport | int:
    """Make sure no live process holds this id, run the agent and conclude: its report, or
    the exit code when it could not run (2 bad input, 3 no weights)."""
    name = f"agent {config.id}"
    lease = (ZENOH_DEFAULT_LEASE_S if config.zenoh.lease_ms is None
             else config.zenoh.lease_ms / 1000)
    token = keys.alive(config.swarm, config.id)
    if id_taken(session, token, lease + DUPLICATE_MARGIN_S, stop):
        log(name, f"error: agent {config.id} of swarm {config.swarm} is already running "
                  f"(it holds {token}); stop it first or start this one with another --id")
        return 2
    agent = Agent(config, session, stop)
    if imported is not None:
        agent.startup["imports"] = imported
    agent.mark("session")
    try:
        rep = agent.run(weights)
    except (SessionError, ValueError) as exc:
        return failed(name, exc)
    if stop.is_set() and not agent.stopped_by:
        rep = replace(rep, stopped_by="signal")
    conclude(config, rep)
    return rep


def fly(config: AgentConfig, zopts: ZenohOptions, weights: Weights | None,
        stop: threading.Event, imported: float | None) -> tuple[AgentReport | int, bool]:
    """Open the session and fly (`flight`): the report or the exit code (0 also for a signal
    while waiting for the router, 3 no router), and whether the session closed in time."""
    name = f"agent {config.id}"
    try:
        session = open_session(zopts, wait_s=config.wait_router, name=name, stop=stop)
    except SessionError as exc:
        return failed(name, exc), True
    try:
        rep = flight(config, session, weights, stop, imported)
    finally:
        closed = close_quietly(session, name)
    return rep, closed


def main(config: AgentConfig) -> int:
    """Run one agent until done or stopped; returns the exit code (0 ok, 3 no router/weights,
    2 bad input)."""
    imported = process_age()  # interpreter start-up and imports
    faulthandler.enable()  # a fatal signal (the launcher's SIGABRT to a stuck agent): stacks to the log
    name = f"agent {config.id}"
    try:
        weights, zopts = checked_inputs(config)
    except (ValueError, SessionError) as exc:
        log(name, f"error: {exc}")
        return 2
    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    if config.rate > 0:
        set_timer_slack(min(MAX_TIMER_SLACK_S, TIMER_SLACK_PERIODS / config.rate))
    with stop_on_signals() as stop:
        die_with_parent()
        rep, closed = fly(config, zopts, weights, stop, imported)
    code = rep if isinstance(rep, int) else 0
    if isinstance(rep, AgentReport) and config.hold > 0 and rep.stopped_by == "ctl stop":
        # Under docker compose `--exit-code-from orchestrator` stops every container as soon as
        # one exits: the orchestrator, still writing its run folder, must be the first to go.
        with stop_on_signals() as gone:
            gone.wait(config.hold)
    if not closed:
        # a close still hanging in its thread would hold the interpreter's exit too
        sys.stderr.flush()
        os._exit(code)
    return code
