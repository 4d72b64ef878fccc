"""The agent's pure parts, without a network: which weights it takes and when it switches
(`agent.epochs`), its declared drop reasons (`agent.drops`), its exit report
(`wire.report.AgentReport`) and the negative values of its command lines (`wire.arguments`).
The same behaviour over real processes is in test_agents.py and test_hostile_wire.py."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rigidswarm.agent.cli import add_arguments, config_from_args
from rigidswarm.agent.config import AgentConfig
from rigidswarm.agent.drops import DROP_REASONS, DropCounts
from rigidswarm.agent.epochs import Epochs, judge_weights
from rigidswarm.orchestrator.cli import build_parser
from rigidswarm.wire.arguments import join_negative_values
from rigidswarm.wire.messages import Weights
from rigidswarm.wire.ordering import MAX_EPOCH_JUMP
from rigidswarm.wire.report import (
    AgentReport,
    LatencyReport,
    LinkReport,
    ReportError,
    RobotReport,
    SafetyReport,
)

SQUARE = Weights(epoch=0, n=4, dim=2, leaders=(0,),
                 edges=((0, 1, 0.25), (1, 2, 0.25), (2, 3, 0.25), (0, 3, 0.25)),
                 positions=((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)))
CONFIG = AgentConfig(swarm="s", id=2, gain=1.0, dt=1.0)


# ---- weights and epochs --------------------------------------------------------------------


def test_usable_weights_are_taken_and_each_bad_kind_has_its_reason() -> None:
    assert judge_weights(SQUARE.encode(), CONFIG, None).weights == SQUARE
    cases = [  # (weights bytes, flying on, reason, logged, fatal)
        (b"\xc1", None, "malformed", False, False),
        (msgpack.packb({"v": 1, "type": "weights"}), None, "schema", False, False),
        (replace(SQUARE, n=2, edges=((0, 1, 0.25),), positions=SQUARE.positions[:2]).encode(),
         None, "id_range", True, True),  # not flying: the id can never fit
        (replace(SQUARE, n=2, edges=((0, 1, 0.25),), positions=SQUARE.positions[:2]).encode(),
         SQUARE, "id_range", False, False),  # flying: the decoder holds N
        (replace(SQUARE, dim=3, positions=tuple((*p, 0.0) for p in SQUARE.positions)).encode(),
         SQUARE, "dimension", False, False),
        (replace(SQUARE, edges=((0, 1, 1.0), (1, 2, 1.0))).encode(), None, "unstable", True,
         False),  # λ_max(Ω) = 3: g·dt·λ_max ≥ 2
        (replace(SQUARE, maneuver={"via_points": [{"t": 0.0, "A": [[1.0]], "b": [0.0]}]}).encode(),
         None, "schema", True, False),  # a 1-D maneuver in a 2-D swarm
    ]
    for data, current, reason, logged, fatal in cases:
        verdict = judge_weights(data, CONFIG, current)
        assert verdict.weights is None and verdict.reason == reason, verdict
        assert bool(verdict.note) == logged and verdict.fatal == fatal, verdict
        assert verdict.reason in DROP_REASONS
    fatal = judge_weights(cases[2][0], CONFIG, None)
    assert "--id 2" in fatal.note and "0..1" in fatal.note


def test_a_smaller_gain_makes_the_same_design_stable() -> None:
    steep = replace(SQUARE, edges=((0, 1, 1.0), (1, 2, 1.0)))
    assert judge_weights(steep.encode(), replace(CONFIG, gain=0.5), None).weights == steep


def test_an_epoch_already_taken_is_not_checked_again_but_a_changed_one_is(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import rigidswarm.agent.epochs as epochs_module

    checked: list[int] = []
    real = epochs_module.unstable_step
    monkeypatch.setattr(epochs_module, "unstable_step",
                        lambda config, w: checked.append(w.epoch) or real(config, w))
    later = replace(SQUARE, epoch=1, t_start=12.5)  # the same flight announced with a start
    assert judge_weights(later.encode(), CONFIG, SQUARE).weights == later and checked == []
    assert judge_weights(later.encode(), CONFIG, None, pending=SQUARE).weights == later
    assert checked == []
    steep = replace(SQUARE, epoch=1, edges=((0, 1, 1.0), (1, 2, 1.0)))
    assert judge_weights(steep.encode(), CONFIG, SQUARE).reason == "unstable"
    faster = replace(SQUARE, epoch=1, gain=8.0)  # same links, a gain that diverges
    assert judge_weights(faster.encode(), replace(CONFIG, gain=None), SQUARE).reason == "unstable"
    assert checked == [1, 1]


def test_a_design_the_checks_cannot_judge_is_dropped_not_fatal(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A check that raises on a design (a math domain error took every agent of a run down)
    drops those weights as ``unstable``, logged; the agent flies on."""
    import rigidswarm.agent.epochs as epochs_module

    def broken(config: AgentConfig, w: Weights) -> str | None:
        raise ValueError("math domain error")

    monkeypatch.setattr(epochs_module, "unstable_step", broken)
    verdict = judge_weights(replace(SQUARE, epoch=1, edges=SQUARE.edges[:3]).encode(), CONFIG,
                            SQUARE)
    assert verdict.weights is None and verdict.reason == "unstable" and not verdict.fatal
    assert "could not be checked (math domain error)" in verdict.note


