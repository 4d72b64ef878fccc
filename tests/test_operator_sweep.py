"""What a new user's sweep of `rigidswarm run` found (docs/running.md, "An operator's sweep"):
an interrupted run claimed `converged`, a signal while the figures were written killed the
orchestrator without a verdict, and a leader back after a death was reported as promoted.

Real processes on loopback (the hosted router, the designer, the agents); the epoch records are
fed real P1 designs.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np

from rigidswarm.orchestrator.recorder import rrd_contents, verify_rrd
from tests.test_run import processes_of

ROOT = Path(__file__).resolve().parents[1]


def test_an_interrupted_run_is_not_converged_and_says_why(swarm) -> None:
    """A SIGTERM at t = 60 of 200, after polygon-10 has converged (≈ 33 s): the summary says
    the run stopped early and is not converged (it was `converged: true`, `stopped_early: null`);
    the recording still verifies and covers the flown time only."""
    def interrupt(t: float, _event) -> None:
        if t >= 60 and not fired:
            fired.append(t)
            os.kill(os.getpid(), signal.SIGTERM)  # caught by the engine's stop_on_signals

    fired: list[float] = []
    result = swarm.run({"formation": {"shape": "polygon-10", "leaders": [0, 3, 7]},
                        "run": {"rate": 25, "dt": 0.5, "duration": 200, "seed": 1}},
                       on_tick=interrupt)
    s = result.summary
    assert fired and result.interrupted and result.exit_code == 130
    assert s["final_tracking_error"] < s["tolerance"]  # converged by then ...
    assert not s["converged"] and not result.converged  # ... but the run was cut short
    assert "interrupted" in (s["stopped_early"] or "")
    assert s["final_time"] < 200
    assert not processes_of(s["swarm"])
    ok, text = verify_rrd(result.rrd_path)
    assert ok, text
    times = [v for v in rrd_contents(result.rrd_path).column("/metrics/tracking_error", "sim_time")
             if v is not None]
    assert max(times) / 1e9 <= s["final_time"] + 1e-9


def test_a_signal_while_the_figures_are_written_still_finishes_the_run_folder(tmp_path: Path) -> None:
    """SIGTERM lands while error.png is being written (an audit hook sends it when the file is
    opened): the orchestrator finishes both figures and prints its verdict with the run's exit
    code (it died by the signal, exit -15, with no epochs.png and no verdict)."""
    name = f"fig{uuid.uuid4().hex[:8]}"
    scenario = tmp_path / f"{name}.toml"
    scenario.write_text(f'name = "{name}"\n[formation]\nshape = "xiao-6"\n'
                        "[run]\nrate = 25\ndt = 0.5\nduration = 20\n")
    out = tmp_path / "run"
    code = ("import os, signal, sys\n"
            "sent = []\n"
            "def hook(ev, args):\n"
            "    if ev == 'open' and str(args[0]).endswith('error.png') and not sent:\n"
            "        sent.append(1)\n"
            "        os.kill(os.getpid(), signal.SIGTERM)\n"
            "sys.addaudithook(hook)\n"
            "from rigidswarm.orchestrator.cli import main\n"
            "sys.exit(main(['run', sys.argv[1], '--out', sys.argv[2], '--no-progress']))\n")
    proc = subprocess.run([sys.executable, "-c", code, str(scenario), str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode in (0, 1), (proc.returncode, proc.stderr[-2000:])
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(f"{name}: ") and "wrote summary.json" in last, last
    assert (out / "error.png").stat().st_size > 0 and (out / "epochs.png").stat().st_size > 0
    s = json.loads((out / "summary.json").read_text())
    assert not s["interrupted"] and s["final_time"] == 20
    assert not processes_of(name)


def test_a_leader_back_after_a_death_is_not_reported_as_promoted() -> None:
    """xiao-6 (leaders 0, 1, 2): leader 1 dies, follower 5 is promoted (epoch 1); leader 1 comes
    back (epoch 2, leaders 0, 1, 2, 5). Only 5 was ever a promoted follower; epoch 2 promoted
    nobody (it said "1 promoted")."""
    from rigidswarm import design, load_formation
    from rigidswarm.model.formations import Formation
    from rigidswarm.orchestrator.monitor import Monitor
    from rigidswarm.orchestrator.summary import RunHistory
    from rigidswarm.wire.messages import Weights

    full = load_formation("xiao-6")
    positions = tuple(tuple(map(float, p)) for p in full.positions)

    def weights(epoch: int, agents: list[int], leaders: tuple[int, ...]) -> Weights:
        local = [agents.index(g) for g in leaders]
        d = design(Formation("part", full.positions[agents], tuple(local)))
        edges = tuple((agents[a], agents[b], float(w)) for (a, b), w in zip(d.edges, d.weights, strict=True))
        return Weights(epoch=epoch, n=6, dim=2, edges=edges, leaders=leaders, positions=positions)

    monitor = Monitor(full, None, RunHistory(dt=0.5, duration=100, tol=1e-3))
    monitor.on_weights(weights(0, [0, 1, 2, 3, 4, 5], (0, 1, 2)))
    monitor.on_weights(weights(1, [0, 2, 3, 4, 5], (0, 2, 5)))
    monitor.on_weights(weights(2, [0, 1, 2, 3, 4, 5], (0, 1, 2, 5)))
    epochs = monitor.history.epochs
    assert [e.epoch for e in epochs] == [0, 1, 2] and all(e.valid for e in epochs)
    assert np.array_equal(epochs[2].leaders, (0, 1, 2, 5))
    assert epochs[1].promoted == (5,)
    assert epochs[2].promoted == ()
    assert "promoted" not in monitor.history.events[-1].text


XIAO = '[formation]\nshape = "xiao-6"\n[run]\nrate = 25\ndt = 0.5\nduration = 60\n'


def test_a_fault_on_a_link_outside_the_design_is_one_line_naming_the_file(tmp_path: Path) -> None:
    """Loss on link 0-3 of xiao-6, which epoch 0 does not have: exit code 2, one line that
    names the scenario file, the link and the links to choose from; nothing left behind."""
    name = f"nodes{uuid.uuid4().hex[:8]}"
    scenario = tmp_path / f"{name}.toml"
    scenario.write_text(f'name = "{name}"\n{XIAO}[[faults]]\nt = 20\nloss = {{link = [0, 3], p = 0.5}}\n')
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(scenario),
                           "--out", str(out), "--no-progress"], cwd=ROOT, capture_output=True,
                          text=True, timeout=180)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-2000:]
    assert lines[0].startswith(f"rigidswarm run: error: {scenario}: [[faults]] at t = 20: loss of "
                               "link 0-3, which is not in the design"), lines[0]
    assert "name one of those links" in lines[0]
    assert not out.exists() and not processes_of(name)


def test_a_later_fault_may_name_a_link_a_heal_adds(swarm) -> None:
    """xiao-6: cutting 3-5 at t = 5 makes the minimal heal add 0-3 and 3-4 (docs/running.md, the
    demo); a cut of 3-4 at t = 30 is then a fault on the design in force. It was refused at the
    start because epoch 0 has no link 3-4; only faults up to the first one that can change the
    design are checked against epoch 0 now. The run goes on 120 simulated s (4.8 s of wall
    time) after the second cut for the re-design that removes 3-4: at 30 s (1.2 s) a busy
    machine's run ended first."""
    result = swarm.run({"formation": {"shape": "xiao-6"},
                        "run": {"rate": 25, "dt": 0.5, "duration": 150}},
                       faults=[{"t": 5, "cut": [3, 5]}, {"t": 30, "cut": [3, 4]}])
    s = result.summary
    texts = [e["text"] for e in s["events"]]
    assert any("cut link 3-5" in t for t in texts) and any("cut link 3-4" in t for t in texts), texts
    assert len(s["epochs"]) >= 2 and [3, 5] in s["epochs"][1]["removed_links"]
    if [3, 4] in s["epochs"][1]["added_links"]:  # the heal the docstring describes
        assert any([3, 4] in e["removed_links"] for e in s["epochs"][2:]), s["epochs"]
    assert not processes_of(s["swarm"])


