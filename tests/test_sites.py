"""Sites (orchestrator/sites.py, docs/sites.md): a Zenoh router per site, the routers linked over a
backbone, agents clients of their own site's router; cutting a site's uplink is detected (the
hub loses the site's liveliness tokens) and designed around, and the site re-joins when the
uplink comes back. Real namespaces, real routers, real agents; the tests that need them skip,
saying why, where namespaces cannot be made."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rigidswarm.orchestrator.netns import NETNS_DIR, NetnsLab, netns_unavailable_reason
from rigidswarm.orchestrator.scenario import ScenarioError, parse_scenario_text
from rigidswarm.orchestrator.sites import (
    NetFault,
    NetSpecError,
    assign_sites,
    parse_net_fault,
    router_peers,
)
from rigidswarm.wire.report import AgentReport
from tests.conftest import ECHO_CLIENT, ECHO_SERVER, run_netns

ROOT = Path(__file__).resolve().parents[1]
REASON = netns_unavailable_reason()
needs_netns = pytest.mark.skipif(REASON is not None, reason=f"network namespaces: {REASON}")


@pytest.mark.parametrize(("shape", "sites"), [("random:60:2:seed=1", 3), ("grid:4x5", 4),
                                              ("cube", 2), ("polygon:7", 7)])
def test_sites_are_strips_of_nearly_equal_size_along_the_principal_axis(shape: str,
                                                                        sites: int) -> None:
    from rigidswarm.model.formations import load_formation

    p = load_formation(shape).positions
    site = np.array(assign_sites(p, sites))
    sizes = np.bincount(site, minlength=sites)
    assert sizes.sum() == len(p) and sizes.max() - sizes.min() <= 1 and sizes.min() >= 1
    centred = p - p.mean(axis=0)
    axis = np.linalg.svd(centred)[2][0]
    proj = centred @ axis
    ranges = sorted((proj[site == s].min(), proj[site == s].max()) for s in range(sites))
    # consecutive strips do not interleave along the axis
    assert all(a[1] <= b[0] + 1e-9 for a, b in itertools.pairwise(ranges))
    assert assign_sites(p, sites) == assign_sites(p.copy(), sites)  # deterministic
    with pytest.raises(NetSpecError, match="sites for"):
        assign_sites(p, len(p) + 1)


def test_net_specs_name_agents_or_site_uplinks_and_bad_ones_say_why() -> None:
    assert parse_net_fault("60:cut:site1", 12, 3) == NetFault(60.0, "cut", None, None, 1)
    assert parse_net_fault("5:loss:20:site0", 12, 3) == NetFault(5.0, "loss", None, 20.0, 0)
    assert parse_net_fault("5:loss:20", 12, 3) == NetFault(5.0, "loss", None, 20.0, None)
    assert parse_net_fault("9:down:11", 12) == NetFault(9.0, "down", 11)
    assert "site 1's uplink" in parse_net_fault("60:restore:site1", 12, 3).describe()
    for text, why in [("60:cut:site3", "site 3 is not in 0..2"), ("60:cut:12", "agent 12"),
                      ("60:cut", "write T:loss"), ("x:cut:1", "write T:loss"),
                      ("60:melt:1", "write T:loss"), ("-1:cut:1", "write T:loss"),
                      ("60:loss:120", "write T:loss")]:
        with pytest.raises(NetSpecError, match=why):
            parse_net_fault(text, 12, 3)
    with pytest.raises(NetSpecError, match="no sites"):
        parse_net_fault("60:cut:site0", 12, 0)
    assert router_peers(2, "mesh") == (0, 1) and router_peers(2, "star") == ()


def test_a_site_that_re_joins_gets_the_first_design_back_without_a_solve() -> None:
    """The designer re-designs around a lost site (promoting a follower: leader 7 is in it) and,
    when every agent is back, returns epoch 0's design itself rather than healing towards it."""
    from rigidswarm.designer.swarm import SwarmDesigner

    sc = parse_scenario_text(BASE)
    site = assign_sites(sc.formation.positions, 3)
    state = SwarmDesigner(sc.formation, sc.design.params)
    first = state.start()
    for i in (i for i in range(12) if site[i] == 2):
        state.agent_left(i)
    around = state.update()
    assert around is not None and around.agents == tuple(i for i in range(12) if site[i] != 2)
    keep = list(around.agents)
    eig = np.linalg.eigvalsh(around.design.omega[np.ix_(keep, keep)])
    assert eig[0] > -1e-9 and (eig > 1e-9).sum() == len(keep) - 3  # PSD, rank n - D - 1
    assert "promoted" in around.reason and set(around.design.formation.leaders) - {0, 1, 7}
    for i in range(12):
        state.agent_joined(i)
    back = state.update()
    assert back is not None and back.number == 2 and back.agents == tuple(range(12))
    assert back.design.edges == first.design.edges
    np.testing.assert_allclose(back.design.weights, first.design.weights, rtol=0, atol=1e-12)
    assert back.design.check().valid


