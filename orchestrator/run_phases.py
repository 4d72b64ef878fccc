"""The phases of one run, in the order `engine.run_scenario` calls them on one ExitStack.

1. `prepare`: check the configuration and make the run folder (nothing runs yet);
2. `open_run`: the signal handlers, the router (or a client session), the process group, the
   recorder and its live view, the monitor's subscriptions, the orchestrator's token and the
   fault publisher; each registers its own cleanup on the stack, so any error from here on
   stops every process and closes every resource, in reverse order;
3. `first_weights`: start the services and the designer and wait for its epoch 0;
4. `start_agents` (`RunProcesses`): the N agents;
5. `fly`: poll the swarm, inject the faults on the agents' clock, supervise the designer, until
   the last step, a signal (``stopped_early``), every agent gone or the wall-clock cap;
6. `shut_down`: the designer first, then a ctl stop to the agents, their exit codes and link
   counts into the history;
7. `write_outputs`, after the stack has closed (every process stopped): summary.json and the
   figures, with signals deferred so that a late Ctrl-C cannot leave a summary half-written.

This module imports zenoh, numpy and the recorder: `engine` imports it only when a run starts.
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rigidswarm.model.bodies import make_body
from rigidswarm.model.bodies.stability import resolve
from rigidswarm.model.delay import DelayMargin, delay_margin
from rigidswarm.orchestrator.errors import UserError, check_output_path
from rigidswarm.orchestrator.faults import FaultInjector, FaultSchedule, process_name
from rigidswarm.orchestrator.forkserver import BODY_PRELOAD, spawn_method
from rigidswarm.orchestrator.jumps import Jump, jumps_of_run
from rigidswarm.orchestrator.launch import (
    Child,
    ProcessGroup,
    client_session,
    free_port,
    member_env,
    router_session,
    scenario_trust,
)
from rigidswarm.orchestrator.monitor import Monitor, SwarmTap, wait_for
from rigidswarm.orchestrator.progress import Progress
from rigidswarm.orchestrator.recorder import RunRecorder, recording_frame
from rigidswarm.orchestrator.run_processes import RunProcesses
from rigidswarm.orchestrator.scenario import (
    DESIGNER,
    ROUTER_PREFIX,
    Fault,
    Scenario,
    ScenarioError,
)
from rigidswarm.orchestrator.startup import Startup
from rigidswarm.orchestrator.summary import (
    RunHistory,
    plot_epochs,
    plot_error,
    tolerance_for,
    write_summary,
)
from rigidswarm.wire import keys
from rigidswarm.wire.keys import robot_topics
from rigidswarm.wire.messages import Control, Weights
from rigidswarm.wire.report import AgentReport, ReportError
from rigidswarm.wire.session import stop_on_signals
from rigidswarm.wire.supervise import ORCHESTRATOR

if TYPE_CHECKING:
    import zenoh

    from rigidswarm.orchestrator.engine import RunConfig
    from rigidswarm.orchestrator.robot_view import RobotView
    from rigidswarm.wire.trust import SwarmTrust

REFUSAL = ": cannot re-design ("  # how the designer service logs a heal it found no design for
FLYING_AFTER = 30.0  # s after the spawn: faults start even if some agent has not moved yet
STOP_GRACE = 3.0  # s the agents get to finish after the ctl stop
DRAIN_WAIT = 10.0  # s, every agent gone: to take what they sent before it is judged
DRAIN_QUIET = 0.5  # s without a sample: the router has delivered all it held
REPORTS_WAIT = 10.0  # s, attached: for the agents elsewhere to write their reports
JUMP_NOISE = 1e-3  # × the tolerance: jumps of δ peaking below are round-off, not reported


@dataclass(frozen=True)
class Plan:
    """What `prepare` settled before anything opens: the part of the run folder this run made
    (removed again if the scenario is rejected), the trust folder read, the router's endpoint
    and the wall-clock start."""

    new_folder: Path | None
    trust: SwarmTrust | None
    endpoint: str
    t_wall: float
    spawn: str = "exec"  # how agents start: `forkserver.spawn_method`


@dataclass
class OpenRun:
    """One run once open: what the later phases share (closed by the ExitStack)."""

    cfg: RunConfig
    plan: Plan
    stop: threading.Event  # set by SIGINT/SIGTERM
    session: zenoh.Session
    group: ProcessGroup
    monitor: Monitor
    tap: SwarmTap
    fault_pub: zenoh.Publisher
    processes: RunProcesses
    progress: Progress
    reports: dict[int, AgentReport] = field(default_factory=dict)  # the agents', at shut-down
    robot_view: RobotView | None = None  # [run] robots, recorded: the robots' pose ages
    startup: Startup | None = None  # hosted runs: how long the agents took to fly
    jumps: list[Jump] = field(default_factory=list)  # of the error, with their causes

    @property
    def scenario(self) -> Scenario:
        return self.cfg.scenario

    @property
    def history(self) -> RunHistory:
        return self.monitor.history

    @property
    def hosted(self) -> bool:
        """This process hosts the router (and starts the designer and the agents)."""
        return self.cfg.attach is None


def prepare(cfg: RunConfig) -> Plan:
    """Check ``cfg`` and make the run folder (``agents/`` emptied of an earlier run's reports).
    A bad trust folder or a live view without a recording leaves nothing behind."""
    sc, out = cfg.scenario, cfg.out
    if cfg.live is not None and cfg.live.enabled and not sc.record.rrd:
        raise UserError(f"{sc.source}: a live view needs the recording: set [record] rrd = true")
    if cfg.attach is None and sc.source is None:
        raise UserError("the designer reads the scenario from its file: run a scenario loaded "
                        "with load_scenario(PATH)")
    if cfg.attach is None:
        _check_fault_processes(sc.faults, [name for name, _ in cfg.services], sc.source)
    try:
        spawn = spawn_method(sc.run.spawn, sc.formation.n, placed=cfg.wrap is not None)
    except ValueError as exc:
        raise UserError(f"{sc.source}: {exc}") from None
    check_output_path(out, "run folder", folder=True)
    trust = None if cfg.trust is None else scenario_trust(sc, cfg.trust, sc.source)
    new_folder = next((p for p in [out, *out.parents][::-1] if not p.exists()), None)
    (out / "agents").mkdir(parents=True, exist_ok=True)
    # a run into an earlier run's folder: its reports and logs go (a restarted process of
    # this run appends to its own log; an old designer.log's refusals were summarised again)
    for old in [*(out / "agents").glob("agent-*.json"), *(out / "logs").glob("*.log")]:
        old.unlink()
    return Plan(new_folder, trust, f"{cfg.proto}/{cfg.host}:{cfg.port or free_port()}",
                time.monotonic(), spawn)


def open_run(cfg: RunConfig, plan: Plan, stack: contextlib.ExitStack) -> OpenRun:
    """Open everything a run holds, each with its cleanup on ``stack``."""
    sc, r = cfg.scenario, cfg.scenario.run
    stack.enter_context(_removed_on_user_error(plan.new_folder, cfg.out / "logs"))
    stop = stack.enter_context(stop_on_signals())
    session = stack.enter_context(
        router_session(plan.endpoint, plan.trust, cfg.lease_ms) if cfg.attach is None
        else client_session(cfg.attach))
    trust = plan.trust
    group = stack.enter_context(ProcessGroup(
        cfg.out / "logs", wrap=cfg.wrap, fork=plan.spawn == "fork" and cfg.attach is None,
        preload=() if r.body is None else BODY_PRELOAD,
        env_of=None if trust is None else lambda name: member_env(trust, name)))
    recorder = None
    if sc.record.rrd:
        recorder = stack.enter_context(RunRecorder(
            cfg.out / "run.rrd", sc.formation.dim, sc.formation.leaders, live=cfg.live,
            frame=recording_frame(sc.formation.positions),
            body="single" if sc.run.body is None else sc.run.body.kind,
            robots=None if r.robots is None else {i: robot_topics(i) for i in range(sc.formation.n)}))
        if recorder.url:
            print(f"live view: {recorder.url}{recorder.reach}", file=sys.stderr, flush=True)
    history = RunHistory(dt=r.dt, duration=r.duration, tol=tolerance_for(sc.formation.positions))
    if sc.maneuver_points:
        history.maneuver = (sc.maneuver_points[0]["t"], sc.maneuver_points[-1]["t"])
    # A frame may be 10 s of steps ahead of the others' median (staggered starts). Attached,
    # the swarm may be flying already (an orchestrator container restarted).
    monitor = Monitor(sc.formation, sc.maneuver() if sc.maneuver_points else None, history,
                      recorder, rate=r.rate, max_ahead=math.ceil(10 * r.rate) + 16,
                      joins_late=cfg.attach is not None, last_step=r.steps)
    tap = SwarmTap(session, sc.swarm, monitor)
    stack.callback(tap.close)
    # Processes we did not fork (compose) stop when this token is gone.
    token = session.liveliness().declare_token(keys.alive(sc.swarm, ORCHESTRATOR))
    stack.callback(token.undeclare)
    fault_pub = session.declare_publisher(keys.faults(sc.swarm))
    stack.callback(fault_pub.undeclare)
    monitor.event("start", f"scenario {sc.name}: {sc.formation.name}, N = {sc.formation.n}, "
                  f"{r.mode} at {r.rate:g} Hz, dt = {r.dt:g}, gain = {r.gain:g}", t=0.0)
    if r.robots is not None:  # the recording says which agents fly external bodies
        monitor.event("robots", f"agents 0..{sc.formation.n - 1} fly the robots of `rigidswarm "
                      "world` over ROS 2: pose /robot<i>/pose, commands /robot<i>/cmd_vel "
                      "(summary.json robots: pose age, stale-pose stops)", t=0.0)
    run_hosts = cfg.attach is None
    processes = RunProcesses(sc, group, monitor, plan.endpoint, cfg.out, cfg.health_period,
                             hosted=run_hosts, services=dict(cfg.services))
    view = None
    if r.robots is not None and recorder is not None:
        from rigidswarm.orchestrator.robot_view import RobotView

        view = RobotView(session, sc.formation.n)
        stack.callback(view.close)
    return OpenRun(cfg, plan, stop, session, group, monitor, tap, fault_pub, processes,
                   Progress(r.duration, cfg.progress), robot_view=view,
                   startup=Startup(plan.t_wall, plan.spawn, sc.formation.n) if run_hosts else None)


def first_weights(run: OpenRun) -> None:
    """Start the services and the designer, and wait for its first weights (attached: ask for
    them, the designer may have published epoch 0 before we subscribed). UserError if the
    designer stops or stays silent for ``start_timeout``; a signal meanwhile only returns."""
    cfg, m = run.cfg, run.monitor
    for name, argv in cfg.services:
        run.group.spawn(name, argv)
    designer = run.processes.start_designer() if run.hosted else None
    if designer is None:
        run.tap.query_weights()
    if not wait_for(lambda: m.weights is not None or
                    (designer is not None and not designer.running()),
                    run.tap, cfg.start_timeout, run.stop) and not run.stop.is_set():
        run.tap.query_weights()  # the designer publishes epoch 0 once: it may have come early
    if m.weights is None:
        if not run.stop.is_set():
            run.group.close()  # the designer's log complete, to quote it
            raise _no_first_weights(designer, cfg.out / "logs" / "designer.log",
                                    cfg.start_timeout)
        return
    sc = run.scenario
    from rigidswarm.orchestrator.preflight import preflight_warnings

    for w in preflight_warnings(sc, [(i, j) for i, j, _ in m.weights.edges]):
        m.event(w.kind, w.text, "WARN", t=0.0)
        print(f"warning: {w.text}", file=sys.stderr, flush=True)
    if run.hosted:
        _check_fault_links(sc.faults, m.weights, sc.source)
    if sc.run.body is not None:
        _check_body(sc, m.weights)
    margin = run_delay_margin(sc, run.history)
    if margin is not None:
        m.event("preflight", margin.describe(), "INFO", t=0.0)
        print(margin.describe(), file=sys.stderr, flush=True)


def run_delay_margin(sc: Scenario, h: RunHistory) -> DelayMargin | None:
    """The first epoch's delay margin at the run's gain, tick, rate and body (`model.delay`;
    the async loop: a lockstep one waits for late values instead), None before any design."""
    if not h.designs:
        return None
    first, dim = h.designs[0], sc.formation.dim
    body = None if sc.run.body is None else make_body(
        resolve(sc.run.body, first.omega, dim, first.formation.leaders, sc.run.gain), dim)
    return delay_margin(first.omega, dim, sc.run.gain, sc.run.dt, first.formation.leaders,
                        sc.run.rate, body=body)


def _check_body(sc: Scenario, weights: Weights) -> None:
    """Refuse a body that the first design would fly unstably at [run]'s gain and tick
    (`model.bodies.stability.assess`, the bound named); the agents would drop such weights
    (``unstable``) and never move."""
    from rigidswarm.agent.body import body_problem

    problem = body_problem(sc.run.body, weights, sc.run.gain, sc.run.dt)
    if problem:
        raise UserError(f"{sc.source}: [run].body = {sc.run.body.kind!r} on this design: "
                        f"{problem.replace('lower dt', 'raise [run].rate')}")


def _no_first_weights(designer: Child | None, log: Path, timeout: float) -> UserError:
    if designer is not None and designer.proc.returncode is not None:
        return UserError(f"the designer stopped before its first design (exit code "
                         f"{designer.proc.returncode}): {_last_line(log)}; see {log}")
    return UserError(f"the designer published no weights within {timeout:g} s; see {log}")


def design_in_force(m: Monitor) -> tuple[int, set[tuple[int, int]]] | None:
    """The epoch the run's monitor has and its links (None before the first weights)."""
    return None if m.weights is None else (m.weights.epoch, design_links(m.weights))


def design_links(weights: Weights) -> set[tuple[int, int]]:
    """The links (i < j, as the scenario's faults name them) of ``weights``."""
    return {(i, j) for i, j, _ in weights.edges}


def fly(run: OpenRun) -> None:
    """The run's loop, until the last step, a signal, every agent gone or the wall-clock cap.
    Faults run on the agents' clock (the newest step heard), not on the frames recorded so far,
    which can lag behind on a busy machine; a restarted agent gets the link faults again."""
    m, r = run.monitor, run.scenario.run
    injector = FaultInjector(publish=run.fault_pub.put, kill=run.processes.kill,
                             restart=run.processes.restart, note=m.event,
                             on_link_fault=m.on_fault, design=lambda: design_in_force(m),
                             seed=r.seed)
    schedule = FaultSchedule(list(run.scenario.faults))
    t_spawn = time.monotonic()
    wall_cap = run.cfg.start_timeout + 3.0 * r.wall_seconds + 30.0
    viewed = -math.inf  # when the robots' pose ages were last recorded (wall s)
    try:
        while not run.stop.is_set():
            run.tap.poll()
            if run.robot_view is not None and m.recorder is not None \
                    and time.monotonic() - viewed >= 1.0 / r.rate:  # once per control period
                viewed = time.monotonic()  # the newest pose of each robot, at the frames' time
                m.recorder.log_pose_ages(max(m.next_step - 1, 0), m.t, run.robot_view.poll())
            flying = len(m.moving) == run.scenario.formation.n or \
                time.monotonic() - t_spawn > FLYING_AFTER
            if flying and m.next_step > 0:  # every agent flies (and hears faults)
                t_agents = m.t_agents
                injector.apply_all(schedule.due(t_agents), t_agents)
            if m.rejoined:
                m.rejoined.clear()
                injector.replay()
            run.processes.supervise_designer()
            if run.cfg.on_tick is not None:
                run.cfg.on_tick(m.t, m.event)
            _show_progress(run)
            if run.startup is not None:
                run.startup.sample(len(m.moving))
            if _flight_over(run, wall_cap):
                break
            time.sleep(0.005)
    except KeyboardInterrupt:
        run.stop.set()


def _flight_over(run: OpenRun, wall_cap: float) -> bool:
    """The run's last step is done, every agent process has exited (``stopped_early`` unless
    in the agents' own last steps), the error grew (``unstable``, `summary.growth_problem`) or
    the wall-clock cap is reached (``stopped_early``)."""
    m, h, r = run.monitor, run.history, run.scenario.run
    if m.next_step > r.steps:
        return True
    if h.unstable is not None:  # flagged by the monitor: stop before it blows up
        h.stopped_early = f"unstable: the tracking error grew at t = {h.unstable['t']:g}"
        return True
    if run.processes.agents() and not run.processes.agents_running():
        # A busy recorder lags the agents: what they sent is still queued, and their clock
        # (`Monitor.t_agents`) is read after it is taken (a run of 5 s of flight at load 7 was
        # judged at step 29 of its 80: stopped early, not converged).
        drain(run.tap.poll, DRAIN_QUIET, DRAIN_WAIT)
        if m.next_step > r.steps:
            return True
        why = "every agent process has exited"
        if m.t_agents < r.duration - r.dt:
            h.stopped_early = why
        m.event("stop", why, "WARN")
        return True
    if time.monotonic() - run.plan.t_wall > wall_cap:
        h.stopped_early = f"wall-clock cap of {wall_cap:.0f} s reached"
        m.event("stop", h.stopped_early, "ERROR")
        return True
    return False


def drain(poll: Callable[[], int], quiet: float, limit: float) -> int:
    """Call ``poll`` (it returns the samples it took) until it took none for ``quiet`` s, or
    for ``limit`` s in all; returns the samples taken. Senders that have exited can still have
    samples on their way: in the router's queues of a starved process, not yet delivered."""
    start = last = time.monotonic()
    taken = 0
    while (now := time.monotonic()) - last < quiet and now - start < limit:
        if got := poll():
            taken, last = taken + got, time.monotonic()
        else:
            time.sleep(0.02)
    return taken


def _show_progress(run: OpenRun, force: bool = False) -> None:
    m = run.monitor
    run.progress.show(m.t, m.last_error, None if m.weights is None else m.weights.epoch,
                      len(m.alive), run.scenario.formation.n, force=force)


def shut_down(run: OpenRun) -> None:
    """Stop every process and keep what they left: the designer goes first (agents finishing
    are not failures to heal); agents stop by themselves after their steps, a ctl stop makes
    the rest finish now. An interrupted run is cut short: not converged, whatever its last
    error (the rule of ``stopped_early``)."""
    m, h, sc = run.monitor, run.history, run.scenario
    m.closing = True
    h.interrupted = run.stop.is_set()
    if h.interrupted:
        h.stopped_early = h.stopped_early or "interrupted (SIGINT/SIGTERM)"
        m.event("stop", "interrupted: stopping every process", "WARN")
    _show_progress(run, force=True)
    run.progress.end()
    run.group.stop(DESIGNER)
    flying = set(m.alive)
    run.session.put(keys.ctl(sc.swarm), Control("stop", time.time()).encode())
    deadline = time.monotonic() + STOP_GRACE
    while time.monotonic() < deadline and run.processes.agents_running():
        run.tap.poll()
        time.sleep(0.02)
    reports = run.cfg.out / "agents"
    if not run.hosted:  # agents elsewhere write their reports into the run folder after the stop
        wait_for(lambda: all((reports / f"agent-{i}.json").exists() for i in flying), run.tap,
                 REPORTS_WAIT)
    run.tap.poll()
    run.group.close()
    for name, codes in run.group.history().items():
        h.exits[name] = codes[-1] if len(codes) == 1 else codes
        if name.startswith("agent") and codes[-1] not in (0, None):
            m.event("exit", f"{name} exited with {codes[-1]}", "WARN")
    run.reports = _load_reports(run.cfg.out, sc.formation.n)
    for i, rep in sorted(run.reports.items()):  # the recording's ROS 2 side
        if (r := rep.robot) is not None:
            m.event("robot", f"agent {i} flew {r.pose_from} -> {r.command_to}: {r.commands} "
                    f"Twists, {r.stale_stops} stale-pose stops ({r.stale_ticks} ticks), pose age "
                    f"p50 {_ms(r.pose_age_ms_p50)} max {_ms(r.pose_age_ms_max)}")
    m.link_counts.update(_counts_from_reports(run.reports))
    m.finish_links()
    run.jumps = jumps_of_run(h, m.causes, noise=JUMP_NOISE * h.tol)
    for jump in run.jumps:
        m.event("jump", jump.describe(), "INFO" if jump.causes else "WARN", t=jump.t)


def write_outputs(run: OpenRun) -> dict[str, Any]:
    """summary.json and the figures; returns the summary. Every process has stopped: a signal
    now (a late Ctrl-C) would leave a summary without its figures and no verdict, so the last
    ~1 s of writing finishes first."""
    sc, m, h, out = run.scenario, run.monitor, run.history, run.cfg.out
    n = sc.formation.n
    with stop_on_signals():
        summary_path = write_summary(h, out, {
            "scenario": sc.name, "swarm": sc.swarm, "mode": sc.run.mode, "n_agents": n,
            "faults": [f.to_dict() for f in sc.faults],
            "delay_margin": None if (dm := run_delay_margin(sc, h)) is None else asdict(dm),
            "wall_seconds": time.monotonic() - run.plan.t_wall,
            "bad_messages": m.bad, "bad_reasons": dict(m.bad_reasons),
            "redesign_refused": designer_refusals(out / "logs" / "designer.log"),
            "jumps": [j.to_dict() for j in run.jumps],
            "unexplained_jumps": sum(not j.causes for j in run.jumps),
            "process_names": [process_name(i) for i in range(n)] + ["designer"],
            **({"bodies": bodies_summary(sc, m, run.reports)} if sc.run.body else {}),
            **({"safety": safety_summary(sc, run.reports)} if sc.safety else {}),
            **({"robots": robots_summary(out, run.reports)} if sc.run.robots else {}),
            **({"startup": run.startup.to_dict(run.reports.values())} if run.startup else {})})
        summary: dict[str, Any] = json.loads(summary_path.read_text())
        if sc.record.figures:
            plot_error(h, out / "error.png", f"{sc.name}: {sc.formation.name}, {sc.run.mode}")
            plot_epochs(h, out / "epochs.png")
    return summary


@contextlib.contextmanager
def _removed_on_user_error(folder: Path | None, logs: Path) -> Iterator[None]:
    """Remove ``folder`` (the part of the run folder this run created) when the block raises
    ScenarioError, or any UserError before a process started (no ``logs`` to read): a rejected
    scenario leaves nothing behind."""
    try:
        yield
    except UserError as exc:
        if folder is not None and (isinstance(exc, ScenarioError) or not logs.exists()):
            shutil.rmtree(folder, ignore_errors=True)
        raise


def _check_fault_processes(faults: Sequence[Fault], services: Sequence[str],
                           source: Path | None) -> None:
    """A kill or restart of a site's router must name one this run starts (else it would be
    logged as done and change nothing)."""
    for f in faults:
        name = process_name(f.target) if f.kind in ("kill", "restart") else None
        if name is not None and name.startswith(ROUTER_PREFIX) and name not in services:
            routers = ", ".join(s for s in services if s.startswith(ROUTER_PREFIX))
            raise ScenarioError(
                f"{source}: [[faults]] at t = {f.t:g}: {f.kind} of {name}, a router this run "
                f"does not start; " + (f"its site routers are {routers}" if routers else
                                       "site routers run under `rigidswarm netns --sites S`"))


def _check_fault_links(faults: Sequence[Fault], weights: Weights, source: Path | None) -> None:
    """A link fault must name a link of the design (else it would be logged as a real fault
    and change nothing). The design is known in advance only until the first fault that can
    change it (any but a kill or restart of the designer: loss can make a link dead too), so
    only the faults up to that instant are checked: a later one may name a link a heal adds."""
    links = design_links(weights)
    t_change = min((f.t for f in faults if f.target != DESIGNER), default=math.inf)
    for f in faults:
        if f.t <= t_change and f.link is not None and f.link not in links:
            raise ScenarioError(
                f"{source}: [[faults]] at t = {f.t:g}: {f.kind} of link {f.link[0]}-{f.link[1]}, "
                f"which is not in the design (epoch {weights.epoch} links: "
                f"{' '.join(f'{i}-{j}' for i, j in sorted(links))}); name one of those links")


def designer_refusals(log: Path) -> list[str]:
    """The re-designs the designer refused, as it logged them (`REFUSAL`; a heal with no valid
    stress keeps the old epoch): summary.json's ``redesign_refused``."""
    lines = log.read_text(errors="replace").splitlines() if log.is_file() else []
    return [line.removeprefix("[designer] ") for line in lines if REFUSAL in line]


def _last_line(log: Path) -> str:
    """The last line a process wrote to its log (its error), without the command's prefix."""
    lines = log.read_text(errors="replace").strip().splitlines() if log.is_file() else []
    return lines[-1].split(": error: ", 1)[-1] if lines else "(its log is empty)"


def _load_reports(out: Path, n: int) -> dict[int, AgentReport]:
    """The agents' exit reports that are there (an agent killed before it wrote one has none;
    a file that is not a report is warned about)."""
    reports = {}
    for i in range(n):
        try:
            reports[i] = AgentReport.load(out / "agents" / f"agent-{i}.json")
        except OSError:
            continue
        except ReportError as exc:
            print(f"warning: {exc}", file=sys.stderr, flush=True)
    return reports


def _counts_from_reports(reports: dict[int, AgentReport]) -> dict[tuple[int, int],
                                                                  tuple[int, int, int, int]]:
    """(receiver, sender) → (expected, received, dropped, faulted) from the agents' exit
    reports."""
    return {(i, j): (link.expected, link.received, link.dropped, link.faulted)
            for i, rep in reports.items() for j, link in rep.links.items()}


def safety_summary(sc: Scenario, reports: dict[int, AgentReport]) -> dict[str, Any]:
    """summary.json's ``safety`` (with ``[safety]``): d_s, whether the closest approach (the
    monitor's, ``closest_approach``) kept it, and each reporting agent's `SafetyReport`: the
    commands it filtered and changed, its nearest sensed agent, its cell frames."""
    return {"min_distance": sc.safety.min_distance, "agents": {
        str(i): None if r.safety is None else asdict(r.safety) for i, r in sorted(reports.items())}}


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f} ms"