def test_only_a_plausible_newer_epoch_becomes_pending() -> None:
    epochs = Epochs()
    assert epochs.offer(SQUARE, now=1.0) == "" and epochs.pending is SQUARE
    epochs.switch()
    assert (epochs.current, epochs.pending, epochs.newest) == (SQUARE, None, 0)
    assert epochs.offer(SQUARE, now=2.0) == "" and epochs.pending is None  # re-announced
    far = replace(SQUARE, epoch=MAX_EPOCH_JUMP + 1)
    assert epochs.offer(far, now=2.0) == "implausible" and epochs.pending is None
    newer = replace(SQUARE, epoch=3)
    assert epochs.offer(newer, now=2.0) == "" and epochs.pending is newer
    assert epochs.newest == 3
    assert epochs.offer(replace(SQUARE, epoch=2), now=2.5) == "old_epoch"
    assert epochs.pending is newer and epochs.pending_since == 2.0


def test_a_pending_epoch_is_due_at_its_switch_step_or_once_its_neighbours_are_heard() -> None:
    epochs = Epochs(current=SQUARE)
    assert epochs.due("sync", 5, 0.0, 0.5, lambda w: True) is None  # nothing pending
    epochs.offer(replace(SQUARE, epoch=1, switch_step=10), now=0.0)
    assert epochs.due("sync", 9, 0.0, 0.5, lambda w: True) is None
    assert epochs.due("sync", 10, 0.0, 0.5, lambda w: False) is epochs.pending
    # async: not before every new neighbour is heard, but at most stale_after after arrival
    assert epochs.due("async", 0, 0.4, 0.5, lambda w: False) is None
    assert epochs.due("async", 0, 0.4, 0.5, lambda w: True) is epochs.pending
    assert epochs.due("async", 0, 0.5, 0.5, lambda w: False) is epochs.pending
    assert Epochs(pending=SQUARE).due("async", 0, 0.0, 0.5, lambda w: False) is SQUARE  # first


def test_only_declared_drop_reasons_can_be_counted() -> None:
    drops = DropCounts()
    drops["stale"] += 2
    drops["malformed"] += 1
    assert dict(drops) == {"stale": 2, "malformed": 1} and drops.get("fault", 0) == 0
    with pytest.raises(KeyError, match="not declared"):
        drops["stail"] += 1


# ---- the exit report -----------------------------------------------------------------------

COUNTS = st.integers(0, 2**40)
FLOATS = st.floats(allow_nan=False)  # NaN ≠ NaN would fail the equality, not the report
REPORTS = st.builds(
    AgentReport, swarm=st.text(max_size=8), id=st.integers(0, 4095),
    mode=st.sampled_from(["sync", "async"]), epoch=st.none() | COUNTS,
    epochs=st.lists(COUNTS, max_size=4).map(tuple), leader=st.booleans(), step=COUNTS,
    ticks=COUNTS, late_ticks=COUNTS, dt=st.none() | FLOATS, gain=FLOATS,
    position=st.none() | st.lists(FLOATS, min_size=1, max_size=3).map(tuple), sent=COUNTS,
    links=st.dictionaries(st.integers(0, 4095), st.builds(LinkReport, COUNTS, COUNTS, COUNTS,
                                                          COUNTS, COUNTS), max_size=5),
    drops=st.dictionaries(st.sampled_from(sorted(DROP_REASONS)), COUNTS, max_size=4),
    latency_ms=st.builds(LatencyReport, COUNTS, st.none() | FLOATS, st.none() | FLOATS),
    clock_skew_s=st.dictionaries(st.integers(0, 4095), FLOATS, max_size=3), elapsed_s=FLOATS,
    cpu_s=FLOATS, max_rss_mib=FLOATS, stopped_by=st.sampled_from(["done", "signal", "ctl stop"]),
    startup_s=st.dictionaries(st.sampled_from(["imports", "session", "weights"]), FLOATS),
    phase_slot=st.none() | st.tuples(st.integers(0, 15), st.integers(1, 16)),
    history=st.none() | st.lists(st.lists(FLOATS, min_size=3, max_size=5).map(tuple),
                                 max_size=3).map(tuple),
    safety=st.none() | st.builds(SafetyReport, FLOATS, st.none() | FLOATS, COUNTS, COUNTS,
                                 st.none() | FLOATS, COUNTS),
    robot=st.none() | st.builds(RobotReport, st.text(max_size=8), st.text(max_size=8),
                                st.sampled_from(["holonomic", "unicycle"]), FLOATS, COUNTS,
                                COUNTS, COUNTS, COUNTS, COUNTS, st.none() | FLOATS,
                                st.none() | FLOATS),
)