BASE = """
[formation]
shape = "random:12:2:seed=3"
leaders = [1, 0, 7]
"""


def test_the_netns_table_is_validated_with_the_key_named() -> None:
    sc = parse_scenario_text(BASE + '[netns]\nsites = 3\nnet = ["200:cut:site2"]\n')
    assert (sc.netns.sites, sc.netns.topology, sc.netns.net) == (3, "mesh", ("200:cut:site2",))
    assert parse_scenario_text(BASE).netns.sites == 0
    for table, why in [("sites = 13", r"\[netns\]\.sites: must be an integer 0\.\.12"),
                       ("sites = true", r"\[netns\]\.sites"),
                       ('topology = "ring"', r"\[netns\]\.topology: 'ring' is not allowed"),
                       ('sites = 2\nnet = ["1:cut:site2"]', r"\[netns\]\.net #1 .*site 2 is not"),
                       ('net = "1:cut:3"', r"\[netns\]\.net: must be a list of strings"),
                       ("site = 3", r"\[netns\]: unknown key 'site'; did you mean 'sites'")]:
        with pytest.raises(ScenarioError, match=why):
            parse_scenario_text(BASE + "[netns]\n" + table + "\n")


def test_bad_sites_on_the_command_line_exit_2_with_one_line(tmp_path: Path) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text(BASE)
    for flags, why in [(["--sites", "13"], "--sites 13: give 0 (no sites) .. 12"),
                       (["--sites", "3", "--net", "1:cut:site3"], "site 3 is not in 0..2")]:
        proc = subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", "netns",
                               str(scenario), "--out", str(tmp_path / "run"), *flags],
                              cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and why in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()


@needs_netns
def test_site_lans_reach_only_their_gateway_and_a_cut_uplink_cuts_the_gateway_off() -> None:
    with NetnsLab(3, site_of=[None, 0, 1]) as lab:
        hub, a, b = lab.hosts
        assert (hub.address, a.address, b.address) == ("10.77.0.1", "10.77.1.2", "10.77.2.2")
        assert [(s.lan_address, s.uplink.address) for s in lab.sites] == \
            [("10.77.1.1", "10.77.0.2"), ("10.77.2.1", "10.77.0.3")]
        names = lab.namespaces
        assert len(names) == 6  # backbone, 2 gateways, 3 hosts (the hub is host 0)
        servers = [lab.popen(where, [sys.executable, "-c", ECHO_SERVER, address],
                             stdout=subprocess.PIPE, text=True)
                   for where, address in ((hub, hub.address), (lab.sites[0].netns,
                                                              lab.sites[0].lan_address))]
        try:
            assert all(s.stdout.readline().strip() == "listening" for s in servers)

            def ping(where: object, address: str) -> str:
                return lab.run(where, [sys.executable, "-c", ECHO_CLIENT, address, "1.0"]).stdout.strip()

            assert ping(a, lab.sites[0].lan_address) == "ping"  # an agent reaches its gateway
            assert ping(a, hub.address) == "OSError"  # ... but no IP route to the backbone
            assert ping(lab.sites[0].netns, hub.address) == "ping"  # the gateway does
            lab.cut(lab.sites[0].uplink)
            assert "drop" in lab.rules(lab.sites[0].uplink)
            assert ping(lab.sites[0].netns, hub.address) == "TimeoutError"
            assert ping(lab.sites[1].netns, hub.address) == "ping"  # the other site is fine
            assert ping(a, lab.sites[0].lan_address) == "ping"  # the LAN too
            lab.restore(lab.sites[0].uplink)
            assert ping(lab.sites[0].netns, hub.address) == "ping"
        finally:
            for s in servers:
                s.kill()
                s.wait()
    assert [n for n in names if (NETNS_DIR / n).exists()] == []


