"""Scenario files: the examples parse, and bad input gets an error naming the field and the fix."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rigidswarm.orchestrator.scenario import (
    ScenarioError,
    load_scenario,
    parse_scenario_text,
)

ROOT = Path(__file__).resolve().parents[1]
BASE = '[formation]\nshape = "xiao-6"\n'


@pytest.mark.parametrize("path", sorted((ROOT / "examples").glob("*.toml")), ids=lambda p: p.name)
def test_examples_parse(path: Path) -> None:
    sc = load_scenario(path)
    assert sc.name == path.stem
    assert sc.initial_positions.shape == sc.formation.positions.shape
    assert np.isfinite(sc.initial_positions).all()
    assert all(f.t <= sc.run.duration for f in sc.faults)
    if sc.maneuver_points:
        m = sc.maneuver()
        a, _ = m.transform(sc.maneuver_points[-1]["t"])
        np.testing.assert_allclose(a, sc.maneuver_points[-1]["A"])


def test_demo_has_maneuver_cut_and_loss() -> None:
    sc = load_scenario(ROOT / "examples" / "demo.toml")
    kinds = {f.kind for f in sc.faults}
    assert {"cut", "loss"} <= kinds
    assert sc.formation.leaders and sc.maneuver_points and sc.design.redesign


def test_defaults_and_derived_values() -> None:
    sc = parse_scenario_text(BASE, name="x")
    assert sc.swarm == "x" and sc.run.mode == "async" and sc.design.params.method == "auto"
    assert sc.run.steps == round(sc.run.duration / sc.run.dt)
    assert sc.formation.leaders == (0, 1, 2)  # the file's leaders
    again = parse_scenario_text(BASE, name="x")
    np.testing.assert_array_equal(sc.initial_positions, again.initial_positions)  # seeded
    leaderless = parse_scenario_text(BASE + "leaders = []\n")
    assert leaderless.formation.leaders == ()


def test_async_maneuver_time_is_scaled_to_wall_seconds() -> None:
    text = BASE + ("[run]\nrate = 20\ndt = 0.5\nduration = 100\n"
                   "[[maneuver.via]]\nt = 10\n[[maneuver.via]]\nt = 50\nb = [1, 0]\n")
    sc = parse_scenario_text(text)
    times = [v["t"] for v in sc.agent_maneuver()["via_points"]]
    assert times == pytest.approx([10 / 10, 50 / 10])  # dt * rate = 10 simulated s per s
    sync = parse_scenario_text(text.replace("[run]\n", '[run]\nmode = "sync"\n'))
    assert [v["t"] for v in sync.agent_maneuver()["via_points"]] == [10, 50]


def test_faults_parse_and_sort() -> None:
    text = BASE + """
[run]
duration = 50
[[faults]]
t = 30
cut = [4, 3]
[[faults]]
t = 10
loss = {p = 0.3}
[[faults]]
t = 12
loss = {link = [0, 1], p = 0.5}
[[faults]]
t = 20
burst = {link = "all", p = 0.05, length = 8}
[[faults]]
t = 40
kill = "designer"
[[faults]]
t = 41
restore = [3, 4]
"""
    sc = parse_scenario_text(text)
    assert [f.t for f in sc.faults] == [10, 12, 20, 30, 40, 41]
    loss_all, loss_link, burst, cut, kill, restore = sc.faults
    assert loss_all.link is None and loss_all.p == 0.3
    assert loss_link.link == (0, 1)
    assert burst.length == 8 and burst.link is None
    assert cut.link == (3, 4) and restore.link == (3, 4)
    assert kill.target == "designer"


def test_a_block_listing_links_or_agents_is_one_fault_each() -> None:
    """cut/restore/loss/burst take a list of links and kill/restart a list of agents: the same
    faults as one block per link (agent), same time and parameters."""
    listed = parse_scenario_text(BASE + """
