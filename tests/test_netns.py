"""Across hosts: network namespaces joined by a bridge (orchestrator/netns.py), real faults on
real links (nftables loss and drop, link down), and a swarm flown across them
(`rigidswarm netns`). Skips, saying why, where namespaces cannot be made (not root, no iproute2
or nftables); every namespace made is deleted, also when a test fails."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rigidswarm.orchestrator.netns import (
    NETNS_DIR,
    NetnsError,
    NetnsLab,
    loss_ruleset,
    netns_unavailable_reason,
)
from tests.conftest import ECHO_CLIENT, ECHO_SERVER, run_netns

REASON = netns_unavailable_reason()
pytestmark = pytest.mark.skipif(REASON is not None, reason=f"network namespaces: {REASON}")


def _echo(lab: NetnsLab, client: int, server: int, timeout: float = 1.0) -> str:
    r = lab.run(lab.hosts[client], [sys.executable, "-c", ECHO_CLIENT,
                                    lab.hosts[server].address, str(timeout)])
    return r.stdout.strip()


def _existing(names: list[str]) -> list[str]:
    return [n for n in names if (NETNS_DIR / n).exists()]


def test_loss_ruleset_is_numgen_drop_both_ways() -> None:
    text = loss_ruleset(30)
    assert text.count("numgen random mod 100 < 30 drop") == 2
    assert 'iifname "eth0"' in text and 'oifname "eth0"' in text
    assert "numgen" not in loss_ruleset(100) and loss_ruleset(100).count(" drop") == 2
    assert "chain" not in loss_ruleset(0)
    with pytest.raises(NetnsError, match="between 0 and 100"):
        loss_ruleset(120)


def test_hosts_talk_over_real_links_until_cut_or_down_and_everything_is_removed() -> None:
    with NetnsLab(3) as lab:
        names = lab.namespaces
        assert len(_existing(names)) == 4  # switch + 3 hosts
        root_addrs = subprocess.run(["ip", "-o", "addr"], capture_output=True, text=True).stdout
        assert all(h.address not in root_addrs for h in lab.hosts)  # only inside namespaces
        server = lab.popen(lab.hosts[0], [sys.executable, "-c", ECHO_SERVER,
                                          lab.hosts[0].address],
                           stdout=subprocess.PIPE, text=True)
        try:
            assert server.stdout.readline().strip() == "listening"
            assert _echo(lab, 1, 0) == "ping"
            assert _echo(lab, 2, 0) == "ping"
            lab.cut(lab.hosts[1])
            assert "drop" in lab.rules(lab.hosts[1])
            assert _echo(lab, 1, 0) == "TimeoutError"  # silently dropped
            assert _echo(lab, 2, 0) == "ping"  # the other link is untouched
            lab.restore(lab.hosts[1])
            assert _echo(lab, 1, 0) == "ping"
            lab.link_down(lab.hosts[2])
            assert _echo(lab, 2, 0) in ("TimeoutError", "OSError")
            lab.restore(lab.hosts[2])
            assert _echo(lab, 2, 0, timeout=3.0) == "ping"
        finally:
            server.kill()
            server.wait()
    assert _existing(names) == []


def test_namespaces_are_removed_when_the_body_or_the_build_fails() -> None:
    with pytest.raises(RuntimeError, match="boom"), NetnsLab(2) as lab:
        names = lab.namespaces
        raise RuntimeError("boom")
    assert _existing(names) == []
    with NetnsLab(1, prefix="rsnetdup") as first:
        # a second lab with the same names fails half-way and removes what it made
        with pytest.raises(NetnsError, match="already exists"), NetnsLab(1, prefix="rsnetdup"):
            pass
        assert len(_existing(first.namespaces)) == 2  # the first lab's are untouched
    assert _existing(["rsnetdup-sw", "rsnetdup-h0"]) == []


SCENARIO = """
name = "across"
[formation]
shape = "xiao-6"
leaders = [0, 1, 2]
[design]
stale_after = 0.3
[run]
mode = "async"
rate = 20
dt = 1.0
gain = 1.5
duration = 660
seed = 7
spread = 0.8
[record]
figures = false  # the figures are test_operator_sweep's
"""


def test_swarm_flies_across_namespaces_survives_loss_and_heals_a_downed_link(
        tmp_path: Path) -> None:
    from rigidswarm.orchestrator.recorder import rrd_contents

    scenario = tmp_path / "across.toml"
    scenario.write_text(SCENARIO)
    out = tmp_path / "run"
    proc, left = run_netns(
        [sys.executable, "-m", "rigidswarm.orchestrator.cli", "netns", str(scenario), "--out", str(out),
         "--no-progress", "--lease-ms", "3000", "--stale-after", "2",
         "--net", "130:loss:30", "--net", "200:loss:0", "--net", "230:down:4"], timeout=150)
    assert left == [], "namespaces left behind"
    summary = json.loads((out / "summary.json").read_text())
    events = [e["text"] for e in summary["events"]]
    assert proc.returncode == 0, (proc.stderr[-2000:], events)

    rec = rrd_contents(out / "run.rrd")
    col = rec.columns["/metrics/tracking_error"]
    t = np.asarray(col["sim_time"]) / 1e9
    err = np.asarray([v[0] for v in col["Scalars:scalars"]])
    # the formation converged across the namespaces, and 30 % packet loss on every real link
    # (t = 130 ... 200) did not undo it (TCP turns loss into stalls: a staleness bound of 2 s
    # rides them out; the agents' default 0.5 s drops links during stalls and distorts; a
    # 1 s lease let a session expire in a stall: 3 s, so only the downed link is a death)
    window = (t >= 150) & (t < 230)
    assert window.any() and err[window].max() < 1e-3, err[window].max()

    # agent 4's link went down: its lease ran out, the designer re-designed without it
    assert any("down on agent 4's link" in e for e in events)
    death = [e for e in summary["events"] if e["kind"] == "death"]
    assert [e["text"] for e in death] == ["agent 4 liveliness token gone"]
    assert death[0]["t"] >= 230
    healed = [ep for ep in summary["epochs"] if ep["t"] >= death[0]["t"]]
    assert healed and healed[0]["agents"] == [0, 1, 2, 3, 5] and healed[0]["valid"]
    # ... and the remaining five re-converged
    assert summary["converged"] is True
    assert summary["final_tracking_error"] < 1e-3
    assert all(summary["exits"][f"agent-{i}"] == 0 for i in (0, 1, 2, 3, 5))
