"""Unscripted faults (issue 11): no single frame, flood or crash breaks a swarm for good.

Pure rules first (frame order, epochs, hold-down, backoff, the monitor's clock), then the
bad-input checks of the CLI, then real runs: a standalone client that uses only zenoh and
msgpack (benchmarks/adversary.py) attacks a flying swarm whose designer is also SIGKILLed (it
converges, heals a later cut and lasts its full duration), and a SIGKILL of `rigidswarm run`
leaves no process behind.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rigidswarm.designer.swarm import SwarmDesigner
from rigidswarm.designer.watch import HoldDown
from rigidswarm.model.formations import Formation, load_formation
from rigidswarm.orchestrator.monitor import Monitor
from rigidswarm.orchestrator.recorder import RunRecorder, rrd_contents
from rigidswarm.orchestrator.summary import RunHistory
from rigidswarm.orchestrator.supervisor import Backoff
from rigidswarm.wire.messages import Position, Weights
from rigidswarm.wire.ordering import (
    JUMP_SLACK,
    MAX_EPOCH_JUMP,
    SenderOrder,
    epoch_plausible,
    sync_step_plausible,
)
from rigidswarm.wire.supervise import peak_rss_mib
from tests.conftest import ROOT, free_port
from tests.test_run import POLYGON, processes_of, safe_distance, write_scenario

# --- pure rules ------------------------------------------------------------------------------


def test_one_forged_frame_cannot_silence_a_sender() -> None:
    order = SenderOrder(rate=25.0)
    t = 0.0
    for seq in range(10):
        assert order.accept(7, seq, t) == ""
        t += 0.04
    assert order.accept(7, 10**9, t) == "implausible"  # the forged jump is dropped …
    assert order.accept(7, 10, t + 0.04) == ""  # … and the real sender is still heard
    assert order.accept(7, 9, t + 0.05) == "reordered"  # a late duplicate is dropped
    # A forged frame within the jump bound is accepted, but the sender is heard again within
    # a bounded number of frames.
    assert order.accept(7, 10 + JUMP_SLACK, t + 0.08) == ""
    heard = [order.accept(7, s, t + 0.1 + 0.04 * k) == "" for k, s in enumerate(range(11, 40))]
    assert heard.index(True) <= JUMP_SLACK and all(heard[heard.index(True):])
    # A replayed old frame is one sample; it does not make the real next frame a "jump".
    assert order.accept(7, 3, t + 1.3) == ""
    assert order.accept(7, 40, t + 1.31) == "" and order.last_seq == 40
    # Forged frames that keep pushing the counter ahead do not silence the real sender.
    for k in range(50):
        order.accept(7, order.last_seq + JUMP_SLACK, t + 1.32 + 0.001 * k)
    assert order.accept(7, 41, t + 1.4) == ""


def test_a_sender_is_heard_at_once_after_a_tcp_stall() -> None:
    """Real 30 % loss (tests/test_healing_netns.py): the frames queued during a 5 s stall arrive
    together, then the next ones after the gap the router dropped meanwhile. That gap was a jump
    "implausible" against the burst's last frame, so the fresh frames were dropped for ~2 s and
    the stale value held (the error rose 100-fold); since the first frame it is plausible."""
    order = SenderOrder(rate=50.0)
    t = 0.0
    for seq in range(500):  # 10 s heard at 50 Hz
        assert order.accept(7, seq, t) == ""
        t += 0.02
    t += 5.0  # the stall
    for seq in range(500, 550):  # the queued frames, all at once
        assert order.accept(7, seq, t) == ""
    for k, seq in enumerate(range(750, 800)):  # the fresh ones, 200 dropped by the router
        assert order.accept(7, seq, t + 0.02 * (k + 1)) == "", seq
    assert order.accept(7, 10**9, t + 2.0) == "implausible"  # still not any jump


def test_a_restarted_sender_is_heard_at_once() -> None:
    order = SenderOrder(rate=25.0)
    for seq in range(5):
        assert order.accept(1, seq, 0.04 * seq) == ""
    assert order.accept(2, 0, 1.0) == ""  # new incarnation, counter from 0
    assert order.restarts == 1


def test_step_and_epoch_bounds() -> None:
    assert sync_step_plausible(10, 10) and sync_step_plausible(11, 10)
    assert sync_step_plausible(9, 10) and not sync_step_plausible(12, 10)
    assert not sync_step_plausible(10**6, 10)
    assert epoch_plausible(3, 2) and epoch_plausible(2 + MAX_EPOCH_JUMP, 2)
    assert not epoch_plausible(2, 2) and not epoch_plausible(10**9, 2)


def polygon_monitor(duration: float = 100.0, recorder: RunRecorder | None = None,
                    **options: Any) -> tuple[Formation, Monitor]:
    """A monitor of polygon-10 (dt 0.5, 25 Hz) that has taken P1's weights for it."""
    from rigidswarm.designer.p1 import design_sparse_stress

    form = load_formation("polygon-10")
    mon = Monitor(form, None, RunHistory(dt=0.5, duration=duration), recorder, rate=25.0,
                  **options)
    mon.on_weights(Weights.from_design_dict(design_sparse_stress(form).to_dict()))
    return form, mon