def test_a_scheduled_restart_of_a_designer_already_back_says_it_did_nothing(swarm) -> None:
    """The designer killed at t = 5 is restarted by the run's supervisor 0.5 s later; the
    scheduled `restart = "designer"` at t = 40 then has nothing to do, and its event says so
    (it read "t = 40: restart the designer", as if it had restarted it). Simulated time runs
    2.5x the wall clock here, so the supervisor has 14 s of wall time to bring the designer
    back (at dt = 0.5, 12.5x, it had 1.6 s, and a loaded machine's designer start-up took
    longer: the scheduled restart found it still down)."""
    result = swarm.run({"formation": {"shape": "xiao-6"},
                        "run": {"rate": 25, "dt": 0.1, "duration": 50}},
                       faults=[{"t": 5, "kill": "designer"}, {"t": 40, "restart": "designer"}])
    s = result.summary
    texts = [e["text"] for e in s["events"]]
    assert any(t.startswith("designer restarted") for t in texts), texts
    assert "t = 40: restart the designer (running, or not started here: nothing to do)" in texts, texts
    assert s["exits"]["designer"][0] == -9 and len(s["exits"]["designer"]) == 2
    assert not processes_of(s["swarm"])


def _catches_sigterm(pid: int) -> bool:
    with open(f"/proc/{pid}/status") as f:
        mask = next(int(line.split()[1], 16) for line in f if line.startswith("SigCgt:"))
    return bool(mask & (1 << (signal.SIGTERM - 1)))


def test_a_designer_stopped_as_soon_as_it_can_be_exits_0(tmp_path: Path) -> None:
    """The designer catches SIGTERM from its command's first line (it used to be after its
    imports and arguments: a SIGTERM in its first ≈ 0.6 s killed it, exit −15 in the run's
    `exits`). SIGTERM the moment the handler is in place: a clean exit 0 that says so."""
    import time

    log = tmp_path / "designer.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "rigidswarm.orchestrator.cli", "designer", "--formation",
             "xiao-6", "--swarm", f"sig{uuid.uuid4().hex[:6]}", "--connect", "tcp/127.0.0.1:1"],
            stdout=out, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 60
            while proc.poll() is None and not _catches_sigterm(proc.pid) \
                    and time.monotonic() < deadline:
                time.sleep(0.001)
            proc.send_signal(signal.SIGTERM)
            code = proc.wait(60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert code == 0 and "stopped (signal)" in log.read_text(), (code, log.read_text())
