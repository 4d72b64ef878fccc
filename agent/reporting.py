"""What an agent says about its run: the exit report (`wire.report.AgentReport`) built from its
state, and the process figures in it (start-up age, CPU, memory)."""

from __future__ import annotations

import math
import os
import resource
from pathlib import Path
from typing import TYPE_CHECKING

from rigidswarm.agent.clocks import split_clock_skew
from rigidswarm.wire.report import AgentReport, LatencyReport, LinkReport, SafetyReport
from rigidswarm.wire.supervise import peak_rss_mib

if TYPE_CHECKING:
    from rigidswarm.agent.agent import Agent


def quantile(values: list[float], q: float) -> float:
    """The q-quantile with linear interpolation between order statistics (numpy's default).

    >>> quantile([1.0, 2.0, 3.0, 4.0], 0.5)
    2.5
    """
    xs = sorted(values)
    h = (len(xs) - 1) * q
    lo = math.floor(h)
    return xs[lo] + (h - lo) * (xs[min(lo + 1, len(xs) - 1)] - xs[lo])


def latency_report(delays_s: list[float]) -> LatencyReport:
    """Median and 99th percentile of receipt delays, in ms."""
    lat = [v * 1e3 for v in delays_s]
    if not lat:
        return LatencyReport(0, None, None)
    return LatencyReport(len(lat), quantile(lat, 0.5), quantile(lat, 0.99))


def process_age() -> float | None:
    """Seconds since this process started (``starttime`` of /proc/self/stat, 10 ms steps, so
    the interpreter's own start-up is included), None where there is no /proc."""
    try:
        ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        uptime = float(Path("/proc/uptime").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None
    return max(0.0, uptime - ticks / os.sysconf("SC_CLK_TCK"))


def process_cpu() -> float:
    """User + system CPU seconds this process has used."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def agent_report(agent: Agent, elapsed: float) -> AgentReport:
    """The exit report of ``agent``, ``elapsed`` seconds after its first step."""
    cpu = process_cpu()
    cfg, w = agent.cfg, agent.weights
    nbs = agent.links.neighbours
    delays, skew = split_clock_skew({nb.j: nb.delays for nb in agent.links.all()})
    return AgentReport(
        swarm=cfg.swarm, id=cfg.id, mode=cfg.mode, epoch=None if w is None else w.epoch,
        epochs=tuple(agent.epochs_seen), leader=agent.is_leader, step=agent.step,
        ticks=agent.ticks, late_ticks=agent.late_ticks, dt=agent.dt if w else None,
        gain=agent.gain, position=None if agent.z is None else tuple(map(float, agent.z)),
        sent=agent.outbox.seq,
        links={j: LinkReport(nb.received, nb.expected, nb.dropped, nb.used, nb.missed,
                             nb.delayed, agent.faults.judged.get(j, 0))
               for j, nb in nbs.items()},
        drops=dict(agent.drops), latency_ms=latency_report(delays), clock_skew_s=skew,
        elapsed_s=elapsed, cpu_s=cpu, max_rss_mib=peak_rss_mib(),
        stopped_by=agent.stopped_by or "done", startup_s=dict(agent.startup),
        phase_slot=agent.phase,
        history=tuple(map(tuple, agent.history)) if cfg.history else None,
        body=cfg.body.kind if cfg.body is not None else "single",
        saturated_fraction=None if agent.body is None else agent.body.saturated_fraction,
        body_state=None if agent.body is None or agent.body.state is None
        else tuple(float(v) for v in agent.body.state[0]),
        safety=safety_report(agent),
        robot=None if agent.robot is None else agent.robot.report(),
        verification=None if agent.verifier is None else dict(agent.verifier.counts),
        flight_cpu_s=None if agent.flight_cpu0 is None else cpu - agent.flight_cpu0,
    )


def safety_report(agent: Agent) -> SafetyReport | None:
    """The `SafetyReport` of an agent running the safety filter, else None."""
    g = agent.guard
    if g is None:
        return None
    return SafetyReport(
        min_distance=g.min_distance,
        sensing_radius=None if g.sensing is None else g.sensing.radius, filtered=g.ticks,
        changed=g.changed, closest=g.closest if math.isfinite(g.closest) else None,
        sensed_frames=0 if g.sensing is None else g.sensing.received, held=g.held)
