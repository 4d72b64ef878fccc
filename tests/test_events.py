"""Event-triggered frames (``--event-threshold``, ``[run] events``): the trigger, its
validation, and a real run with a maneuver, a cut and 10 % loss."""

from __future__ import annotations

import glob
import json
from pathlib import Path

import pytest
from test_run import TOL, run_scenario, write_scenario

from rigidswarm.agent.config import AgentConfig
from rigidswarm.agent.outbox import EventTrigger
from rigidswarm.orchestrator.commandlines import agent_argv
from rigidswarm.orchestrator.scenario import ScenarioError, parse_scenario_text

SCENARIO = """
name = "{name}"
[formation]
shape = "polygon-10"
leaders = [0, 3, 7]
[design]
stale_after = 0.3
[run]
mode = "async"
rate = {rate}
dt = 0.5
gain = 1.0
duration = 120
seed = 4
spread = 0.5
events = {{threshold = 1e-5, heartbeat = 0.25}}
[[maneuver.via]]
t = 30
[[maneuver.via]]
t = 50
A = [[1.2, 0], [0, 1.2]]
b = [0.5, 0]
[[faults]]
t = 1
loss = {{p = 0.1}}
[[faults]]
t = 60
cut = [1, 2]
"""


def test_the_trigger_sends_on_motion_heartbeat_and_epoch_and_skips_the_rest() -> None:
    ev = EventTrigger(0.01, heartbeat=1.0)
    ev.scale([(0.0, 0.0), (2.0, 0.0)])  # extent 1: threshold 0.01
    assert ev.due((0.0, 0.0), 0, 0.0)  # nothing sent yet
    ev.sent((0.0, 0.0), 0, 0.0)
    assert not ev.due((0.005, 0.0), 0, 0.1)  # still: quiet
    assert ev.due((0.02, 0.0), 0, 0.2)  # moved past the threshold
    ev.sent((0.02, 0.0), 0, 0.2)
    assert not ev.due((0.021, 0.0), 0, 0.3)
    assert ev.due((0.021, 0.0), 1, 0.35)  # a new epoch
    ev.sent((0.021, 0.0), 1, 0.35)
    assert ev.due((0.021, 0.0), 1, 1.35)  # the heartbeat
    assert ev.skipped == 2


def test_a_moving_agent_sends_about_every_other_tick() -> None:
    """The relative part: a steady motion of 1 per tick (far above the constant threshold)
    sends when the hold exceeds one tick's motion, so half the ticks."""
    ev = EventTrigger(1e-6, heartbeat=100.0)
    ev.scale([(0.0,), (1.0,)])
    sent = 0
    for k in range(100):
        if ev.due((float(k),), 0, k * 0.01):
            ev.sent((float(k),), 0, k * 0.01)
            sent += 1
    assert 40 <= sent <= 60


def test_a_predictive_trigger_sends_a_steady_motion_once_and_a_turn_at_once() -> None:
    """First-order hold: receivers extrapolate the frame's velocity, so a constant velocity
    (1 per tick, 100 ticks) needs the first frames only, and a turn is sent on its tick."""
    ev = EventTrigger(1e-6, heartbeat=100.0, predictive=True)
    ev.scale([(0.0,), (1.0,)])
    sent = []
    for k in range(100):
        x, now = (float(k) if k < 60 else 60.0 - (k - 60),), k * 0.01
        if ev.due(x, 0, now):
            ev.sent(x, 0, now)
            sent.append(k)
    assert sent[:2] == [0, 2] and 60 < sent[2] <= 62, sent  # the first frame has no velocity
    assert len(sent) <= 5, sent
    assert ev.rate is not None and ev.rate[0] == pytest.approx(-100.0)  # per second
    held = ev.held(1.0)
    assert held is not None and held[0] == pytest.approx(60.0 - 40, abs=1.5)


