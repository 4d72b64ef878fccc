"""A swarm seen in part: the orchestrator's monitor and the designer service while only some
agents have reported (the first frames, a watcher that joins late, a crash), with and without
leaders, in 2-D and 3-D. Each frame's error must be defined and say how far the reported agents
are from their target; nothing may raise.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, start_router

from rigidswarm.designer.p1 import design_sparse_stress
from rigidswarm.model.formations import Formation
from rigidswarm.model.maneuver import Maneuver
from rigidswarm.orchestrator.monitor import Monitor
from rigidswarm.orchestrator.recorder import rrd_contents, verify_rrd
from rigidswarm.orchestrator.summary import RunHistory, summarise
from rigidswarm.wire.messages import Position, Weights

HEXAGON = Formation("hexagon", np.array([[np.cos(a), np.sin(a)] for a in
                                         np.arange(6) * np.pi / 3]), (0, 2, 4))
# Rotated by 90 degrees, scaled by 1.5 and moved far away: an affine image of the hexagon.
A, B = np.array([[0.0, -1.5], [1.5, 0.0]]), np.array([20.0, 3.0])


def monitor_of(form: Formation, maneuver: Maneuver | None = None,
               fit_leaders: bool = False) -> Monitor:
    mon = Monitor(form, maneuver, RunHistory(dt=0.5, duration=100.0), None, rate=25.0,
                  fit_leaders=fit_leaders)
    mon.on_weights(Weights.from_design_dict(design_sparse_stress(form).to_dict()))
    assert mon.weights is not None and mon.bad == 0
    return mon


def report(mon: Monitor, steps: range, positions: dict[int, np.ndarray]) -> None:
    """Agents ``positions`` report those positions at each of ``steps``; frames are taken."""
    t0 = time.monotonic()
    for step in steps:
        for i, z in positions.items():
            mon.on_position(Position(i, step, t0, 0, tuple(z), step, inc=i + 1))
        mon.advance()


def test_a_summary_before_any_frame_lists_every_agent_as_never_heard() -> None:
    """A run or watch that ends after the first epoch but before any frame: the summary says
    that no agent was heard from, not that none is missing."""
    mon = monitor_of(HEXAGON)
    report(mon, range(2), {0: HEXAGON.positions[0]})  # two steps of agent 0: no frame yet
    assert mon.next_step == 0
    summary = summarise(mon.history)
    assert summary["agents_never_heard"] == [1, 2, 3, 4, 5] and not summary["converged"]


@pytest.mark.parametrize("reporters", [(0, 2, 4), (0,), (1, 3)], ids=["leaders", "one-leader",
                                                                     "followers"])
def test_the_run_monitor_measures_frames_of_leaders_only_or_followers_only(reporters) -> None:
    """`rigidswarm run` of a leader-follower swarm: the leaders (agents 0, 2, 4, spawned
    first) may fly a few steps before any follower reports. Such a frame's error is the distance
    of the reported agents to the maneuver's target; it used to raise SimulationError ("every
    agent is a leader") out of `tracking_error` and take the run down, or, with followers only,
    to be measured as if the swarm had no leaders."""
    m = Maneuver.from_transforms([0.0], [A], [B])
    mon = monitor_of(HEXAGON, m)
    target = m.target(HEXAGON.positions, 0.0)
    report(mon, range(8), {i: target[i] for i in reporters})
    assert mon.next_step >= 4 and mon.bad == 0
    assert np.max(mon.history.errors) < 1e-12
    # the same agents at P, not at its maneuvered image: each is |A p + b - p| off
    report(mon, range(8, 16), {i: HEXAGON.positions[i] for i in reporters})
    expected = np.linalg.norm(HEXAGON.positions[list(reporters)] - target[list(reporters)])
    assert mon.last_error == pytest.approx(expected, rel=1e-9)


CUBE = Formation("cube", np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)]
                                  + [[0.5, 0.5, 0.5]], dtype=float), (0, 3, 5, 6))


@pytest.mark.parametrize("form, reporters", [
    (HEXAGON, (0, 1, 3)), (HEXAGON, (0, 2, 1, 3)), (CUBE, (0, 3, 1, 2, 8)), (CUBE, (0, 3, 5, 8))],
    ids=["hexagon-1-leader", "hexagon-2-leaders", "cube-2-leaders", "cube-3-leaders"])
def test_the_watcher_measures_frames_with_too_few_leaders_to_fix_the_map(form, reporters) -> None:
    """`rigidswarm watch` fits the affine map to the leaders that reported. While they do not
    affinely span R^D the map is not fixed by them; a swarm exactly at an affine image of P has
    error 0 whichever of its agents reported (the least-squares fit through one leader used to
    report 20 here, through two 10)."""
    d = form.dim
    a = np.eye(d) * 1.5 + np.diag(np.ones(d - 1), 1)
    b = np.arange(1.0, d + 1) * 10
    mon = monitor_of(form, fit_leaders=True)
    report(mon, range(8), {i: a @ form.positions[i] + b for i in reporters})
    assert mon.next_step >= 4 and mon.bad == 0
    assert np.max(mon.history.errors) < 1e-9
    # one follower 0.5 off: the error is no more than that (a projection), and not 0
    off = {i: a @ form.positions[i] + b for i in reporters}
    follower = next(i for i in reporters if i not in form.leaders)
    off[follower] = off[follower] + 0.5
    report(mon, range(8, 16), off)
    assert 0.0 < mon.last_error <= 0.5 * np.sqrt(d) + 1e-9



def xiao_led(name: str, run: str) -> str:
    """A scenario of xiao-6 led by 0, 1, 2, async at 25 Hz, with ``run``'s lines in [run]."""
    return (f'name = "{name}"\n[formation]\nshape = "xiao-6"\nleaders = [0, 1, 2]\n[run]\n'
            f'mode = "async"\nrate = 25\n{run}\n[record]\nfigures = false\n')