SCENARIO = """
name = "sites-12"
[formation]
shape = "random:12:2:seed=3"
leaders = [1, 0, 7]
[design]
stale_after = 1.0
[run]
mode = "async"
rate = 20
dt = 1.0
gain = 1.5
duration = 600
seed = 7
spread = 0.5
[netns]
sites = 3
net = ["200:cut:site2"]
[record]
figures = false  # the figures are test_operator_sweep's
"""


# The uplink comes back 360 steps (18 s) after the cut: room for the lease, the designer's
# re-design and the recorder hearing it on a loaded machine (CI once saw no epoch inside a 9 s
# window).
RESTORE = 560
CUT_AND_RESTORE = SCENARIO.replace("duration = 600", f"duration = {RESTORE + 220}")


@needs_netns
def test_a_cut_site_is_designed_around_and_rejoins_when_its_uplink_is_back(
        tmp_path: Path) -> None:
    scenario = tmp_path / "sites.toml"
    scenario.write_text(CUT_AND_RESTORE)
    sc = parse_scenario_text(CUT_AND_RESTORE)
    site = assign_sites(sc.formation.positions, 3)
    cut = sorted(i for i in range(12) if site[i] == 2)
    assert 7 in cut  # a leader is in the cut site: a follower must be promoted
    out = tmp_path / "run"
    proc, left = run_netns(
        [sys.executable, "-m", "rigidswarm.orchestrator.cli", "netns", str(scenario),
         "--out", str(out), "--no-progress", "--lease-ms", "1000", "--stale-after", "2",
         "--net", f"{RESTORE}:restore:site2"], timeout=240)
    assert left == [], "namespaces left behind"
    summary = json.loads((out / "summary.json").read_text())
    events = summary["events"]
    assert proc.returncode == 0, (proc.stderr[-2000:], [e["text"] for e in events])
    assert "3 sites (mesh)" in proc.stderr

    # the cut: exactly the cut site's agents die, after the cut, and the designer re-designs
    # for the other eight with a follower promoted (the leaders 0 and 1 alone do not span)
    deaths = [e for e in events if e["kind"] == "death"]
    assert sorted(int(e["text"].split()[1]) for e in deaths) == cut
    assert all(200 <= e["t"] < RESTORE for e in deaths), deaths
    epochs = summary["epochs"]
    around = [ep for ep in epochs if 200 <= ep["t"] < RESTORE]
    assert around and around[-1]["agents"] == sorted(set(range(12)) - set(cut)), \
        ([(e["t"], e["kind"], e["text"]) for e in events if e["kind"] != "exit"],
         summary["bad_reasons"], summary["redesign_refused"])
    assert around[-1]["valid"]
    designer = (out / "logs" / "designer.log").read_text()
    assert "to leader" in designer
    # the site comes back: its agents re-join and the last epoch flies all twelve
    joins = [e for e in events if e["kind"] == "join"]
    assert sorted(int(e["text"].split()[1]) for e in joins) == cut
    assert all(e["t"] >= RESTORE for e in joins)
    assert epochs[-1]["agents"] == list(range(12)) and epochs[-1]["valid"]
    assert epochs[-1]["t"] >= RESTORE
    assert summary["converged"] is True and summary["final_tracking_error"] < 1e-3
    assert all(summary["exits"][f"router-{s}"] == 0 for s in range(3))
    assert all(summary["exits"][f"agent-{i}"] == 0 for i in range(12))
    # the isolated agents kept flying on their LAN: they heard each other during the cut
    reports = [AgentReport.load(out / "agents" / f"agent-{i}.json") for i in cut]
    assert all(r.step >= RESTORE + 210 for r in reports)