def test_the_monitor_clock_is_not_dragged_by_one_frame() -> None:
    form = load_formation("polygon-10")
    mon = Monitor(form, None, RunHistory(dt=0.5, duration=100.0), None, rate=25.0, max_ahead=266)
    from rigidswarm.designer.p1 import design_sparse_stress

    d = design_sparse_stress(form)
    mon.on_weights(Weights.from_design_dict(d.to_dict()))
    t0 = time.monotonic()
    for step in range(20):
        for i in range(form.n):
            mon.on_position(Position(i, step, t0, 0, tuple(form.positions[i]), step, inc=i + 1))
        mon.advance()
    assert mon.next_step == 20
    forged = Position(3, 10**9, t0, 0, (1e6, 1e6), 10**6, inc=4)
    mon.on_position(forged)
    mon.on_position(Position(3, 10**9, t0, 0, (1e6, 1e6), 10**6, inc=99))  # new "incarnation"
    assert mon.advance() == 0 and mon.clock_step == 19 and mon.bad == 2
    # A forged epoch far ahead is not taken; the real next one is.
    mon.on_weights(Weights.from_design_dict(d.to_dict(), epoch=10**9))
    assert mon.weights.epoch == 0 and mon.bad == 3


def test_each_frame_records_the_closest_approach_of_its_own_step(tmp_path: Path) -> None:
    """Frames a single poll completes (a busy recorder catching up) each get their step's
    closest approach: a run in CI recorded 3 of ~80, the first frame of each batch taking all."""
    gaps = [0.5 + 0.1 * k for k in range(12)]  # agent 1 approaches agent 0 at its step's gap
    with RunRecorder(tmp_path / "r.rrd", 2) as rec:
        form, mon = polygon_monitor(recorder=rec)
        t0 = time.monotonic()
        for step, gap in enumerate(gaps):
            for i in (1, 0, *range(2, form.n)):  # 1 first: its gap against 0 as it stands
                z = 10.0 * form.positions[i]
                z = 10.0 * form.positions[0] + (gap, 0.0) if i == 1 else z
                mon.on_position(Position(i, step, t0, 0, tuple(z), step, inc=i + 1))
        assert mon.advance() == len(gaps)  # one poll, twelve frames
    recorded = rrd_contents(tmp_path / "r.rrd").column("/safety/closest_approach",
                                                       "Scalars:scalars")
    assert np.allclose([row[0] for row in recorded], gaps)


def test_an_agent_leaving_after_the_last_step_is_no_death() -> None:
    """A recording that lags the agents is not yet closing when they finish: an agent whose
    token goes after it reported the run's last step left, it did not die; one gone before did."""
    form, mon = polygon_monitor(duration=10.0, last_step=20)
    t0 = time.monotonic()
    for i in range(form.n):
        mon.on_alive(i, True)
        for step in range(21 if i != 4 else 12):  # agent 4 stops short of step 20
            mon.on_position(Position(i, step, t0, 0, tuple(form.positions[i]), step, inc=i + 1))
    mon.on_alive(3, False)
    mon.on_alive(4, False)
    kinds = {e.text: e.kind for e in mon.history.events}
    assert kinds["agent 3 left after the run's last step 20"] == "exit"
    assert kinds["agent 4 liveliness token gone"] == "death"


