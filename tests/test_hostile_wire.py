"""A hostile or unlucky network against running processes (real router, real agents, a real
designer on loopback): each message here once broke a swarm for good or wedged a process.

(a) one weights epoch whose Euler step diverges (stresses × 10³⁰⁰) sent to agents flying a
    design file: before, they switched to it, their states went to ±inf/NaN and no later good
    epoch could bring them back; now it is dropped and counted (``unstable``) and they converge.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from rigidswarm.designer.p1 import design_sparse_stress
from rigidswarm.model.formations import load_formation
from rigidswarm.wire import keys
from rigidswarm.wire.messages import Weights
from rigidswarm.wire.session import ZenohOptions, open_session
from tests.conftest import Processes
from tests.test_agents import (
    ASYNC_GAIN,
    ASYNC_RATE,
    finish,
    spawn_agents,
    swarm_errors,
    wait_for_positions,
)


@pytest.fixture(scope="module")
def polygon(tmp_path_factory: pytest.TempPathFactory):
    design = design_sparse_stress(load_formation("polygon-10"))
    path = tmp_path_factory.mktemp("design") / "polygon-10.json"
    path.write_text(design.to_json())
    return design, path


def test_an_unstable_weights_epoch_is_dropped_and_counted(polygon, procs: Processes, router: str,
                                                          tmp_path: Path) -> None:
    design, path = polygon
    n, swarm = design.formation.n, "unstable"
    w = Weights.from_design_dict(design.to_dict())
    agents = spawn_agents(procs, router, n, swarm, tmp_path, "--weights", str(path),
                          "--mode", "async", "--rate", str(ASYNC_RATE), "--gain", str(ASYNC_GAIN),
                          "--duration", "6", "--seed", "2", "--history")
    bad = Weights(epoch=1, n=w.n, dim=w.dim, edges=tuple((i, j, x * 1e300) for i, j, x in w.edges),
                  leaders=w.leaders, positions=w.positions)
    with open_session(ZenohOptions(connect=(router,))) as s:
        wait_for_positions(s, swarm, n)
        s.put(keys.weights(swarm), bad.encode())
        time.sleep(0.5)
        s.put(keys.weights(swarm), Weights.from_design_dict(design.to_dict(), epoch=2).encode())
        reports = finish(procs, agents, tmp_path)
    for r in reports:
        assert r["drops"].get("unstable", 0) == 1, r["drops"]
        assert 1 not in r["epochs"] and r["epochs"][-1] == 2, r["epochs"]
        assert all(np.isfinite(r["position"])), r["position"]
    _, err = swarm_errors(reports, design.formation.positions)
    assert err[-1] < 1e-3