def test_a_receiver_holds_a_point_frame_first_order_until_stale() -> None:
    import zenoh

    from rigidswarm.agent.drops import DropCounts
    from rigidswarm.agent.links import Neighbour
    from rigidswarm.agent.loops import async_values

    conf = zenoh.Config.from_json5(
        '{mode: "peer", scouting: {multicast: {enabled: false}}, listen: {endpoints: []}}')
    with zenoh.open(conf) as session:
        nb = Neighbour(3, session, "rs/t/pos/3", rate=20.0)
        nb.latest, nb.latest_rx, nb.latest_rate = (1.0, 2.0), 10.0, (0.5, -1.0)
        drops = DropCounts()
        assert async_values({3: nb}, 10.2, 1.0, True, drops)[3] == pytest.approx((1.1, 1.8))
        assert async_values({3: nb}, 13.0, 1.0, True, drops)[3] == pytest.approx((1.5, 1.0))
        assert drops["stale"] == 1  # held, extrapolated no further than stale_after
        nb.latest_rate = (1e308, 0.0)  # a forged velocity: the value is held as it came
        assert async_values({3: nb}, 12.0, 5.0, True, drops)[3] == (1.0, 2.0)


@pytest.mark.parametrize(("kwargs", "needle"), [
    ({"mode": "sync"}, "async mode"),
    ({"heartbeat": 0.3}, "two heartbeats"),
    ({"event_threshold": -1.0}, "positive fraction"),
])
def test_a_bad_event_setting_is_refused_with_its_fix(kwargs: dict, needle: str) -> None:
    args = {"swarm": "s", "id": 0, "event_threshold": 1e-4, **kwargs}
    with pytest.raises(ValueError, match=needle):
        AgentConfig(**args)


def test_the_scenario_key_reaches_the_agents_with_a_stale_bound_of_four_heartbeats(
        tmp_path: Path) -> None:
    path, _ = write_scenario(tmp_path, SCENARIO, rate=25)
    argv = agent_argv(parse_scenario_text(path.read_text()), 1)
    assert argv[argv.index("--event-threshold") + 1] == "1e-05"
    assert argv[argv.index("--heartbeat") + 1] == "0.25"
    assert float(argv[argv.index("--stale-after") + 1]) == 1.0
    sync = path.read_text().replace('mode = "async"', 'mode = "sync"')
    with pytest.raises(ScenarioError, match=r"\[run\].events: .*async mode"):
        parse_scenario_text(sync)
    short = path.read_text().replace("heartbeat = 0.25", "heartbeat = 0.02")
    with pytest.raises(ScenarioError, match=r"heartbeat: 0\.02 s is not longer than a tick"):
        parse_scenario_text(short)


def test_event_frames_converge_through_a_maneuver_a_cut_and_loss(tmp_path: Path) -> None:
    """polygon-10 with leaders: frames only on events and heartbeats, yet converged; the only
    re-design is the cut's (no quiet link judged dead); every frame accounted for."""
    path, _ = write_scenario(tmp_path, SCENARIO, rate=25)
    code, s, _ = run_scenario(path, tmp_path / "run", timeout=240)
    assert code == 0 and s["converged"] and s["final_tracking_error"] < TOL, s["events"]
    reports = [json.loads(Path(f).read_text())
               for f in glob.glob(str(tmp_path / "run" / "agents" / "*.json"))]
    assert len(reports) == 10
    sent, ticks = sum(r["sent"] for r in reports), sum(r["ticks"] for r in reports)
    assert sent < 0.5 * ticks, (sent, ticks)  # every tick would send `ticks` frames
    designer_log = (tmp_path / "run" / "logs" / "designer.log").read_text()
    assert "stale on both ends" not in designer_log, designer_log
    assert len(s["epochs"]) == 2 and s["epochs"][1]["removed_links"] == [[1, 2]]
    links = s["links"]
    assert all(v["sent"] >= v["received"] + v["dropped"] and v["received"] > 0
               for v in links.values()), links
    # quiet neighbours were not stale: ticks without a fresh value are rare (the cut link's
    # until the switch, a run of lost heartbeats)
    used = sum(v for r in reports for v in r["used"].values())
    missed = sum(v for r in reports for j, v in r["missed"].items() if {r["id"], int(j)} != {1, 2})
    assert missed < 0.01 * used, (missed, used)