def test_links_come_back_after_a_hold_down_that_doubles() -> None:
    hold = HoldDown(base=2.0)
    link = (3, 5)
    hold.died(link, 0.0)
    hold.report(3, {5: False, 1: True}, 0.5)  # 3 hears 5 again (its link to 1 is stale)
    hold.report(5, {3: True}, 0.5)  # 5 does not hear 3 yet: not yet
    assert not hold.due(3.0)
    hold.report(5, {3: False}, 3.0)
    assert not hold.due(4.9) and hold.due(5.0) == {link}
    hold.died(link, 6.0)  # it died again: the hold-down doubles
    hold.report(3, {5: True}, 6.0)
    hold.report(3, {5: False}, 6.5)
    assert not hold.due(10.4) and hold.due(10.5) == {link}


def test_the_designer_returns_to_the_best_design_when_a_link_is_back() -> None:
    from rigidswarm.designer.problem import DesignParams

    state = SwarmDesigner(load_formation("xiao-6", leaders=[0, 1, 2]), DesignParams())
    first = state.start()
    link = max(zip(first.design.edges, first.design.weights, strict=True), key=lambda e: e[1])[0]
    state.link_dead(link, "stale")
    second = state.update()
    assert second is not None and link not in second.design.edges
    state.link_restored(link, "hold-down over")
    third = state.update()
    assert third is not None and third.number == 2 and third.dead_links == ()
    assert math.isclose(third.design.metrics.n_edges, first.design.metrics.n_edges)


def test_restart_backoff() -> None:
    b = Backoff(first=0.5, cap=4.0, stable=30.0)
    assert b.died(0.0) == 0.5 and not b.due(0.4) and b.due(0.5)
    b.started(0.5)
    assert b.died(1.0) == 1.0  # died soon after its start: wait longer
    b.started(2.0)
    assert b.died(3.0) == 2.0
    b.started(5.0)
    assert b.died(40.0) == 0.5  # ran for 35 s: start over


