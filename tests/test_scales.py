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
from rigidswarm.orchestrator.recorder import rrd_contents, verify_rrd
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


def test_a_utm_swarm_keeps_its_shape_in_the_recording(swarm: Any, tmp_path: Path) -> None:
    """The cube with its centre, 10 m a side, at UTM-like coordinates (4.5e5, 5.4e6, 120):
    float32 resolves 0.5 m there, so positions stored as they are lost a twentieth of the
    formation. Recorded relative to the stored origin, the target (P itself: the leaders hold)
    and the edges come back to 1e-6 of the formation's size."""
    utm = load_formation("cube").positions * 5.0 + [450000.3, 5400000.7, 120.1]
    scenario = {"formation": {"shape": formation_file(tmp_path, utm, "utm-cube"),
                              "leaders": [0, 3, 5, 6]},
                "run": {"mode": "sync", "rate": 25, "dt": 0.5, "duration": 2.0, "seed": 1,
                        "spread": 1.0}}
    result = swarm.run(scenario)
    ok, text = verify_rrd(result.rrd_path)
    assert ok, text
    rrd = rrd_contents(result.rrd_path)
    stored = rrd.column("/coordinates", "origin")
    origin = np.array(stored[0] if stored else [0.0, 0.0, 0.0], dtype=float)
    size = np.linalg.norm(utm - utm.mean(axis=0), axis=1).max()
    target = np.array(rrd.column("/swarm/target", "Points3D:positions")[-1]) + origin
    assert np.abs(target - utm).max() < 1e-6 * size
    agents = np.array(rrd.column("/swarm/agents", "Points3D:positions")[-1]) + origin
    ends = np.array(rrd.column("/swarm/edges/positive", "LineStrips3D:strips")[-1]) + origin
    gap = np.linalg.norm(ends[:, :, None, :] - agents[None, None], axis=-1).min(axis=-1)
    assert ends.shape[1:] == (2, 3) and gap.max() < 1e-6 * size  # every edge ends at an agent
    radii = rrd.column("/swarm/agents", "Points3D:radii")[-1]
    assert min(radii) == pytest.approx(0.06 * size, rel=1e-6)  # drawn at the formation's scale