LEADERS_ONLY = "dt = 0.5\ngain = 1.0\nduration = 20\nspread = 0.5"  # 40 steps, 1.6 s


def test_a_run_whose_followers_never_come_up_is_recorded_and_not_called_converged(
        tmp_path: Path, procs) -> None:
    """`rigidswarm run --attach` to a swarm of which only the leaders ever come up (the
    followers' hosts are down): the leaders fly after their start barrier, the run records
    them to its end (it used to die with SimulationError at the first frame) and says that it
    did not converge, naming the agents never heard from (it used to say "converged", error 0)."""
    name = f"lo{time.monotonic_ns() % 10**8}"
    scenario = tmp_path / "s.toml"
    scenario.write_text(xiao_led(name, LEADERS_ONLY))
    endpoint = start_router(procs)
    procs.spawn("rigidswarm.orchestrator.cli", "designer", "--scenario", str(scenario),
                "--connect", endpoint, name="designer")
    # the run attaches first (its first weights in hand: the delay-margin line), so the run's
    # 40 steps are still ahead when the leaders fly; started after them, a busy machine's run
    # attached at step 57 and recorded nothing
    run = procs.spawn("rigidswarm.orchestrator.cli", "run", str(scenario), "--attach", endpoint,
                      "--out", str(tmp_path / "run"), "--no-progress", name="run")
    _wait_for(tmp_path / "run.err", "delay margin", 60)
    for i in (0, 1, 2):
        procs.spawn("rigidswarm.agent", "--swarm", name, "--id", str(i), "--connect", endpoint,
                    "--mode", "async", "--rate", "25", "--dt", "0.5", "--steps", "400",
                    "--start-wait", "1", name=f"agent-{i}")
    assert procs.wait_all([run], timeout=150) == [1], procs.log("run")[-3000:]
    stderr = procs.log("run")
    assert "agent(s) 3, 4, 5 of the design never reported" in stderr, stderr[-3000:]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert not summary["converged"] and summary["agents_never_heard"] == [3, 4, 5]
    assert summary["final_tracking_error"] < 1e-3  # of the leaders
    ok, text = verify_rrd(tmp_path / "run" / "run.rrd")
    assert ok, text
    # recorded past the first frame (it used to die there) to the run's end: the run reached its
    # last step (not stopped early) and the recording's last frame is the summary's last one
    assert summary["samples"] >= 3 and summary["stopped_early"] is None, summary
    steps = [s for s in rrd_contents(tmp_path / "run" / "run.rrd")
             .column("/metrics/tracking_error", "step") if s is not None]
    assert max(steps, default=-1) * 0.5 == pytest.approx(summary["final_time"]), steps