def robots_summary(out: Path, reports: dict[int, AgentReport]) -> dict[str, Any]:
    """summary.json's ``robots`` (``[run] robots``): per reporting agent its `RobotReport`
    (pose source, commands sent, stale-pose stops, pose age), and the world's report
    (``world.json``: its ticks, each robot's commands heard and watchdog stops; None if the
    world wrote none)."""
    world = out / "world.json"
    try:
        world_report = json.loads(world.read_text())
    except (OSError, ValueError):
        world_report = None
    return {"agents": {str(i): None if r.robot is None else asdict(r.robot)
                       for i, r in sorted(reports.items())}, "world": world_report}


def bodies_summary(sc: Scenario, monitor: Monitor, reports: dict[int, AgentReport]) -> dict[str, Any]:
    """summary.json's ``bodies``: the body flown and, per agent that reported, the fraction of
    its ticks a limit acted (``saturated_fraction``; None for a leader, which is placed) and
    its final position error ‖z_i − z*_i‖ in metres (the target at the last frame's time,
    `Monitor.targets`)."""
    ids = sorted(i for i, r in reports.items() if r.position is not None
                 and len(r.position) == sc.formation.dim)
    z = np.array([reports[i].position for i in ids], dtype=float).reshape(-1, sc.formation.dim)
    errors = np.linalg.norm(z - monitor.targets(ids, z), axis=1) if ids else np.zeros(0)
    return {"body": sc.run.body.to_dict(), "agents": {
        str(i): {"saturated_fraction": reports[i].saturated_fraction,
                 "final_error_m": float(e) if np.isfinite(e) else None}
        for i, e in zip(ids, errors, strict=True)}}