# restarted 18 s (wall) after the kill, as the cut's uplink: the lease, the re-design and the
# recorder hearing it fit on a loaded machine (a restart 1.5 s after the kill once came first)
ROUTER_RESTART = SCENARIO.replace('net = ["200:cut:site2"]\n', "").replace(
    "duration = 600", f"duration = {RESTORE + 220}") + f"""
[[faults]]
t = 200
kill = "router-2"
[[faults]]
t = {RESTORE}
restart = "router-2"
"""


@needs_netns
def test_a_site_router_that_crashes_and_restarts_takes_its_site_down_and_back(
        tmp_path: Path) -> None:
    """Issue 29, point 4: a router restart under netns re-converges. Site 2's router is
    SIGKILLed: its four agents lose their only router (their tokens go, the designer re-designs
    for the other eight); restarted with the same command, the agents' sessions reconnect, they
    re-join and the last epoch flies all twelve to the formation."""
    scenario = tmp_path / "router-restart.toml"
    scenario.write_text(ROUTER_RESTART)
    site = assign_sites(parse_scenario_text(ROUTER_RESTART).formation.positions, 3)
    members = sorted(i for i in range(12) if site[i] == 2)
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "rigidswarm.orchestrator.cli", "netns", str(scenario),
         "--out", str(out), "--no-progress", "--lease-ms", "1000", "--stale-after", "2"],
        cwd=ROOT, capture_output=True, text=True, timeout=240)
    summary = json.loads((out / "summary.json").read_text())
    events = summary["events"]
    assert proc.returncode == 0, (proc.stderr[-2000:], [e["text"] for e in events])
    assert summary["exits"]["router-2"] == [-9, 0]  # killed, then its second life ended well
    deaths = [e for e in events if e["kind"] == "death"]
    assert sorted(int(e["text"].split()[1]) for e in deaths) == members
    assert all(200 <= e["t"] < RESTORE for e in deaths)
    during = [ep for ep in summary["epochs"] if 200 <= ep["t"] < RESTORE]
    assert during and during[-1]["agents"] == sorted(set(range(12)) - set(members))
    joins = [e for e in events if e["kind"] == "join"]
    assert sorted(int(e["text"].split()[1]) for e in joins) == members
    assert all(e["t"] >= RESTORE for e in joins)
    assert summary["epochs"][-1]["agents"] == list(range(12)) and summary["epochs"][-1]["valid"]
    assert summary["converged"] is True and summary["final_tracking_error"] < 1e-3


def test_a_router_fault_without_sites_is_refused_before_anything_starts(tmp_path: Path) -> None:
    scenario = tmp_path / "no-sites.toml"
    scenario.write_text(ROUTER_RESTART.replace("[netns]\nsites = 3\n", ""))
    proc = subprocess.run(
        [sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(scenario), "--out",
         str(tmp_path / "run"), "--no-progress"], cwd=ROOT, capture_output=True, text=True,
        timeout=60)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "kill of router-2, a router this run does not start" in lines[0]
    assert "rigidswarm netns --sites" in lines[0] and not (tmp_path / "run").exists()