def test_ctrl_c_before_the_first_design_starts_no_agent(tmp_path: Path) -> None:
    """SIGINT to `rigidswarm run` while its designer is still starting: the run ends (130) with
    a readable summary and recording, and starts no agent (it used to spawn all N after the
    Ctrl-C, only to stop them again)."""
    scenario = tmp_path / "s.toml"
    scenario.write_text(xiao_led(f"ci{time.monotonic_ns() % 10**8}", LEADERS_ONLY))
    out = tmp_path / "run"
    run = subprocess.Popen([sys.executable, "-m", "rigidswarm.orchestrator.cli", "run",
                            str(scenario), "--out", str(out), "--no-progress"], cwd=ROOT,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    # the designer's log appears when it is spawned; it needs seconds to import and solve
    while not (out / "logs" / "designer.log").exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    run.send_signal(signal.SIGINT)
    _, err = run.communicate(timeout=60)
    assert run.returncode == 130, err[-2000:]
    assert "interrupted before any agent flew" in err
    assert not list((out / "logs").glob("agent-*")), sorted((out / "logs").iterdir())
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and summary["samples"] == 0 and not summary["converged"]
    ok, text = verify_rrd(out / "run.rrd")
    assert ok, text


def test_the_monitor_takes_an_epoch_that_keeps_an_agent_without_links() -> None:
    """A leaderless 2x4 grid loses agents 6, 4 and 7: of the survivors 0-3 lie on a line and 5
    off it, and no PSD stress reaches 5 (its row sums to 0), so the designer's epoch 3 (a valid
    stress of all five) has links among 0-3 only. The monitor used to take the epoch's agents
    from its links alone, found them collinear and dropped the designer's epoch as a forgery
    (``bad``), keeping dead agent 7's."""
    from rigidswarm.designer.policy import ServiceConfig, weights_message
    from rigidswarm.designer.problem import DesignParams
    from rigidswarm.designer.swarm import SwarmDesigner

    grid = Formation("grid", np.array([[x, y] for y in range(2) for x in range(4)], float))
    designer, cfg = SwarmDesigner(grid, DesignParams()), ServiceConfig("g", grid)
    mon = Monitor(grid, None, RunHistory(dt=0.5, duration=100.0), None, rate=25.0)
    for i in range(grid.n):
        mon.on_alive(i, True)
    mon.on_weights(weights_message(cfg, designer.start(), None))
    for i in (6, 4, 7):
        mon.on_alive(i, False)  # the monitor hears the token go, as the designer does
        designer.agent_left(i)
        epoch = designer.update()
        assert epoch is not None, designer.refusal
        mon.on_weights(weights_message(cfg, epoch, None))
    assert {v for e in epoch.design.edges for v in e} == {0, 1, 2, 3}  # 5 has no link
    assert mon.bad == 0 and [r.epoch for r in mon.history.epochs] == [0, 1, 2, 3]
    last = mon.history.epochs[-1]
    assert last.agents == (0, 1, 2, 3, 5) and last.valid and last.rate > 0
    # its frames cover 5 too: at an affine image of P the error is 0
    report(mon, range(6), {i: A @ grid.positions[i] + B for i in last.agents})
    assert mon.next_step >= 2 and np.max(mon.history.errors) < 1e-9
    # a watcher joining now: its first epoch is this one; it knows the live agents' tokens
    late = Monitor(grid, None, RunHistory(dt=0.5, duration=100.0), None, joins_late=True)
    for i in last.agents:
        late.on_alive(i, True)
    late.on_weights(weights_message(cfg, epoch, None))
    assert late.bad == 0 and late.agents == last.agents


def test_a_late_watcher_hearing_fewer_agents_than_it_expects_still_starts() -> None:
    """Six live tokens, but only agents 0 and 1 reach the watcher (a partition): it waits for
    a quorum of three, and QUORUM_WAIT_S after the first position starts with the two, at
    their clock (not at step 0), their frames complete once the others' lag is over."""
    from rigidswarm.orchestrator.monitor import QUORUM_WAIT_S

    now = [100.0]
    late = Monitor(HEXAGON, None, RunHistory(dt=0.5, duration=100.0), None, joins_late=True,
                   clock=lambda: now[0])
    late.on_weights(Weights.from_design_dict(design_sparse_stress(HEXAGON).to_dict()))
    for i in range(6):
        late.on_alive(i, True)
    heard = {i: HEXAGON.positions[i] for i in (0, 1)}
    report(late, range(40, 50), heard)
    assert late.next_step == 0 and not late.history.errors  # waiting for a third
    now[0] += 0.5 * QUORUM_WAIT_S
    report(late, range(50, 52), heard)
    assert late.next_step == 0
    now[0] += QUORUM_WAIT_S
    report(late, range(52, 60), heard)
    assert late.next_step >= 51 and late.history.steps[0] >= 50  # started at the swarm's clock


def _wait_for(path: Path, text: str, timeout: float, count: int = 1) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and path.read_text(errors="replace").count(text) >= count:
            return
        time.sleep(0.1)
    raise AssertionError(f"not {count} x {text!r} in {path} within {timeout:g} s")


# The run stops the swarm at step 750: at 25 Hz, 24 s of flight after the 6 s wait for it and
# the watch to attach (a busy machine took 3.5 s to start the watch, 20 s the run); 150 frames
# a second, which a run on a busy machine records as they come (at 100 Hz it fell behind).
LATE = "dt = 1.0\ngain = 1.5\nduration = 750"


def test_watch_and_run_attach_join_a_swarm_hundreds_of_steps_into_its_flight(
        tmp_path: Path, procs) -> None:
    """`rigidswarm watch` and `rigidswarm run --attach` started while a swarm flies, several
    hundred steps in: both record from the swarm's clock on. Both used to drop every frame as
    "too far ahead" (the bound was against step 0 while no other agent had been heard),
    recording nothing; the run then waited for its wall-clock cap."""
    swarm, n = f"late{time.monotonic_ns() % 10**8}", 6
    scenario = tmp_path / "s.toml"
    scenario.write_text(xiao_led(swarm, LATE))
    endpoint = start_router(procs)
    procs.spawn("rigidswarm.orchestrator.cli", "designer", "--scenario", str(scenario),
                "--connect", endpoint, name="designer")
    agents = [procs.spawn("rigidswarm.agent", "--swarm", swarm, "--id", str(i), "--connect",
                          endpoint, "--mode", "async", "--rate", "25", "--steps", "1500",
                          name=f"agent-{i}") for i in range(n)]
    _wait_for(tmp_path / "agent-0.err", "first frame", 60)
    time.sleep(6.0)  # ~150 steps at 25 Hz (fewer on a busy machine: then it only joins later)
    watch = procs.spawn("rigidswarm.orchestrator.cli", "watch", "--swarm", swarm, "--connect",
                        endpoint, "--out", str(tmp_path / "watch"), "--no-figures", name="watch")
    run = subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(scenario),
                          "--attach", endpoint, "--out", str(tmp_path / "run"), "--no-progress"],
                         cwd=ROOT, capture_output=True, text=True, timeout=150)
    assert procs.wait_all(agents, timeout=60) == [0] * n, procs.log("agent-0")[-2000:]
    _wait_for(tmp_path / "watch.err", "[stop] the swarm was told to stop", 30)  # by the run
    assert procs.wait_all([watch], timeout=60) == [0], procs.log("watch")[-2000:]
    for out in ("watch", "run"):
        seen = json.loads((tmp_path / out / "summary.json").read_text())
        assert seen["bad_messages"] == 0 and seen["samples"] >= 30, (out, seen["samples"])
        assert seen["final_tracking_error"] < 1e-3 and seen["agents_never_heard"] == [], out
        first = seen["final_time"] - (seen["samples"] - 1)  # dt = 1: one frame per step
        assert first > 100, (out, first)  # frames start where the swarm was, not at step 0
        ok, text = verify_rrd(tmp_path / out / "run.rrd")
        assert ok, (out, text)
    assert run.returncode == 0, run.stderr[-2000:]