def test_the_monitor_takes_a_quiet_agent_as_of_the_frame_not_from_a_later_step() -> None:
    """Agent 0 reports steps 0 and 5 only (quiet between): frames 1-4 use its step-0
    position, the one it held then, not the step-5 one that arrived before they were taken."""
    import time

    from test_partial_swarm import monitor_of

    from rigidswarm.model.formations import load_formation
    from rigidswarm.wire.messages import Position

    form = load_formation("xiao-6")
    mon = monitor_of(form)
    t0 = time.monotonic()
    for i in range(form.n):
        mon.on_alive(i, True)
    moved = form.positions[0] + (1.0, 0.0)
    for step in range(8):
        for i in range(form.n):
            z = form.positions[i] if i or step < 5 else moved
            if i or step in (0, 5):
                mon.on_position(Position(i, step, t0, 0, tuple(z), step, inc=i + 1))
    mon.advance()
    errors = mon.history.errors
    assert len(errors) >= 6 and max(errors[:5]) < 1e-9 < errors[5], errors


def test_the_monitor_holds_a_quiet_agent_first_order_by_the_velocity_it_sent() -> None:
    """The swarm translates at 2.5/s (0.1 a tick at 25 Hz); agent 0 sends step 0 only, with
    that velocity: the frames after place it where it is (no error against the nearest affine
    image); sent without the velocity it is held where it was (the error grows)."""
    import time

    from test_partial_swarm import monitor_of

    from rigidswarm.model.formations import load_formation
    from rigidswarm.wire.messages import Position

    form = load_formation("xiao-6", [])  # leaderless: the target is the nearest affine image
    for velocity in ((2.5, 0.0), None):
        mon = monitor_of(form)
        t0 = time.monotonic()
        for i in range(form.n):
            mon.on_alive(i, True)
        for step in range(9):
            for i in range(form.n):
                if i or step == 0:
                    moved = form.positions[i] + (0.1 * step, 0.0)
                    mon.on_position(Position(i, step, t0, 0, tuple(moved), step, inc=i + 1,
                                             velocity=velocity if i == 0 else (2.5, 0.0)))
        mon.advance()
        errors = mon.history.errors
        assert len(errors) >= 5, errors
        if velocity is not None:
            assert max(errors) < 1e-9, errors
        else:
            assert errors[0] < 1e-9 < min(errors[1:]), errors


def test_a_quiet_agents_late_frame_is_its_position_for_the_frames_after() -> None:
    """Agent 0's step-3 frame arrives after frame 3 was taken (its clock lags the swarm's); its
    step-40 frame arrives next. Frames 11 … 20, taken while that newer frame is ahead of them,
    show it as of step 3 (moved by 1), not as of step 0 (found at the end of a 100-agent event
    run: leaders drawn at their place before the maneuver, 1000 s earlier)."""
    import time

    from test_partial_swarm import monitor_of

    from rigidswarm.model.formations import load_formation
    from rigidswarm.wire.messages import Position

    form = load_formation("xiao-6")  # leaders 0, 1, 2 held: agent 0's target is p_0
    mon = monitor_of(form)
    t0 = time.monotonic()
    for i in range(form.n):
        mon.on_alive(i, True)

    sent = dict.fromkeys(range(form.n), 0)

    def send(i: int, step: int, shift: float) -> None:  # seq counts frames, step ticks
        z = form.positions[i] + (shift, 0.0)
        mon.on_position(Position(i, sent[i], t0, 0, tuple(z), step, inc=i + 1))
        sent[i] += 1

    send(0, 0, 0.0)
    for step in range(11):
        for i in range(1, form.n):
            send(i, step, 0.0)
    mon.advance()
    assert mon.next_step > 3
    send(0, 3, 1.0)  # late: frame 3 is taken
    send(0, 40, 2.0)
    assert mon.bad == 0 and mon.steps[0] == 40
    for step in range(11, 21):
        for i in range(1, form.n):
            send(i, step, 0.0)
    mon.advance()
    errors = dict(zip(mon.history.steps, mon.history.errors, strict=True))
    later = [errors[k] for k in range(11, 21) if k in errors]
    assert later and all(e == pytest.approx(1.0) for e in later), errors
