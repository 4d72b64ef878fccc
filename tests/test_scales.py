"""Formations in odd units: a swarm a few micrometres across and one at UTM-like coordinates
(offsets of 1e6). The verdict of a run and what its recording shows must not depend on the unit
of the coordinates."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rigidswarm.model.formations import load_formation
from rigidswarm.orchestrator.summary import TOL


def formation_file(tmp_path: Path, positions: np.ndarray, name: str) -> str:
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps({"positions": positions.tolist()}))
    return str(path)


def test_a_micrometre_swarm_is_not_converged_before_it_moves(swarm: Any, tmp_path: Path) -> None:
    """The octahedron scaled to 1e-6 starts 0.3 of its size off target and flies two steps: far
    from converged at any unit. With a fixed tolerance of 1e-3 (in the unit of the coordinates)
    the summary called it converged from t = 0."""
    tiny = load_formation("octahedron").positions * 1e-6
    scenario = {"formation": {"shape": formation_file(tmp_path, tiny, "tiny-octahedron")},
                "run": {"mode": "sync", "rate": 25, "dt": 0.5, "duration": 1.0, "seed": 1,
                        "spread": 0.3e-6}}
    result = swarm.run(scenario)
    s = result.summary
    assert s["tolerance"] == pytest.approx(TOL * 1e-6)  # the octahedron's extent is 1
    assert s["final_tracking_error"] > 10 * s["tolerance"]
    assert not s["converged"] and not result.converged and result.exit_code == 1