# The designer is killed well after epoch 1 designed agent 3 out: at 25 Hz with dt = 0.5 a
# simulated second is 80 ms of wall time, and that re-design took until t = 11.5 on a quiet
# machine (so a kill at t = 12 raced it on a busy one); the restart's epoch 2 comes at t ≈ 52.
RESTART = """
name = "{name}"
[formation]
shape = "polygon-10"
[design]
stale_after = 0.3
[run]
mode = "async"
rate = 25
dt = 0.5
gain = 1.0
duration = 120
spread = 0.3
[[faults]]
t = 5
kill = 3
[[faults]]
t = 40
kill = "designer"
[record]
figures = false
"""


def test_a_restarted_designer_leaves_out_the_agents_that_died_before(tmp_path: Path) -> None:
    """Agent 3 dies and is designed out; then the designer is SIGKILLed and restarted. The new
    designer never saw 3's token go: it used to design over all ten agents again (epoch 2 had
    links 2-3, 3-4, 3-8 to the dead agent, whose frozen last position the neighbours held).
    `rigidswarm run` now tells it which agents are gone, and hands it the frame the swarm flies:
    it goes on with epoch 1 (no copy of it as epoch 2) and keeps 3 out."""
    scenario = tmp_path / "s.toml"
    scenario.write_text(RESTART.format(name=f"dr{time.monotonic_ns() % 10**8}"))
    run = subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(scenario),
                          "--out", str(tmp_path / "run"), "--no-progress"], cwd=ROOT,
                         capture_output=True, text=True, timeout=150)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    kinds = [e["kind"] for e in summary["events"]]
    assert "restart" in kinds, run.stderr[-2000:]
    epochs = summary["epochs"]
    assert len(epochs) >= 2 and 3 not in epochs[1]["agents"], epochs
    assert all(3 not in e["agents"] and e["valid"] for e in epochs[2:]), epochs
    # a later epoch (the link watch may heal under load) is a change, never a copy
    assert all(e["removed_links"] or e["added_links"] for e in epochs[1:]), epochs
    log = (tmp_path / "run" / "logs" / "designer.log").read_text(errors="replace")
    assert "epoch 1 (resumed)" in log, log[-3000:]
    assert run.returncode == 0, run.stderr[-2000:]


