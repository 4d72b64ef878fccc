"""The command lines of a swarm's processes, built once for every way of starting them
(`rigidswarm run` spawns them here, `rigidswarm compose` writes them into containers)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import PurePath
from typing import Any


def _fmt(x: float) -> str:
    return repr(float(x))


def agent_argv(scenario: Any, i: int, *, launcher: Sequence[str] = ("rigidswarm", "agent"),
               connect: str | None = None, initial: Any = None, steps: int | None = None,
               report: PurePath | str | None = None, extra: Sequence[str] = ()) -> list[str]:
    """Agent ``i``'s command line for ``scenario`` (an `orchestrator.scenario.Scenario`).

    The stress, leaders, target and maneuver come with the designer's weights epochs, so only
    the loop settings of ``[run]`` are passed. ``initial`` defaults to the scenario's initial
    position of agent i; ``steps`` None means "fly until the swarm's ``stop``"; ``connect``
    None leaves the endpoint to ``$RIGIDSWARM_CONNECT``.
    """
    run = scenario.run
    z0 = scenario.initial_positions[i] if initial is None else initial
    argv = [*launcher, "--swarm", scenario.swarm, "--id", str(i)]
    if connect is not None:
        argv += ["--connect", connect]
    argv += ["--mode", run.mode, "--rate", _fmt(run.rate), "--dt", _fmt(run.dt),
             "--gain", _fmt(run.gain), "--initial=" + ",".join(_fmt(v) for v in z0)]
    if steps is not None:
        argv += ["--steps", str(steps)]
    if report is not None:
        argv += ["--report", str(report)]
    if run.timeout is not None:
        argv += ["--sync-timeout", _fmt(run.timeout)]
    if run.comm_range is not None:
        argv += ["--comm-range", _fmt(run.comm_range)]
    return argv + list(extra)
