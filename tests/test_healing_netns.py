"""Real lossy links (issue 15, point 2): every agent in its own network namespace, nftables
dropping 30 % of the packets on every agent's link, TCP, the agents' default staleness bound.
The swarm must still converge (docs/healing.md §2: a stale neighbour's last value is held, and a
neighbour is stale only while another is fresh). Skips, saying why, where namespaces cannot be
made (not root, no iproute2 or nftables); the namespaces are deleted by `rigidswarm netns`."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from rigidswarm.orchestrator.netns import netns_unavailable_reason
from tests.conftest import run_netns

REASON = netns_unavailable_reason()
pytestmark = pytest.mark.skipif(REASON is not None, reason=f"network namespaces: {REASON}")

LOSS_PERCENT = 30
SCENARIO = """
name = "lossy"
[formation]
shape = "polygon-10"
[run]
mode = "async"
rate = 50
dt = 0.5
gain = 1.0
duration = 300
seed = 0
spread = 0.5
[record]
figures = false  # the figures are test_operator_sweep's
"""


def test_converges_under_30_percent_real_loss_on_every_link(tmp_path: Path) -> None:
    scenario = tmp_path / "lossy.toml"
    scenario.write_text(SCENARIO)
    out = tmp_path / "run"
    # No --stale-after: the agents' default bound. Loss on every link from t = 1 s to the end.
    proc, left = run_netns(
        [sys.executable, "-m", "rigidswarm.orchestrator.cli", "netns", str(scenario),
         "--out", str(out), "--no-progress", "--net", f"1:loss:{LOSS_PERCENT}"], timeout=420)
    stderr = proc.stderr
    assert left == [], "namespaces left behind"
    summary_file = out / "summary.json"
    assert summary_file.exists(), (proc.returncode, stderr[-2000:])
    summary = json.loads(summary_file.read_text())
    events = [e["text"] for e in summary["events"]]
    assert proc.returncode == 0, (stderr[-2000:], events)
    assert any(f"loss {LOSS_PERCENT}" in e or f"{LOSS_PERCENT} %" in e for e in events), events
    # converged below 1e-3 with the loss on, and no agent crashed. Not a time bound: at 50 Hz and
    # dt = 0.5 one second of TCP retransmission backoff is 25 simulated seconds of held values,
    # so the error at t = 100 ranged 1e-7 … 3e-3 over runs (the time is benchmarks/faults.py's)
    assert summary["final_tracking_error"] < 1e-3, (summary["final_tracking_error"], events)
    assert summary["converged"] is True
    failed = {name: code for name, code in summary["exits"].items()
              if name.startswith("agent-") and code != 0}
    assert not failed, (failed, {name: (out / "logs" / f"{name}.log").read_text()[-600:]
                                 for name in failed if (out / "logs" / f"{name}.log").exists()})
    # a lossy link is not a dead one: the design was never torn down to fewer agents
    assert all(len(ep["agents"]) == 10 for ep in summary["epochs"]), summary["epochs"]
