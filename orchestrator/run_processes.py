"""The designer and agent processes of one run: their command lines and their (re)starts.

A run starts the designer once and each agent once; faults kill and restart them
(`orchestrator.faults.FaultInjector` calls `RunProcesses.kill` / `RunProcesses.restart`), and a
designer that died by itself is restarted with backoff (`supervise_designer`, each turn of the
run's loop). A restart picks up the swarm's state from the `Monitor`: a restarted agent rejoins
where it was last seen, with the steps left of the run; a restarted designer goes on with the
epoch the swarm flies (``--resume``: its frame, no copy of it as a new epoch), told of the links
cut and the agents gone (it would not hear their tokens go).
"""

from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rigidswarm.orchestrator.commandlines import agent_argv, world_argv, world_start
from rigidswarm.orchestrator.faults import process_name
from rigidswarm.orchestrator.scenario import DESIGNER, Scenario
from rigidswarm.orchestrator.supervisor import Backoff
from rigidswarm.wire.edges import Edge

if TYPE_CHECKING:
    from rigidswarm.orchestrator.launch import Child, ProcessGroup
    from rigidswarm.orchestrator.monitor import Monitor

WORLD = "world"  # the process name of `rigidswarm world` ([run] robots)
STARTING_PER_CORE = 8  # agents opening their sessions at once, per core (`start_agents`)
STARTING_WAIT_S = 10.0  # the longest an agent's start waits for the ones before
SPARE_SECONDS = 3.0  # agents fly this much longer than the run: the run ends them (designer
# first, then a ctl stop), so no agent finishes by itself while the others still fly


def agent_index(name: str) -> int:
    """``agent-7`` -> 7."""
    return int(name.split("-")[1])