def test_peak_rss_is_the_process_own() -> None:
    """VmHWM of a small child spawned by this (large, pytest) process is its own peak, not
    ours: ru_maxrss survives exec and would report ours."""
    code = "from rigidswarm.wire.supervise import peak_rss_mib; print(peak_rss_mib())"
    small = float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                 check=True, cwd=ROOT).stdout)
    big = np.ones((64, 2**20 // 8 * 4))  # ≈ 256 MiB touched here
    assert peak_rss_mib() > 256 and small < peak_rss_mib() - 200
    del big


# --- bad input: one line, exit 2, no folder, nothing running ---------------------------------

BAD_RUN = [
    ("seed = -1", "[run].seed"),
    ("spread = 1e308", "[run].spread"),
    ("rate = 1e-9", "[run].rate"),
    ("duration = 1e12", "[run].duration"),
]


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def _one_error_line(proc: subprocess.CompletedProcess, needle: str) -> None:
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = [ln for ln in proc.stderr.splitlines() if "error" in ln]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr, proc.stderr


@pytest.mark.parametrize(("line", "field"), BAD_RUN)
def test_bad_run_values_are_refused(tmp_path: Path, line: str, field: str) -> None:
    from rigidswarm.orchestrator.scenario import ScenarioError, parse_scenario_text

    with pytest.raises(ScenarioError, match=field.replace("[", r"\[").replace("]", r"\]")):
        parse_scenario_text(f'[formation]\nshape = "xiao-6"\n[run]\n{line}\n')


def test_bad_names_and_folders_are_refused(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    scen = tmp_path / "s.toml"
    scen.write_text('name = "flüge"\n[formation]\nshape = "xiao-6"\n')
    _one_error_line(_cli("run", str(scen), "--out", str(tmp_path / "r1")), "name")
    scen.write_text(f'[formation]\nshape = "xiao-6"\n[record]\nout = "{blocker}/run"\n')
    _one_error_line(_cli("run", str(scen)), "[record].out")
    for flag in ("--out", "--plot"):
        _one_error_line(_cli("design", "xiao-6", flag, f"{blocker}/d.x"), flag)
    _one_error_line(_cli("design", "xiao-6", "--prune-tol", "-1"), "--prune-tol")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file", "s.toml"]


def test_a_cut_of_a_link_not_in_the_design_is_refused(tmp_path: Path) -> None:
    from rigidswarm.designer.p1 import design_sparse_stress

    design = design_sparse_stress(load_formation("polygon-10"))
    i, j = next((a, b) for a in range(10) for b in range(a + 1, 10)
                if (a, b) not in design.edges)
    path, swarm = write_scenario(tmp_path, POLYGON, f"[[faults]]\nt = 5\ncut = [{i}, {j}]\n",
                                 rate=25, redesign="true", mode="async", duration=20)
    out = tmp_path / "runs" / "x"
    _one_error_line(_cli("run", str(path), "--out", str(out), "--no-progress"), f"{i}-{j}")
    assert not (tmp_path / "runs").exists() and not processes_of(swarm)


# --- real swarms ---------------------------------------------------------------------------


def _wait_flying(out: Path, n: int, proc: subprocess.Popen, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        logs = [out / "logs" / f"agent-{i}.log" for i in range(n)]
        if all(p.exists() and "epoch 0" in p.read_text(errors="replace") for p in logs):
            return
        assert proc.poll() is None, "the run ended before its agents flew"
        time.sleep(0.2)
    raise AssertionError("the agents did not start flying")


def _designer_pid(swarm: str) -> int | None:
    for pid in processes_of(swarm):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"designer" in cmd:
            return pid
    return None


def test_a_swarm_under_attack_whose_designer_is_killed_converges_and_lasts(
        tmp_path: Path) -> None:
    """A SIGKILL of the designer, then garbage, forged steps, forged epochs, oversized payloads
    and a flood from a standalone zenoh+msgpack client while the swarm flies, then a cut of a
    positively stressed link that only the restarted designer can heal."""
    from rigidswarm.designer.p1 import design_sparse_stress

    design = design_sparse_stress(load_formation("polygon-10"))
    (i, j), _ = max(zip(design.edges, design.weights, strict=True), key=lambda e: e[1])
    path, swarm = write_scenario(tmp_path, POLYGON, f"[[faults]]\nt = 250\ncut = [{i}, {j}]\n",
                                 rate=25, redesign="true", mode="async", duration=420)
    out, port = tmp_path / "run", free_port()
    run = subprocess.Popen([sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(path),
                            "--out", str(out), "--no-progress", "--port", str(port)], cwd=ROOT,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _wait_flying(out, 10, run)
        pid = _designer_pid(swarm)
        assert pid is not None
        os.kill(pid, signal.SIGKILL)  # restarted (with backoff) while the attacks go on
        sent = {}
        for attack in ("forged-step", "forged-epoch", "garbage", "oversized", "flood"):
            adv = subprocess.run(
                [sys.executable, str(ROOT / "benchmarks" / "adversary.py"), "--connect",
                 f"tcp/127.0.0.1:{port}", "--swarm", swarm, "--attack", attack, "--seconds",
                 "1", "--agents", "10"], capture_output=True, text=True, timeout=60)
            sent[attack] = json.loads(adv.stdout)["sent"]
        _, err = run.communicate(timeout=240)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert all(v > 0 for v in sent.values()), sent
    s = json.loads((out / "summary.json").read_text())
    assert run.returncode == 0 and s["converged"] and s["final_tracking_error"] < 1e-3, err[-3000:]
    assert s["final_time"] >= 420 - 0.5  # the run lasted its full duration
    assert s["bad_messages"] > 0
    kinds = [(e["kind"], e["text"]) for e in s["events"]]
    assert any(k == "death" and "designer" in t for k, t in kinds), kinds
    assert any(k == "restart" and "designer" in t for k, t in kinds), kinds
    healed = [e for e in s["epochs"] if [i, j] in e["removed_links"]]
    assert healed and healed[-1]["valid"] and healed[-1]["t"] >= 250
    assert len(s["exits"]["designer"]) == 2 and s["exits"]["designer"][0] == -signal.SIGKILL
    assert not processes_of(swarm)


def test_sigkill_of_the_orchestrator_leaves_no_process(tmp_path: Path) -> None:
    path, swarm = write_scenario(tmp_path, POLYGON, rate=25, redesign="true", mode="async",
                                 duration=2000)
    out = tmp_path / "run"
    run = subprocess.Popen([sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(path),
                            "--out", str(out), "--no-progress"], cwd=ROOT,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_flying(out, 10, run)
        assert len(processes_of(swarm)) >= 12
    finally:
        run.kill()
        run.wait()
    t0 = time.monotonic()
    while processes_of(swarm) and time.monotonic() - t0 < 10.0:
        time.sleep(0.05)
    left = {pid: Path(f"/proc/{pid}/cmdline").read_bytes()[:200] for pid in processes_of(swarm)}
    assert not left, f"orphans: {left}"


def test_a_silent_link_that_works_again_comes_back(tmp_path: Path) -> None:
    """Every sample of a positively stressed link lost (nobody reports a cut): the designer
    designs it out; once it carries samples again and both ends have heard each other for the
    hold-down, it is a candidate again and the designer returns to the original design."""
    from rigidswarm.designer.p1 import design_sparse_stress
    from tests.test_run import run_scenario

    design = design_sparse_stress(load_formation("polygon-10"))
    (i, j), _ = max(zip(design.edges, design.weights, strict=True), key=lambda e: e[1])
    faults = (f"[[faults]]\nt = 20\nloss = {{link = [{i}, {j}], p = 1.0}}\n"
              f"[[faults]]\nt = 60\nloss = {{link = [{i}, {j}], p = 0.0}}\n")
    path, _ = write_scenario(tmp_path, POLYGON, faults, rate=25, redesign="true", mode="async",
                             duration=200)
    code, s, _ = run_scenario(path, tmp_path / "run")
    log = (tmp_path / "run" / "logs" / "designer.log").read_text()
    assert f"link {i}-{j} dead (stale" in log and f"link {i}-{j} back" in log, log
    epochs = s["epochs"]
    assert [i, j] in epochs[1]["removed_links"] and [i, j] in epochs[-1]["added_links"]
    assert epochs[-1]["t"] > 60 and epochs[-1]["n_edges"] == len(design.edges)
    assert code == 0 and s["converged"], s["final_tracking_error"]


def test_with_trust_the_router_drops_the_forgeries(tmp_path: Path) -> None:
    """`rigidswarm run --trust DIR`: the hosted router admits members only (an outsider cannot
    even connect) and a member forging another agent's frames is denied by the access control,
    so no agent ever sees a forged frame; the swarm converges and lasts its full duration. The
    safety filter runs too: its cell-keyed sensing passes the access control (issue 27)."""
    path, swarm = write_scenario(tmp_path, POLYGON, rate=25, redesign="true", mode="async",
                                 duration=240)
    d_s = safe_distance(path.read_text())
    path.write_text(path.read_text() + f"[safety]\nmin_distance = {d_s}\n")
    trust = tmp_path / "trust"
    subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", "trust", "--scenario",
                    str(path), "--out", str(trust)], cwd=ROOT, check=True, capture_output=True)
    out, port = tmp_path / "run", free_port()
    run = subprocess.Popen([sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(path),
                            "--out", str(out), "--no-progress", "--port", str(port), "--trust",
                            str(trust)], cwd=ROOT, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True)
    member = (trust / "members" / "agent-0.cred").read_text().strip()
    try:
        _wait_flying(out, 10, run)
        reports = []
        for attack, user in (("garbage", None), ("forged-step", member), ("forged-epoch", member)):
            argv = [sys.executable, str(ROOT / "benchmarks" / "adversary.py"), "--connect",
                    f"tcp/127.0.0.1:{port}", "--swarm", swarm, "--attack", attack, "--seconds",
                    "1", "--agents", "10", "--victim", "3"] + (["--user", user] if user else [])
            adv = subprocess.run(argv, capture_output=True, text=True, timeout=60)
            reports.append(json.loads(adv.stdout))
        _, err = run.communicate(timeout=240)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert not reports[0]["opened"]  # no credentials: no session at all
    assert reports[1]["opened"] and reports[1]["sent"] > 0 and reports[2]["sent"] > 0
    s = json.loads((out / "summary.json").read_text())
    assert run.returncode == 0 and s["converged"] and s["final_time"] >= 240 - 0.5, err[-2000:]
    for i in range(10):
        drops = json.loads((out / "agents" / f"agent-{i}.json").read_text())["drops"]
        # agent-0 may publish only pos/0 and health/0: nothing forged reached anyone
        assert not {"implausible", "reordered", "key_mismatch"} & set(drops), drops
    assert [e["epoch"] for e in s["epochs"]] == [0]  # no forged weights epoch either
    assert s["closest_approach"]["distance"] >= d_s, s["closest_approach"]
    sensing = s["safety"]["agents"]
    assert len(sensing) == 10, sensing
    # The closest pair came within the sensing radius, so each heard the other on its cells
    # through the access control. Not every agent need hear one: the leaderless swarm settles on
    # an affine image of its polygon whose sides may be longer than the radius.
    pair, sensed = s["closest_approach"]["pair"], {i: a["sensed_frames"] for i, a in sensing.items()}
    assert s["closest_approach"]["distance"] < sensing[str(pair[0])]["sensing_radius"]
    assert all(sensed[str(i)] > 0 for i in pair), (pair, sensed)


def test_the_monitor_measures_frames_with_too_few_agents_to_span_the_plane() -> None:
    """Before every agent has reported, a frame may hold two agents of a 2-D swarm (no leader
    among them): their positions do not span R², yet the frame's error is defined (a projection)
    and the monitor goes on."""
    form, mon = polygon_monitor()
    t0 = time.monotonic()
    for step in range(8):
        for i in (3, 4):
            z = form.positions[i] * 2.0 + (step, 0.0)  # an affine image: error 0
            mon.on_position(Position(i, step, t0, 0, tuple(z), step, inc=i + 1))
        mon.advance()
    assert mon.next_step > 0 and mon.bad == 0
    errors = np.array(mon.history.errors)
    assert np.isfinite(errors).all() and errors.max() < 1e-9
    for step in range(8, 16):  # 5 and 6 join (four agents: an affine fit is not exact) and 3 leaves
        for i in (3, 4, 5, 6):
            z = form.positions[i] + ((50.0, -7.0) if i == 3 else (0.0, 0.0))
            mon.on_position(Position(i, step, t0, 0, tuple(z), step, inc=i + 1))
        mon.advance()
    assert mon.next_step >= 12 and np.isfinite(mon.history.errors).all()
    assert mon.last_error > 1.0


def test_the_swarm_clock_does_not_go_back_when_the_agents_ahead_leave() -> None:
    """The monitor's clock is the median of the agents' latest steps; agents leaving take their
    steps out of it, and event times went back (900, 893, 887 s) as the ones ahead left."""
    form, mon = polygon_monitor()
    t0 = time.monotonic()
    for i in range(form.n):
        mon.on_alive(i, True)
        for step in range(20 + 2 * i):  # agent i is 2 i steps ahead of agent 0
            mon.on_position(Position(i, step, t0, 0, tuple(form.positions[i]), step, inc=i + 1))
    before = mon.clock_step
    assert before == 28  # the median of 19, 21, …, 37
    for i in (9, 8, 7, 6):
        mon.on_alive(i, False)
    assert mon.clock_step == before
    times = [e.t for e in mon.history.events]
    assert times == sorted(times)


def test_the_last_agent_flying_is_not_ahead_of_the_ones_that_left() -> None:
    """A frame is measured against the other live agents' median; with none left (the end of a
    run, the others exited) it was measured against step 0, so the last agent's frames were
    counted as bad (`pos:ahead`, 1 in 4 fault-free runs). The swarm's clock is the reference."""
    form, mon = polygon_monitor(max_ahead=16)
    t0 = time.monotonic()
    for i in range(form.n):
        mon.on_alive(i, True)
    for step in range(40):
        for i in range(form.n):
            mon.on_position(Position(i, step, t0, 0, tuple(form.positions[i]), step, inc=i + 1))
        mon.advance()
    for i in range(1, form.n):
        mon.on_alive(i, False)
    for step in range(40, 46):
        mon.on_position(Position(0, step, t0, 0, tuple(form.positions[0]), step, inc=1))
    assert mon.bad == 0, mon.bad_reasons
    # still a frame far ahead of the swarm's clock is dropped
    mon.on_position(Position(0, 10**6, t0, 0, tuple(form.positions[0]), 10**6, inc=1))
    assert mon.bad_reasons == {"pos:ahead": 1}


def test_a_token_seen_again_as_the_run_closes_is_not_an_agent_back() -> None:
    """Site routers shutting down still hand out copies of tokens that went: the monitor logged
    "agent i is back" after the exit events (test_sites under load)."""
    form = load_formation("polygon-10")
    mon = Monitor(form, None, RunHistory(dt=0.5, duration=100.0), None, rate=25.0)
    for i in range(form.n):
        mon.on_alive(i, True)
    mon.on_alive(3, False)
    mon.on_alive(3, True)  # during the run: a real come-back
    assert mon.rejoined == [3]
    mon.closing = True
    for i in range(form.n):
        mon.on_alive(i, False)
    mon.on_alive(4, True)
    kinds = [e.kind for e in mon.history.events]
    assert kinds.count("join") == 1 and kinds[-1] == "exit" and mon.rejoined == [3], kinds