def test_a_restarted_designer_with_too_few_agents_left_designs_over_all() -> None:
    """When the agents left hold no stress (the designer before it had refused and kept its
    epoch), the restarted designer designs over every agent, as before, instead of failing."""
    from rigidswarm.designer.problem import DesignParams
    from rigidswarm.designer.swarm import SwarmDesigner

    epoch = SwarmDesigner(HEXAGON, DesignParams()).start(number=4, gone=(0, 1, 2, 3))
    assert epoch.number == 4 and epoch.agents == tuple(range(6)) and epoch.design.check().valid
    fewer = SwarmDesigner(HEXAGON.with_leaders(()), DesignParams()).start(number=4, gone=(1,))
    assert fewer.agents == (0, 2, 3, 4, 5) and 1 not in {v for e in fewer.design.edges for v in e}


def test_a_designer_restarted_by_hand_resumes_above_the_swarms_epoch(tmp_path: Path, procs) -> None:
    """A swarm started by hand: agent 5 dies (epoch 1 designs it out), then the designer is
    killed and started again the same way, without --first-epoch. It used to publish epoch 0,
    which the agents (on epoch 1) ignore, as every later epoch up to 1: the swarm never healed
    again; and it designed over all six agents. Their health shows epoch 1: it resumes above
    it, without agent 5 (no liveliness token). Then a ``stop`` on ``ctl`` ends the swarm: the
    designer (ctl is addressed to every process) stops with it and reads the agents leaving as
    no deaths (it used to publish an epoch promoting a leader while all exited)."""
    swarm, n = f"byhand{time.monotonic_ns() % 10**8}", 6
    endpoint = start_router(procs)
    designer = ("rigidswarm.orchestrator.cli", "designer", "--swarm", swarm, "--formation",
                "xiao-6", "--connect", endpoint)
    first = procs.spawn(*designer, name="designer")
    agents = [procs.spawn("rigidswarm.agent", "--swarm", swarm, "--id", str(i), "--connect",
                          endpoint, "--mode", "async", "--rate", "25", "--steps", "3000",
                          name=f"agent-{i}") for i in range(n)]
    _wait_for(tmp_path / "agent-0.err", "first frame", 60)
    agents[5].kill()
    _wait_for(tmp_path / "agent-0.err", "epoch 1:", 60)
    first.kill()
    first.wait(10)
    again = procs.spawn(*designer, name="designer-again")
    _wait_for(tmp_path / "designer-again.err", "without agents [5]", 60)
    for i in range(5):  # the agents follow it, none with a link to 5
        _wait_for(tmp_path / f"agent-{i}.err", "epoch 2:", 30)
        line = procs.log(f"agent-{i}").rsplit("epoch 2:", 1)[1]
        neighbours = line.split("[", 1)[1].split("]", 1)[0].split(", ")
        assert "5" not in neighbours, line[:200]
    _stop_swarm(endpoint, swarm, [again, *agents[:5]])
    log = procs.log("designer-again")
    assert "stop on ctl" in log and "epoch 3" not in log, log[-2000:]


def _stop_swarm(endpoint: str, swarm: str, members: list) -> None:
    """A ``stop`` on ``ctl``, as `rigidswarm run` sends it at the end (again each second until
    ``members`` have exited: a put before the router knows the subscribers reaches nobody);
    each must exit 0 within 60 s."""
    from rigidswarm.wire import keys
    from rigidswarm.wire.messages import Control
    from rigidswarm.wire.session import ZenohOptions, open_session

    deadline = time.monotonic() + 60
    with open_session(ZenohOptions(connect=(endpoint,))) as session:
        while any(m.poll() is None for m in members) and time.monotonic() < deadline:
            session.put(keys.ctl(swarm), Control("stop", time.time()).encode())
            time.sleep(1.0)
    assert [m.poll() for m in members] == [0] * len(members)
