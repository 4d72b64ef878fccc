"""A leader killed and restarted mid-maneuver in async mode resumes the maneuver where the swarm
is (issue 15, point 4): agents report their maneuver origin in health (`t0`), the designer
announces the median as the weights' `t_start`, and a restarted agent adopts it before its first
tick. Real processes (router, designer, agents); the tracking error comes from the recording."""

from __future__ import annotations

import signal
from typing import Any

import numpy as np

from rigidswarm.orchestrator.recorder import rrd_contents, verify_rrd

TOL = 1e-3
# A hexagon led by 0, 2, 4 turns by 90° while growing by half and moving right over t = 20 … 140.
# Leader 2 is killed at t = 50 and restarted at t = 100: replaying the maneuver from its own start
# it would still be turning until t ≈ 240 and hold the formation off the target after t = 140.
# 50 simulated s are 4 s of wall time for the designer to see it gone and promote a follower (a
# restart at t = 65, 1.2 s, came before the designer had weighed the token on a busy machine).
SCENARIO = {
    "formation": {"shape": "polygon:6", "leaders": [0, 2, 4]},
    "design": {"stale_after": 0.3},
    "run": {"mode": "async", "rate": 25, "dt": 0.5, "gain": 1.0, "duration": 200, "seed": 5,
            "spread": 0.3},
    "maneuver": {"via": [{"t": 20},
                         {"t": 140, "A": [[0.0, -1.5], [1.5, 0.0]], "b": [2.0, 0.0]}]},
}
FAULTS = [{"t": 50, "kill": 2}, {"t": 100, "restart": 2}]


def _errors(rrd: Any, t0: float, t1: float) -> np.ndarray:
    t = np.array(rrd.column("/metrics/tracking_error", "sim_time")[1:]) / 1e9
    e = np.array([r[0] for r in rrd.column("/metrics/tracking_error", "Scalars:scalars")[1:]])
    return e[(t >= t0) & (t <= t1)]


def test_restarted_leader_resumes_the_maneuver_where_the_swarm_is(swarm: Any) -> None:
    result = swarm.run(SCENARIO, faults=FAULTS)
    s = result.summary
    ok, text = verify_rrd(result.rrd_path)
    assert ok, text
    rrd = rrd_contents(result.rrd_path)
    assert s["exits"]["agent-2"] == [-signal.SIGKILL, 0]
    assert any("agent 2 publishing again" in e["text"] for e in s["events"]), s["events"]
    # leaders 0 and 4 alone do not span the plane: the summary names the follower promoted
    around = [e for e in s["epochs"] if e["promoted"] and 2 not in e["leaders"]]
    assert around and set(around[0]["promoted"]) <= {1, 3, 5}, s["epochs"]
    assert set(around[0]["leaders"]) == {0, 4, *around[0]["promoted"]}
    # the swarm follows the maneuver's end state again well before a replay would have ended
    settled = _errors(rrd, 160, 190)
    assert settled.size and settled.max() < TOL, settled.max()
    assert result.exit_code == 0 and s["final_tracking_error"] < TOL