@settings(max_examples=200, deadline=None)
@given(REPORTS)
def test_a_report_reads_back_as_it_was_written(tmp_path_factory, report: AgentReport) -> None:
    path = tmp_path_factory.mktemp("report") / "agent-3.json"
    report.save(path)
    assert AgentReport.load(path) == report
    data = json.loads(path.read_text())
    assert set(data["received"]) == {str(j) for j in report.links}  # the file's own form
    assert ("history" in data) == (report.history is not None)


def test_a_diverged_position_is_reported_as_it_is(tmp_path) -> None:
    report = AgentReport.from_dict({**_valid(), "position": [math.inf, math.nan]})
    report.save(tmp_path / "r.json")
    again = AgentReport.load(tmp_path / "r.json").position
    assert again[0] == math.inf and math.isnan(again[1])


def _valid() -> dict:
    link = LinkReport(received=9, expected=10, dropped=1, used=8, missed=0)
    return AgentReport(
        swarm="s", id=3, mode="async", epoch=1, epochs=(0, 1), leader=False, step=8, ticks=8,
        late_ticks=0, dt=0.05, gain=1.0, position=(0.5, -1.0), sent=8, links={4: link},
        drops={"fault": 1}, latency_ms=LatencyReport(9, 0.5, 2.0), clock_skew_s={},
        elapsed_s=0.4, cpu_s=0.1, max_rss_mib=35.0, stopped_by="done", startup_s={},
        phase_slot=(0, 1)).to_dict()


@pytest.mark.parametrize(("change", "message"), [
    ({"step": "8"}, "field step must be an integer"),
    ({"leader": 1}, "field leader must be true or false"),
    ({"position": [0.5, "x"]}, "field position must be a list of numbers"),
    ({"epochs": [0, None]}, r"field epochs\[1\] must be an integer"),
    ({"received": {"four": 9}}, "field received has the key 'four'"),
    ({"missed": {}}, "field missed has no count for neighbour 4"),
    ({"latency_ms": {"n": 9, "p50": 0.5}}, "field latency_ms.p99 is missing"),
    ({"phase_slot": [0]}, "field phase_slot must be a pair"),
    ({"history": [[0.0, 1.0, "x"]]}, "field history must be a list of rows"),
    ({"safety": {"min_distance": 0.1, "sensing_radius": None, "filtered": 4, "changed": "x",
                 "closest": None, "sensed_frames": 9}}, "field safety.changed must be an integer"),
    ({"safety": [0.1]}, "field safety must be a map"),
])
def test_a_malformed_report_names_its_file_and_the_field(tmp_path, change, message) -> None:
    path = tmp_path / "agent-3.json"
    path.write_text(json.dumps({**_valid(), **change}))
    with pytest.raises(ReportError, match=message) as err:
        AgentReport.load(path)
    assert str(path) in str(err.value)


def test_a_missing_field_or_no_json_names_the_file(tmp_path) -> None:
    path = tmp_path / "agent-3.json"
    data = _valid()
    del data["sent"]
    path.write_text(json.dumps(data))
    with pytest.raises(ReportError, match="field sent is missing"):
        AgentReport.load(path)
    path.write_text('{"swarm": "s", "id": 3,')  # cut short
    with pytest.raises(ReportError, match=f"agent report {path}: .*Expecting"):
        AgentReport.load(path)
    path.write_text("[1, 2]")
    with pytest.raises(ReportError, match="not a JSON object"):
        AgentReport.load(path)


# ---- negative values on the command line ---------------------------------------------------


def test_negative_values_are_read_as_values_by_the_agent() -> None:
    p = argparse.ArgumentParser()
    add_arguments(p)
    argv = ["--swarm", "s", "--id", "0", "--initial", "-3,3", "--gain", "2"]
    with pytest.raises(SystemExit):  # what argparse does by itself: "expected one argument"
        p.parse_args(argv)
    cfg = config_from_args(p.parse_args(join_negative_values(argv)))
    assert cfg.initial == (-3.0, 3.0) and cfg.gain == 2.0
    cfg = config_from_args(p.parse_args(join_negative_values(
        ["--swarm", "s", "--id", "0", "--initial", "-1e-3,-2.5,-.5"])))
    assert cfg.initial == (-0.001, -2.5, -0.5)
    with pytest.raises(ValueError, match="positive time step"):  # not "expected one argument"
        config_from_args(p.parse_args(join_negative_values(
            ["--swarm", "s", "--id", "0", "--dt", "-1e-3"])))


@pytest.mark.parametrize(("argv", "dest", "value"), [
    (["agent", "--swarm", "s", "--id", "0", "--initial", "-3,3"], "initial", (-3.0, 3.0)),
    (["compare", "xiao-6", "--alpha", "-1,2"], "alpha", "-1,2"),  # run() says why not
    (["tradeoff", "xiao-6", "--alphas", "-0.5,1"], "alphas", "-0.5,1"),
    (["simulate", "xiao-6", "--leaders", "-1,2"], "leaders", "-1,2"),
    (["design", "xiao-6", "--beta", "-1e-3"], "beta", -1e-3),
])
def test_every_command_reads_a_negative_value_as_its_options(argv, dest, value) -> None:
    args = build_parser().parse_args(join_negative_values(argv))
    assert getattr(args, dest) == value