[run]
duration = 50
[[faults]]
t = 5
cut = [[0, 1], [3, 2]]
[[faults]]
t = 6
loss = {link = [[0, 4], [1, 5]], p = 0.2}
[[faults]]
t = 7
burst = {link = [[2, 4]], p = 0.1, length = 3}
[[faults]]
t = 8
kill = [4, 5]
[[faults]]
t = 9
restore = [[0, 1], [2, 3]]
""").faults
    blocks = parse_scenario_text(BASE + "[run]\nduration = 50\n" + "".join(
        f"[[faults]]\nt = {t}\n{line}\n" for t, line in [
            (5, "cut = [0, 1]"), (5, "cut = [2, 3]"), (6, "loss = {link = [0, 4], p = 0.2}"),
            (6, "loss = {link = [1, 5], p = 0.2}"), (7, "burst = {link = [2, 4], p = 0.1, length = 3}"),
            (8, "kill = 4"), (8, "kill = 5"), (9, "restore = [0, 1]"), (9, "restore = [2, 3]")])).faults
    assert len(listed) == 9
    assert listed == blocks



def test_the_cuts_of_one_instant_go_out_in_one_message() -> None:
    """A cut list is one fault per link, but one `wire` message: the designer re-designs once,
    around every link of it (one message per link let it publish an epoch around the first cut
    that needed the second, when the two messages reached it apart)."""
    from rigidswarm.orchestrator.faults import FaultInjector
    from rigidswarm.wire.messages import Fault as WireFault

    faults = parse_scenario_text(BASE + "[run]\nduration = 50\n" + "".join(
        f"[[faults]]\nt = {t}\n{line}\n" for t, line in [
            (5, "cut = [[0, 1], [3, 2]]"), (5, "kill = 4"), (5, "cut = [0, 4]"),
            (6, "loss = {link = [[0, 4], [1, 5]], p = 0.2}"),
            (9, "restore = [[0, 1], [2, 3], [0, 4]]")])).faults
    sent: list[bytes] = []
    notes: list[str] = []
    injector = FaultInjector(sent.append, lambda name: True, lambda name: True,
                             lambda kind, text, level, t: notes.append(text), lambda a, links: None)
    injector.apply_all(faults, 9.0)
    msgs = [WireFault.decode(b, 6) for b in sent]
    assert [(m.action, m.links) for m in msgs] == [
        ("cut", ((0, 1), (2, 3))), ("cut", ((0, 4),)), ("loss", ((0, 4),)), ("loss", ((1, 5),)),
        ("restore", ((0, 1), (2, 3), (0, 4)))]
    assert len(notes) == len(faults)  # every fault is still noted on its own


def test_a_fault_on_a_link_outside_the_design_in_force_is_noted_as_such() -> None:
    """A link named by a fault after a re-design may not be in the epoch flying (a heal took it
    out, or never used it): the note says the fault has no weight to act on, and that a cut
    still keeps the link out of later designs; a fault on a link of it, on every link, or a
    restore (which makes a link a candidate again) is noted plainly."""
    from rigidswarm.orchestrator.faults import FaultInjector

    faults = parse_scenario_text(BASE + "[run]\nduration = 50\n" + "".join(
        f"[[faults]]\nt = {t}\n{line}\n" for t, line in [
            (5, "cut = [3, 0]"), (6, "cut = [1, 2]"), (7, "loss = {link = [0, 4], p = 0.2}"),
            (8, "loss = {p = 0.1}"), (9, "restore = [0, 3]")])).faults
    notes: list[str] = []
    injector = FaultInjector(lambda b: None, lambda name: True, lambda name: True,
                             lambda kind, text, level, t: notes.append(text),
                             lambda a, links: None, design=lambda: (2, {(1, 2), (2, 4)}))
    injector.apply_all(faults, 9.0)
    assert notes[0].endswith("cut link 0-3 (not a link of epoch 2: no weight on it; later "
                             "designs leave it out)"), notes[0]
    assert notes[1].endswith("cut link 1-2"), notes[1]
    assert notes[2].endswith("on link 0-4 (not a link of epoch 2: no weight on it)"), notes[2]
    assert "not a link" not in notes[3] + notes[4], notes[3:]


@pytest.mark.parametrize(("text", "needles"), [
    ("[formation\nshape = 1", ["not valid TOML", "line 1"]),
    ("[formation]\nshape = 'xiao-6'\n[run]\nrat = 3\n", ["[run]", "'rat'", "did you mean 'rate'"]),
    ("[formatoin]\nshape = 'xiao-6'\n", ["unknown key 'formatoin'", "formation"]),
    ("[run]\nrate = 5\n", ["missing [formation]"]),
    ("[formation]\nshape = 'nonagon'\n", ["[formation]", "unknown formation"]),
    (BASE + "leaders = [0, 1]\n", ["[formation].leaders", "span"]),
    (BASE + "[run]\nrate = -1\n", ["[run].rate", "> 0"]),
    (BASE + "[run]\nmode = 'lockstep'\n", ["[run].mode", "sync, async"]),
    (BASE + "[run]\ndt = 1.5\ngain = 2\n", ["[run].dt", "gain * dt"]),
    (BASE + "[run]\ninitial = [[0, 0]]\n", ["[run].initial", "6 rows"]),
    (BASE + "[run]\nduration = 'long'\n", ["[run].duration", "finite number"]),
    (BASE + "[run]\nduration = 0.1\n", ["[run].duration", "less than one step (dt = 0.5)"]),
    (BASE + "[design]\ngamma = 0\n", ["[design].gamma", "> 0"]),
    (BASE + "[design]\nmethod = 'magic'\n", ["[design].method", "p1"]),
    (BASE + "[design]\nbeta = 0.05\n", ["[design]", "beta = 0.05 must be larger than gamma = 0.1"]),
    (BASE + "[design]\ngamma = 2\n", ["[design]", "beta = 1 must be larger than gamma = 2"]),
    (BASE + "[[faults]]\ncut = [0, 1]\n", ["[[faults]] #1", "missing 't'"]),
    (BASE + "[[faults]]\nt = 1\ncut = [0, 9]\n", ["[[faults]] #1.cut", "agent 9", "0..5"]),
    (BASE + "[[faults]]\nt = 1\ncut = [2, 2]\n", ["#1.cut", "two different agents"]),
    (BASE + "[[faults]]\nt = 1\ncut = [[0, 1], 2]\n", ["#1.cut", "mixes links", "[[0, 3], [1, 2]]"]),
    (BASE + "[[faults]]\nt = 1\ncut = [[0, 1], [1, 0]]\n", ["#1.cut", "0-1 is listed twice"]),
    (BASE + "[[faults]]\nt = 1\ncut = [[0, 1], [0, 9]]\n", ["#1.cut[1]", "agent 9"]),
    (BASE + "[[faults]]\nt = 1\ncut = []\n", ["#1.cut", "two agent ids", "list of links"]),
    (BASE + "[[faults]]\nt = 1\nloss = {link = [[0, 1, 2]], p = 0.1}\n", ["#1.loss.link[0]"]),
    (BASE + "[[faults]]\nt = 1\nkill = [3, 3]\n", ["#1.kill", "agent twice"]),
    (BASE + "[[faults]]\nt = 1\ncut = [0, 1]\nkill = 2\n", ["exactly one of"]),
    (BASE + "[[faults]]\nt = 1\nloss = {p = 1.5}\n", ["#1.loss.p", "<= 1"]),
    (BASE + "[[faults]]\nt = 1\nloss = {link = [0, 1]}\n", ["#1.loss", "missing 'p'"]),
    (BASE + "[[faults]]\nt = 1\nburst = {p = 0.1, length = 0}\n", ["#1.burst.length"]),
    (BASE + "[[faults]]\nt = 1\nexplode = 3\n", ["[[faults]] #1", "unknown key 'explode'"]),
    (BASE + "[[faults]]\nt = 1\nloss = 0.3\n", ["#1.loss", "got 0.3", "e.g. loss = {p = 0.3}"]),
    (BASE + "[[faults]]\nt = 1\nburst = 3\n", ["#1.burst", "e.g. burst = {p = 0.05, length = 10}"]),
    ("faults = [1]\n" + BASE, ["[[faults]] #1: must be a table", "a [[faults]] table"]),
    (BASE + "[[faults]]\nt = 999\nkill = 3\n", ["#1.t", "after the end"]),
    (BASE + "[run]\nmode = 'sync'\n[[faults]]\nt = 1\nrestart = 3\n", ["restart", "async"]),
    (BASE + "[[faults]]\nt = 1\nrestart = 3\n", ["restart of agent 3 at t = 1", "add a kill = 3"]),
    (BASE + "[[faults]]\nt = 1\nkill = [3, 4]\n[[faults]]\nt = 2\nrestart = [3, 4]\n[[faults]]\n"
     "t = 3\nrestart = 4\n", ["restart of agent 4 at t = 3"]),
    (BASE + "[[faults]]\nt = 1\nrestart = 'designer'\n[[faults]]\nt = 2\nkill = 'designer'\n",
     ["restart of the designer at t = 1", 'kill = "designer"']),
    (BASE + "[[faults]]\nt = 1\nkill = 'routr-2'\n", ["#1.kill", "'routr-2' is no process",
                                                     'kill = "router-1"']),
    (BASE + "[[faults]]\nt = 1\nrestart = 'router-2'\n", ["restart of router-2 at t = 1",
                                                       'kill = "router-2"']),
    (BASE + "[[maneuver.via]]\nt = 5\n[[maneuver.via]]\nt = 1\n", ["#2.t", "increase"]),
    (BASE + "[[maneuver.via]]\nt = 0\nA = [[1, 0]]\n", ["#1.A", "2 rows of 2"]),
    (BASE + "[[maneuver.via]]\nt = 0\n[[maneuver.via]]\nt = 10\nA = [[-1, 0], [0, -1]]\n",
     ["[maneuver]", "singular"]),
    ("[formation]\nshape = 'polygon-10'\n[[maneuver.via]]\nt = 0\n", ["needs leaders"]),
    (BASE + "[[maneuver.via]]\nt = 0\nA = [[1e300, 0], [0, 1e300]]\n",
     ["[[maneuver.via]] #1", "within +-1e+06", "got 1e+300"]),
    ("name = 'a/b'\n" + BASE, ["name", "plain name"]),
    (BASE + "[record]\nout = 3\n", ["[record].out"]),
])
def test_bad_scenarios_name_the_field(text: str, needles: list[str]) -> None:
    with pytest.raises(ScenarioError) as err:
        parse_scenario_text(text, name="bad")
    for needle in needles:
        assert needle in str(err.value), str(err.value)


def test_missing_file_and_relative_formation_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.toml")
    (tmp_path / "tri.json").write_text(
        '{"positions": [[0, 0], [1, 0], [0, 1], [1, 1.2], [0.4, 2]], "leaders": [0, 1, 2]}')
    sub = tmp_path / "scen"
    sub.mkdir()
    (sub / "s.toml").write_text('[formation]\nshape = "../tri.json"\n')
    sc = load_scenario(sub / "s.toml")
    assert sc.formation.n == 5 and sc.formation.leaders == (0, 1, 2)
    (tmp_path / "tri.csv").write_text("x,y\n0,0\n1,0\n0,1\n1,1.2\n0.4,2\n")
    (sub / "c.toml").write_text('[formation]\nshape = "../tri.csv"\nleaders = [0, 1, 2]\n')
    sc = load_scenario(sub / "c.toml")
    assert sc.formation.n == 5 and sc.formation.leaders == (0, 1, 2)


def test_a_formation_file_given_as_a_scenario_says_how_to_fly_it(tmp_path: Path) -> None:
    for name, text in (("f.csv", "x,y\n0,0\n1,0\n0,1\n1,1\n"), ("f.json", "[[0, 0], [1, 0]]"),
                       ("f.toml", "positions = [[0, 0], [1, 0], [0, 1], [1, 1]]\n")):
        (tmp_path / name).write_text(text)
        with pytest.raises(ScenarioError) as err:
            load_scenario(tmp_path / name)
        assert f'[formation] shape = "{tmp_path / name}"' in str(err.value), str(err.value)