@dataclass
class RunProcesses:
    """Start, kill and restart the run's designer and agents in ``group`` (`ProcessGroup`).

    ``hosted``: this process hosts the router and so starts the designer and the agents;
    attached to a router run elsewhere (``rigidswarm run --attach``) it starts none of them
    and restarts none (`restart` is False). ``services``: the other processes it started
    (`RunConfig.services`, e.g. site routers), restarted with the same command.
    """

    scenario: Scenario
    group: ProcessGroup
    monitor: Monitor
    endpoint: str
    out: Path
    health_period: float
    hosted: bool = True
    services: dict[str, tuple[str, ...]] = field(default_factory=dict)  # name -> argv
    backoff: Backoff = field(default_factory=Backoff)

    @property
    def spare(self) -> int:
        """The steps each agent gets beyond the run's (`SPARE_SECONDS` of them)."""
        return math.ceil(SPARE_SECONDS * self.scenario.run.rate)

    def agent_argv(self, i: int, z0: np.ndarray, steps: int) -> list[str]:
        return agent_argv(self.scenario, i, launcher=(sys.executable, "-m", "rigidswarm.agent"),
                          connect=self.endpoint, initial=z0, steps=steps,
                          report=self.out / "agents" / f"agent-{i}.json",
                          extra=("--health-period", f"{self.health_period:g}"))

    def designer_argv(self, resume: Path | None = None, dead_links: Iterable[Edge] = (),
                      gone_agents: Iterable[int] = ()) -> list[str]:
        sc = self.scenario  # the designer reads it from its file (`engine.run_scenario` checks)
        argv = [sys.executable, "-m", "rigidswarm.orchestrator.cli", "designer", "--scenario",
                str(Path(str(sc.source)).resolve()), "--swarm", sc.swarm, "--connect", self.endpoint,
                "--parent-pid", str(os.getpid()), "--last-step", str(sc.run.steps)]
        if resume is not None:
            argv += ["--resume", str(resume)]
        if dead := sorted(dead_links):
            argv += ["--dead-links", ",".join(f"{i}-{j}" for i, j in dead)]
        if gone := sorted(gone_agents):
            argv += ["--gone-agents", ",".join(map(str, gone))]
        return argv

    def start_designer(self) -> Child:
        return self.group.spawn(DESIGNER, self.designer_argv())

    def start_agents(self, stop: threading.Event, poll: Callable[[], object] | None = None
                     ) -> None:
        """Every agent from its initial position, for the run's steps; none more once ``stop``
        is set (Ctrl-C before the first weights or while spawning). With ``poll`` (which feeds
        the monitor), at most `STARTING_PER_CORE` per core are opening their sessions at once
        (spawned, token not seen yet; each waits `STARTING_WAIT_S` at most): two hundred
        sessions opened together held two cores at load 300 for minutes."""
        sc = self.scenario
        if sc.run.robots is not None and self.hosted and not stop.is_set():
            self.start_world()
        starting = STARTING_PER_CORE * (os.cpu_count() or 1)
        for i in range(sc.formation.n if self.hosted else 0):
            deadline = time.monotonic() + STARTING_WAIT_S
            while poll is not None and not stop.is_set() and time.monotonic() < deadline and \
                    i - len(self.monitor.alive & set(range(i))) >= starting:
                poll()
                time.sleep(0.01)
            if stop.is_set():
                break
            self.group.spawn(process_name(i), self.agent_argv(i, sc.initial_positions[i],
                                                            sc.run.steps + self.spare))

    def start_world(self) -> Child:
        """`rigidswarm world` with a robot per agent (``[run] robots``; the agents wait for
        their robots' first poses)."""
        start = self.out / "world-start.json"
        start.write_text(json.dumps(world_start(self.scenario)) + "\n")
        return self.group.spawn(WORLD, world_argv(
            self.scenario, start, launcher=(sys.executable, "-m", "rigidswarm.orchestrator.cli"),
            connect=self.endpoint, report=self.out / "world.json"))

    def restart(self, name: str) -> bool:
        """Start process ``name`` again (a ``restart`` fault, or the designer's supervision);
        False if it runs already or this run starts no processes."""
        child = self.group.children.get(name)
        if not self.hosted or (child is not None and child.running()):
            return False
        if name in self.services:  # e.g. a site's router: the same command again
            self.group.spawn(name, self.services[name])
            return True
        m = self.monitor
        if name == DESIGNER:
            resume = None
            if m.weights is not None:  # the epoch the swarm flies, its frame: no copy of it
                resume = self.out / "designer-resume.weights"
                resume.write_bytes(m.weights.encode())
            self.group.spawn(name, self.designer_argv(resume, m.cut, m.gone))
            self.backoff.started(time.monotonic())
            return True
        i = agent_index(name)
        z = m.latest.get(i, self.scenario.initial_positions[i])  # rejoin where it was
        m.restarted(i, z)
        self.group.spawn(name, self.agent_argv(
            i, z, max(1, self.scenario.run.steps - m.next_step) + self.spare))
        return True

    def kill(self, name: str) -> bool:
        """SIGKILL process ``name`` (a ``kill`` fault); False if it was not running."""
        return self.group.kill(name) is not None

    def supervise_designer(self) -> None:
        """Restart a dead designer with backoff (`orchestrator.supervisor.Backoff`); its death
        and its restart are events of the run."""
        child = self.group.children.get(DESIGNER)
        if not self.hosted or child is None or child.running():
            return
        now = time.monotonic()
        if self.backoff.died_at is None:
            wait = self.backoff.died(now)
            self.monitor.event("death", f"designer exited with {child.proc.returncode}; "
                                        f"restarting it in {wait:g} s", "WARN")
        elif self.backoff.due(now):
            self.restart(DESIGNER)
            self.monitor.event("restart", f"designer restarted (restart {self.backoff.restarts}"
                                          f"), resuming epoch {self.monitor.weights.epoch}",
                               "WARN")

    def agents(self) -> list[Child]:
        return [c for name, c in self.group.children.items() if name.startswith("agent")]

    def agents_running(self) -> bool:
        return any(c.running() for c in self.agents())
