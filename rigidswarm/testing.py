"""A pytest plugin for testing your own formations, scenarios and controllers on a real swarm.

Installed with rigidswarm (entry point ``pytest11``), it gives every test a ``swarm`` fixture:
a scenario (a dict as in a scenario TOML file, or a file) in, a `RunResult` out. The run is
real: this process hosts the Zenoh router, the designer and each agent are their own OS
processes, faults are injected on the swarm's clock while it flies, and the run folder
(summary.json, run.rrd) lands under the test's ``tmp_path``.

Example (a test file of your own)::

    def test_my_formation_survives_a_cut(swarm):
        result = swarm.run({"formation": {"shape": "my-formation.json", "leaders": [0, 1, 2]},
                            "run": {"duration": 60, "rate": 25}},
                           faults=[{"t": 20, "cut": [3, 5]}, {"t": 0, "loss": {"p": 0.2}}])
        assert result.converged
        assert len(result.summary["epochs"]) == 2  # the designer healed the cut

``faults`` are `[[faults]]` entries (``cut``, ``restore``, ``loss``, ``burst``, ``kill``,
``restart``; see docs/running.md) appended to the scenario's own; ``on_tick(t, event)`` is
called every loop turn with the swarm's simulated time, for anything else you want to do to it.
"""

from __future__ import annotations

import tomllib
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import pytest


class Swarm:
    """Flies scenarios for one test; every run gets its own folder and swarm name."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp_path = tmp_path

    def scenario_dict(self, scenario: Mapping[str, Any] | str | Path,
                      faults: Sequence[Mapping[str, Any]] = ()) -> dict[str, Any]:
        """The scenario as a dict, with ``faults`` appended and a unique name and swarm."""
        if isinstance(scenario, Mapping):
            data = {k: v for k, v in scenario.items()}
            base = Path.cwd()
        else:
            path = Path(scenario)
            data = tomllib.loads(path.read_text())
            base = path.resolve().parent
        shape = data.get("formation", {}).get("shape")
        if isinstance(shape, str) and (base / shape).is_file():
            data["formation"] = {**data["formation"], "shape": str((base / shape).resolve())}
        tag = uuid.uuid4().hex[:8]
        data["name"] = f"{data.get('name', 'test')}-{tag}"
        data["swarm"] = f"t{tag}"
        data["faults"] = [*data.get("faults", []), *faults]
        if not data["faults"]:
            del data["faults"]
        return data

    def run(self, scenario: Mapping[str, Any] | str | Path, *,
            faults: Sequence[Mapping[str, Any]] = (),
            on_tick: Callable[[float, Callable[..., None]], None] | None = None,
            progress: bool = False) -> Any:
        """Fly ``scenario`` (plus ``faults``) to its end; returns its `RunResult`."""
        from rigidswarm.orchestrator.engine import RunConfig, run_scenario
        from rigidswarm.orchestrator.scenario import load_scenario
        from rigidswarm.orchestrator.scenario_file import write_scenario

        data = self.scenario_dict(scenario, faults)
        out = self.tmp_path / data["name"]
        sc = load_scenario(write_scenario(data, out / "scenario.toml"))
        return run_scenario(RunConfig(sc, out, progress=progress, on_tick=on_tick))


@pytest.fixture
def swarm(tmp_path: Path) -> Iterator[Swarm]:
    """Fly a real swarm: ``swarm.run(scenario, faults=[...]) -> RunResult``."""
    yield Swarm(tmp_path)
