"""`rigidswarm run` end to end with real processes: router (hosted), designer, N agents.

Each test flies polygon-10 (leaderless; λ_{D+2} = 0.38 so it converges in a few seconds of
wall time at 50 Hz) or xiao-6 (leaders), injects faults and checks summary.json and the .rrd.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rigidswarm.orchestrator.recorder import rrd_contents, verify_rrd

ROOT = Path(__file__).resolve().parents[1]
TOL = 1e-3

POLYGON = """
name = "{name}"
[formation]
shape = "polygon-10"
[design]
redesign = {redesign}
stale_after = 0.3
[run]
mode = "{mode}"
rate = {rate}
dt = 0.5
gain = 1.0
duration = {duration}
seed = 4
spread = 0.5
timeout = 0.05
"""


def polygon(mode: str = "async", rate: float = 50, duration: float = 40,
            redesign: bool = True) -> dict[str, Any]:
    """The POLYGON scenario as a dict, for the `swarm` fixture (rigidswarm.testing)."""
    return {"formation": {"shape": "polygon-10"},
            "design": {"redesign": redesign, "stale_after": 0.3},
            "run": {"mode": mode, "rate": rate, "dt": 0.5, "gain": 1.0, "duration": duration,
                    "seed": 4, "spread": 0.5, "timeout": 0.05}}


def recorded(result: Any) -> tuple[dict, Any]:
    """summary.json and the verified .rrd of a `swarm.run`; nothing of it is left running."""
    summary = result.summary
    assert not processes_of(summary["swarm"]), "processes left behind"
    ok, text = verify_rrd(result.rrd_path)
    assert ok, text
    return summary, rrd_contents(result.rrd_path)


def processes_of(swarm: str) -> list[int]:
    """PIDs of live processes whose command line mentions ``swarm`` (orphans would show)."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if swarm in cmd and state != "Z":
            out.append(int(entry))
    return out


def write_scenario(tmp: Path, body: str, faults: str = "", rate: float = 50,
                   figures: bool = False, **fmt: Any) -> tuple[Path, str]:
    """A scenario file with a unique swarm name (so leftovers can be found by name). Without
    ``figures`` and a ``[record]`` table of its own it writes no PNGs (matplotlib's import and
    two figures cost a run ~1.4 CPU s; test_operator_sweep and test_live_view check them)."""
    name = f"t{uuid.uuid4().hex[:10]}"
    path = tmp / f"{name}.toml"
    text = body.format(name=name, rate=rate, **fmt) + faults
    path.write_text(text + ("" if figures or "[record]" in text else
                            "\n[record]\nfigures = false\n"))
    return path, name


def run_command(path: Path, out: Path, timeout: float = 150.0,
                extra: Sequence[str] = ()) -> subprocess.CompletedProcess[str]:
    """`rigidswarm run PATH --out OUT [EXTRA]` as a user runs it; no process of it may outlive
    it."""
    proc = subprocess.run(
        [sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(path), "--out", str(out),
         "--no-progress", *extra], cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert not processes_of(path.stem), "processes left behind"
    return proc


def run_scenario(path: Path, out: Path, timeout: float = 150.0) -> tuple[int, dict, Any]:
    proc = run_command(path, out, timeout)
    assert (out / "summary.json").exists(), proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    ok, text = verify_rrd(out / "run.rrd")
    assert ok, text
    return proc.returncode, summary, rrd_contents(out / "run.rrd")


def check_recording(rrd: Any, n: int, events: list[str]) -> None:
    """Positions of every agent, edges and the events are in the .rrd."""
    rows = rrd.column("/swarm/agents", "Points2D:positions")
    assert len(rows) > 20 and max(len(r) for r in rows) == n
    assert np.isfinite(np.array(rows[-1])).all()
    assert rrd.rows["/swarm/edges/positive"] > 0 and rrd.rows["/metrics/tracking_error"] > 20
    strips = rrd.column("/swarm/edges/positive", "LineStrips2D:strips")
    assert max(len(s) for s in strips) > 0
    text = "\n".join(rrd.events)
    for needle in events:
        assert needle in text, text


def errors_between(summary: dict, rrd: Any, t0: float, t1: float) -> np.ndarray:
    t = np.array(rrd.column("/metrics/tracking_error", "sim_time")[1:]) / 1e9
    e = np.array([r[0] for r in rrd.column("/metrics/tracking_error", "Scalars:scalars")[1:]])
    return e[(t >= t0) & (t <= t1)]


def safe_distance(scenario: dict[str, Any] | str) -> float:
    """A ``[safety] min_distance`` for POLYGON (a dict or its TOML text): the default (half
    polygon-10's side, 0.618 / 2), or below the closest pair of the random start (spread 0.5),
    so that no agent starts inside another's barrier."""
    from rigidswarm.model.safety import default_min_distance
    from rigidswarm.orchestrator.scenario import parse_scenario_text
    from rigidswarm.orchestrator.scenario_file import scenario_to_toml

    text = scenario if isinstance(scenario, str) else scenario_to_toml(scenario)
    z0 = parse_scenario_text(text).initial_positions
    return min(default_min_distance(z0) * 2 * 0.9, 0.618 / 2)


def check_safety(s: dict, rrd: Any, d_s: float, n_reports: int = 10) -> None:
    """Every agent ran the safety filter on its commands and no pair came closer than ``d_s``
    (issue 27, point 6: faults still heal with the filter on). Whether the filter had to act
    depends on the flight (under 30 % loss and a suite's load no pair came near d_s); the
    safe-shrink example is the run that forces it to."""
    assert s["closest_approach"]["distance"] >= d_s, s["closest_approach"]
    agents = s["safety"]["agents"]
    assert len(agents) == n_reports, agents
    assert all(a and abs(a["min_distance"] - d_s) < 1e-9 and a["filtered"] > 0
               for a in agents.values()), agents
    assert rrd.rows["/safety/closest_approach"] > 20


def test_converges_with_30_percent_loss_on_every_link(swarm: Any) -> None:
    """With the safety filter on in every agent (issue 27, point 6)."""
    scenario = polygon(duration=40)
    d_s = safe_distance(scenario)
    scenario["safety"] = {"min_distance": d_s}
    result = swarm.run(scenario, faults=[{"t": 0, "loss": {"p": 0.3}}])
    s, rrd = recorded(result)
    check_safety(s, rrd, d_s)
    assert result.exit_code == 0 and result.converged and s["converged"]
    assert s["final_tracking_error"] < TOL
    assert len(s["epochs"]) == 1
    links = s["links"]
    assert links and all(v["sent"] > 0 for v in links.values())
    dropped = sum(v["dropped"] for v in links.values())
    faulted = sum(v["faulted"] for v in links.values())  # arrived while the loss was on
    received = sum(v["received"] for v in links.values())
    assert 0 < faulted <= dropped + received
    # 30 % of the samples under the loss were dropped (frames before it, while a busy machine
    # still starts the agents, are in received but not in faulted)
    assert 0.2 < dropped / faulted < 0.4
    assert all(code == 0 for name, code in s["exits"].items())
    check_recording(rrd, 10, ["loss p = 0.3 on every link", "[epoch] epoch 0"])


def stale_links(cause: str) -> set[tuple[int, int]]:
    """The links of a jump's "links reported stale: 2<-1/3, 1<-2" line, as (i, j) pairs."""
    if not cause.startswith("links reported stale: "):
        return set()
    entries = cause.removeprefix("links reported stale: ").split(" (+")[0].split(", ")
    return {(int(a), int(b)) for a, bs in (e.split("<-") for e in entries) for b in bs.split("/")}


def _arrivals(at: Sequence[float], batch: int = 5) -> Any:
    """A tap's ``poll``: ``batch`` samples become due at each time in ``at`` (s from now)."""
    start, due = time.monotonic(), list(at)

    def poll() -> int:
        ready = [a for a in due if time.monotonic() - start >= a]
        for a in ready:
            due.remove(a)
        return batch * len(ready)
    return poll


def test_the_end_of_a_run_takes_the_samples_still_on_their_way() -> None:
    """Every agent has exited but a starved router still delivers what they sent: the run is
    judged after it (a run on a busy machine was judged at step 29 of 80, stopped early)."""
    from rigidswarm.orchestrator.run_phases import drain

    assert drain(_arrivals([0.0, 0.2, 0.4]), quiet=2.0, limit=30.0) == 15  # gaps < quiet
    assert drain(_arrivals([0.0, 20.0]), quiet=30.0, limit=0.5) == 5  # bounded by the limit


@pytest.mark.parametrize(("redesign", "silent"), [(False, False), (True, False), (True, True)],
                         ids=["without-redesign", "with-redesign", "silent-loss-detected"])
def test_cut_of_a_positive_link(tmp_path: Path, redesign: bool, silent: bool) -> None:
    """Cutting a positively stressed link of polygon-10 leaves an indefinite Ω: without
    re-design the error grows and stays above 1e-3; with re-design it re-converges (with the
    safety filter on in every agent, never closer than d_s). ``silent``:
    the link loses every sample (loss p = 1) and nobody reports a cut; the designer finds it
    from both ends' health reports (stale for longer than stale_after)."""
    from rigidswarm.designer.p1 import design_sparse_stress
    from rigidswarm.model.formations import load_formation

    design = design_sparse_stress(load_formation("polygon-10"))
    (i, j), w = max(zip(design.edges, design.weights, strict=True), key=lambda e: e[1])
    omega = design.omega
    omega[i, j] += w
    omega[j, i] += w
    omega[i, i] -= w
    omega[j, j] -= w
    assert np.linalg.eigvalsh(omega)[0] < -1e-3  # the cut leaves Ω indefinite
    # 25 Hz: on a loaded machine the re-design takes a fraction of a second of wall time,
    # during which the swarm diverges; at 25 Hz that is fewer simulated seconds. The minimal
    # heal of a perimeter cut re-converges at λ ≈ 0.22 (P1 from scratch: 0.32), hence the time.
    fault = f"loss = {{link = [{i}, {j}], p = 1.0}}" if silent else f"cut = [{i}, {j}]"
    safety = redesign and not silent  # the healed cut, with the safety filter on (issue 27)
    # The filter slows the bunched start (barriers, and each agent held still until its
    # sensing sees, a tick of 0.5 s each): the cut comes later.
    t_cut = 30 if safety else 20
    path, _ = write_scenario(tmp_path, POLYGON, f"[[faults]]\nt = {t_cut}\n{fault}\n", rate=25,
                             redesign=str(redesign).lower(), mode="async",
                             duration=150 if silent else 130)
    if safety:
        d_s = safe_distance(path.read_text())
        path.write_text(path.read_text() + f"[safety]\nmin_distance = {d_s}\n")
    code, s, rrd = run_scenario(path, tmp_path / "run")
    if safety:
        check_safety(s, rrd, d_s)
    before = errors_between(s, rrd, t_cut - 5, t_cut)
    assert before.max() < 1e-2  # converging before the cut
    # messages accounted for: a frame the cut drops was sent too
    links = s["links"]
    assert all(v["sent"] >= v["received"] + v["dropped"] for v in links.values()), links
    assert links[f"{i}-{j}"]["dropped"] > links[f"{i}-{j}"]["received"] > 0
    check_recording(rrd, 10, [f"link {i}-{j}"])
    designer_log = (tmp_path / "run" / "logs" / "designer.log").read_text()
    assert s["unexplained_jumps"] == 0, s["jumps"]  # every rise of δ has its cause (issue 29)
    if silent:
        assert f"link {i}-{j} dead (stale on both ends" in designer_log, designer_log
    if redesign:
        assert code == 0 and s["converged"] and s["final_tracking_error"] < TOL
        assert len(s["epochs"]) == 2
        assert [i, j] in s["epochs"][1]["removed_links"] and s["epochs"][1]["valid"]
        ttc = [e["time_to_converge"] for e in s["after_events"] if e["kind"] == "epoch"]
        assert ttc[-1] is not None
        assert "[epoch] epoch 1" in "\n".join(rrd.events)
    else:
        assert code == 1 and not s["converged"] and s["final_tracking_error"] > TOL
        assert len(s["epochs"]) == 1
        after = errors_between(s, rrd, 25, 70)
        assert after[-1] > 3 * after[0]  # growing: the remaining Ω is indefinite
        # the growth is a jump of δ, explained by the cut, and an event of the recording
        rise = [jp for jp in s["jumps"] if jp["t"] >= 20 and jp["factor"] > 3]
        cut_at = next(e["t"] for e in s["events"] if e["kind"] == "fault" and f"{i}-{j}" in e["text"])
        assert rise and any(f"fault at t = {cut_at:g}" in c or {(i, j), (j, i)} & stale_links(c)
                            for c in rise[0]["causes"]), s["jumps"]
        assert any(e.startswith("[jump] tracking error") for e in rrd.events)
        assert "re-design disabled" in designer_log
        failed = rrd.column("/swarm/edges/failed", "LineStrips2D:labels")
        assert any(row and f"{i}-{j} down" in row for row in failed)


def test_cut_with_leaders_diverges_where_the_follower_block_is_indefinite(
        tmp_path: Path) -> None:
    """xiao-6 with leaders 0, 1, 2: cutting the positively stressed follower link 3-5 leaves
    Ω_ff indefinite; without re-design the followers run away from the target."""
    from rigidswarm.designer.p1 import design_sparse_stress
    from rigidswarm.model.formations import load_formation

    form = load_formation("xiao-6")
    design = design_sparse_stress(form)
    w = dict(zip(design.edges, design.weights, strict=True))[(3, 5)]
    omega = design.omega
    omega[3, 5] += w
    omega[5, 3] += w
    omega[3, 3] -= w
    omega[5, 5] -= w
    f = list(form.followers)
    assert w > 0 and np.linalg.eigvalsh(omega[np.ix_(f, f)])[0] < -1e-2
    body = POLYGON.replace('"polygon-10"', '"xiao-6"').replace("dt = 0.5", "dt = 1.0")
    path, _ = write_scenario(tmp_path, body, "[[faults]]\nt = 20\ncut = [3, 5]\n", rate=25,
                             redesign="false", mode="async", duration=60)
    code, s, rrd = run_scenario(path, tmp_path / "run")
    assert code == 1 and not s["converged"] and len(s["epochs"]) == 1
    after = errors_between(s, rrd, 25, 60)
    assert after[-1] > 10 * after[0] and after[-1] > 10 * TOL  # exponential growth
    check_recording(rrd, 6, ["cut link 3-5"])


@pytest.mark.parametrize("safety", [False, True], ids=["", "safety-filter-and-loss"])
def test_kill_an_agent_redesigns_over_the_others(swarm: Any, safety: bool) -> None:
    """With ``safety`` every agent runs the safety filter (issue 27, point 6), under 10 % loss
    on every link too: the kill still heals, and no pair came closer than d_s."""
    scenario, faults = polygon(rate=25, duration=60), [{"t": 15, "kill": 3}]
    if safety:
        d_s = safe_distance(scenario)
        scenario["safety"] = {"min_distance": d_s}
        faults.insert(0, {"t": 0, "loss": {"p": 0.1}})
    result = swarm.run(scenario, faults=faults)
    s, rrd = recorded(result)
    if safety:
        check_safety(s, rrd, d_s, n_reports=9)  # agent 3 is killed: no report
    code = result.exit_code
    assert len(s["epochs"]) == 2
    e1 = s["epochs"][1]
    assert 3 not in e1["agents"] and len(e1["agents"]) == 9 and e1["valid"]
    assert s["exits"]["agent-3"] == -signal.SIGKILL
    start = errors_between(s, rrd, 0, 1).max()
    after = errors_between(s, rrd, 15, 60)
    assert after.max() < 5 * start  # bounded: the distortion is of the order of the start
    assert s["final_tracking_error"] < TOL and code == 0
    assert any(e["kind"] == "death" and "agent 3" in e["text"] for e in s["events"])
    check_recording(rrd, 10, ["kill agent 3", "agent 3 liveliness token gone", "epoch 1"])


def test_kill_the_designer_and_the_swarm_keeps_its_formation(tmp_path: Path) -> None:
    """Agents fly on their last weights without a designer; a restarted designer goes on with
    the epoch they fly (it used to publish a copy of it as epoch 1: every agent switched for
    nothing)."""
    faults = "[[faults]]\nt = 2\nkill = \"designer\"\n[[faults]]\nt = 10\nrestart = \"designer\"\n"
    # 20 Hz, 100 s: the restarted designer needs a few wall seconds to import and solve.
    path, _ = write_scenario(tmp_path, POLYGON, faults, rate=20, redesign="true",
                             mode="async", duration=100)
    old_logs = tmp_path / "run" / "logs"  # an earlier run's, in the same folder: they go
    old_logs.mkdir(parents=True)
    (old_logs / "designer.log").write_text("[designer] ready\n[designer] agent 3 gone: cannot "
                                           "re-design (only 0 agents remain); keeping epoch 0\n")
    (old_logs / "agent-99.log").write_text("[agent 99] an earlier swarm\n")
    code, s, rrd = run_scenario(path, tmp_path / "run")
    assert s["redesign_refused"] == [] and not (old_logs / "agent-99.log").exists()
    assert (old_logs / "designer.log").read_text().count("[designer] ready") == 2  # this run's
    assert s["exits"]["designer"] == [-signal.SIGKILL, 0]  # killed, then restarted and stopped
    alone = errors_between(s, rrd, 2, 10)  # no designer at all: still converging
    assert alone[-1] < alone[0] / 5
    assert code == 0 and s["converged"] and s["final_tracking_error"] < TOL
    assert [e["epoch"] for e in s["epochs"]] == [0]
    assert all(c == 0 for name, c in s["exits"].items() if name.startswith("agent"))
    check_recording(rrd, 10, ["kill the designer", "restart the designer"])
    # restarted by the fault or by the supervisor first (0.4 s apart at 20 Hz): it resumed
    assert "epoch 0 (resumed)" in (old_logs / "designer.log").read_text()


def test_killed_agent_restarts_and_rejoins(tmp_path: Path) -> None:
    faults = "[[faults]]\nt = 10\nkill = 6\n[[faults]]\nt = 25\nrestart = 6\n"
    path, _ = write_scenario(tmp_path, POLYGON, faults, rate=25, redesign="true",
                             mode="async", duration=140)
    code, s, rrd = run_scenario(path, tmp_path / "run")
    agents = [e["agents"] for e in s["epochs"]]
    assert len(agents) == 3 and 6 not in agents[1] and agents[2] == list(range(10))
    assert s["exits"]["agent-6"] == [-signal.SIGKILL, 0]
    assert any(e["kind"] == "join" and "agent 6" in e["text"] for e in s["events"])
    # it started where it was last seen, on the current epoch (1: the swarm without it)
    again = [e["text"] for e in s["events"] if "agent 6 publishing again" in e["text"]]
    # it publishes on the swarm's current epoch at once: the one that designs it back in, or the
    # one before it when that re-design crosses its first frame (the query answered just before);
    # "current" is the run's view, one epoch behind when the new weights reach the run after the
    # agent's first frame (a busy machine: "on epoch 2 (current 1)")
    found = len(again) == 1 and re.search(r"on epoch (\d+) \(current (\d+)\)", again[0])
    assert found and min(int(found[1]), int(found[2])) >= 1, again
    assert abs(int(found[1]) - int(found[2])) <= 1, again
    assert "its last reported position" in again[0]
    assert code == 0 and s["final_tracking_error"] < TOL
    # each epoch states its link changes and the rate before and after, in both outputs
    assert [e["rate_before"] is None for e in s["epochs"]] == [True, False, False]
    assert all(6 in ln for ln in map(tuple, s["epochs"][2]["added_links"]))
    check_recording(rrd, 10, ["restart agent 6", "agent 6 is back", "publishing again",
                              "(was 0.", "links removed"])


def test_ctrl_c_stops_everything_and_the_recording_verifies(tmp_path: Path) -> None:
    path, swarm = write_scenario(tmp_path, POLYGON, redesign="true", mode="async",
                                 duration=2000)
    out = tmp_path / "run"
    rrd_path = out / "run.rrd"
    with open(tmp_path / "stderr.txt", "w+") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(path), "--out", str(out)],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
        try:
            deadline = time.monotonic() + 90
            # Frames are being recorded once the file grows past the blueprint and the start.
            while time.monotonic() < deadline and (
                    not rrd_path.exists() or rrd_path.stat().st_size < 150_000):
                assert proc.poll() is None, (tmp_path / "stderr.txt").read_text()
                time.sleep(0.2)
            assert len(processes_of(swarm)) >= 12  # orchestrator, designer and 10 agents
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        err.seek(0)
        text = err.read()
    assert proc.returncode == 130, text[-2000:]
    assert "t =" in text and "error" in text  # the progress bar
    last = text.strip().splitlines()[-1]
    assert re.search(r": interrupted at t = [\d.]+ of 2000 simulated s: ", last), last
    assert not processes_of(swarm)
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] and s["samples"] > 5
    ok, verdict = verify_rrd(rrd_path)
    assert ok, verdict
    check_recording(rrd_contents(rrd_path), 10, ["interrupted"])


def test_ctrl_c_while_the_commands_are_imported_is_one_line(tmp_path: Path) -> None:
    """SIGINT lands while `rigidswarm` still imports its commands (an audit hook sends it when
    cmd_run's code is opened, and leaves a mark): one line and exit code 130, no traceback. The
    child's SIGINT is reset to Python's default first: a disposition inherited from the test
    runner (ignored) is not what a user's Ctrl-C meets."""
    mark = tmp_path / "signalled"
    code = ("import os, pathlib, signal, sys\n"
            "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
            "def hook(ev, a):\n"
            "    if ev == 'open' and 'cmd_run' in str(a[0]) and not os.path.exists(sys.argv[2]):\n"
            "        pathlib.Path(sys.argv[2]).touch()\n"
            "        os.kill(os.getpid(), signal.SIGINT)\n"
            "sys.addaudithook(hook)\n"
            "from rigidswarm.orchestrator.cli import main\n"
            "sys.exit(main(['run', 'no-such.toml', '--out', sys.argv[1]]))\n")
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path / "run"), str(mark)],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 130 and proc.stderr.strip() == "rigidswarm: interrupted", \
        (proc.returncode, proc.stderr, "signalled" if mark.exists() else "hook never fired")
    assert not (tmp_path / "run").exists()


def test_a_designer_that_cannot_design_stops_the_run_with_its_reason(tmp_path: Path) -> None:
    """No valid stress within a 0.1 radio range: the designer exits with its error, and the run
    stops at once with that error (one line, exit code 2) instead of waiting out the start
    timeout with "no weights"."""
    path, name = write_scenario(tmp_path, POLYGON + "comm_range = 0.1\n", mode="async",
                                redesign="true", duration=20)
    proc = subprocess.run(
        [sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(path), "--out",
         str(tmp_path / "run"), "--no-progress"], cwd=ROOT, capture_output=True, text=True,
        timeout=150)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "designer stopped before its first design" in lines[0], lines
    assert "smallest range that admits one" in lines[0]
    assert not processes_of(name), "processes left behind"


def test_a_run_too_short_to_converge_says_how_long_it_needs(tmp_path: Path) -> None:
    """xiao-6 with the default 60 simulated s ends above the tolerance; the last line says so,
    with the duration the design's rate needs, and a run of that duration (+25 %) converges."""
    def run(duration: float | None) -> tuple[int, str]:
        path, name = write_scenario(tmp_path, '[formation]\nshape = "xiao-6"\n'
                                    "[run]\nseed = 1\ndt = 1.0\nrate = 60\n"
                                    + ("" if duration is None else f"duration = {duration:.0f}\n"))
        proc = subprocess.run(
            [sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(path), "--out",
             str(tmp_path / name), "--no-progress"], cwd=ROOT, capture_output=True, text=True,
            timeout=300)
        assert not processes_of(name), "processes left behind"
        return proc.returncode, proc.stderr.strip().splitlines()[-1]

    code, line = run(None)
    assert code == 1 and "did NOT converge" in line, line
    needed = re.search(r"raise \[run\]\.duration to ~(\d+)\)", line)
    assert needed and int(needed.group(1)) > 60, line
    code, line = run(1.25 * int(needed.group(1)))
    assert code == 0 and "converged" in line and "raise [run].duration" not in line, line


def test_a_burst_longer_than_the_run_stalls_and_the_last_line_does_not_ask_for_more_time(
        tmp_path: Path) -> None:
    """From the start every link loses every message (bursts of 10⁵ frames): the error stays
    where it was. The last line says it stopped falling; it used to say "raise [run].duration",
    as if the error still fell at the design's rate. Every dropped frame is accounted for. At
    10 Hz: a fault lands when the orchestrator's clock passes it, and at 50 Hz one that a
    loaded machine's orchestrator sent a second late came after the swarm had converged."""
    path, _ = write_scenario(tmp_path, POLYGON, "[[faults]]\nt = 0\nburst = {p = 1.0, length = "
                             "100000}\n", rate=10, redesign="true", mode="async", duration=40)
    out = tmp_path / "run"
    proc = run_command(path, out)
    s = json.loads((out / "summary.json").read_text())
    line = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 1 and "did NOT converge" in line and "stopped falling" in line, line
    assert "raise [run].duration" not in line and abs(s["decay_rate_at_end"]) < 0.01, line
    assert all(v["sent"] >= v["received"] + v["dropped"] and v["dropped"] > v["received"]
               for v in s["links"].values()), s["links"]
    ok, text = verify_rrd(out / "run.rrd")
    assert ok, text
    check_recording(rrd_contents(out / "run.rrd"), 10, ["bursts (p = 1"])


def test_killing_every_agent_ends_the_run_and_the_last_line_says_why(tmp_path: Path) -> None:
    """A kill of all ten agents at t = 15 ends the run there: the last line names that (it
    said "raise [run].duration", from the error falling until the kill), and the run is not
    converged even when its error was already under the tolerance (as on a busy machine, where
    the kill lands steps late): it did not hold the formation to its end."""
    path, _ = write_scenario(tmp_path, POLYGON, f"[[faults]]\nt = 15\nkill = {list(range(10))}\n",
                             redesign="true", mode="async", duration=40)
    out = tmp_path / "run"
    proc = run_command(path, out)
    s = json.loads((out / "summary.json").read_text())
    line = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 1 and "every agent process has exited" in line, line
    assert re.search(r"the run stopped at t = [\d.]+ of 40", line) and "raise" not in line, line
    assert all(s["exits"][f"agent-{i}"] == -signal.SIGKILL for i in range(10)), s["exits"]
    assert s["stopped_early"] == "every agent process has exited" and not s["converged"]
    ok, text = verify_rrd(out / "run.rrd")
    assert ok, text
    check_recording(rrd_contents(out / "run.rrd"), 10, ["kill agent 9", "every agent process"])


def test_a_cut_list_no_design_survives_is_named_in_the_last_line(tmp_path: Path) -> None:
    """One [[faults]] block cuts two links of the octahedron (3-D); without 2-5 agents 2 and 5
    cannot be held, so the designer refuses to re-design and keeps epoch 0: the run's last line
    says so (it only said "did NOT converge"). The cut comes at t = 2, while the swarm is far
    from P, and the run goes on 5.8 s of wall time after it: a cut at t = 10 of a 2 s run (40 Hz)
    reached a busy machine's designer after the last step, and the swarm had converged first."""
    body = ('[formation]\nshape = "octahedron"\nleaders = [0, 1, 2, 3]\n'
            "[run]\nrate = 20\ndt = 0.5\nduration = 60\nspread = 0.3\n")
    path, name = write_scenario(tmp_path, body, "[[faults]]\nt = 2\ncut = [[0, 4], [2, 5]]\n")
    proc = subprocess.run(
        [sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(path), "--out",
         str(tmp_path / "run"), "--no-progress"], cwd=ROOT, capture_output=True, text=True,
        timeout=150)
    assert not processes_of(name), "processes left behind"
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert proc.returncode == 1 and not summary["converged"] and len(summary["epochs"]) == 1
    events = [e["text"] for e in summary["events"]]
    assert "t = 2: cut link 0-4" in events and "t = 2: cut link 2-5" in events, events
    line = proc.stderr.strip().splitlines()[-1]
    assert "the designer could not re-design" in line and "link 2-5 dead" in line, line
    assert summary["redesign_refused"] and "link 2-5 dead" in summary["redesign_refused"][0]
    assert summary["bad_messages"] == sum(summary["bad_reasons"].values())


def test_a_busy_port_is_one_line_and_leaves_no_folder(tmp_path: Path) -> None:
    """--port taken by another process: the hosted router cannot listen; one line naming the
    port and the fix, exit 2, and the run folder it had started is gone."""
    import socket

    path, name = write_scenario(tmp_path, POLYGON, mode="async", redesign="true", duration=10)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        proc = subprocess.run(
            [sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(path), "--port",
             str(port), "--out", str(tmp_path / "new" / "run"), "--no-progress"], cwd=ROOT,
            capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"cannot host the Zenoh router on tcp/127.0.0.1:{port}" in lines[0]
    assert "Address already in use" in lines[0] and "--port" in lines[0], lines
    assert not (tmp_path / "new").exists() and not processes_of(name)


def test_a_bad_trust_folder_is_one_line_and_leaves_no_folder(tmp_path: Path) -> None:
    """--trust naming no trust folder: one line with the fix, exit 2, no run folder (its
    agents/ folder used to be made before the trust folder was read)."""
    path, _ = write_scenario(tmp_path, POLYGON, mode="async", redesign="true", duration=10)
    proc = subprocess.run(
        [sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(path), "--trust",
         str(tmp_path / "no-trust"), "--out", str(tmp_path / "new" / "run"), "--no-progress"],
        cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "is not a trust folder" in lines[0] and "rigidswarm trust" in lines[0]
    assert not (tmp_path / "new").exists()


def test_a_scenario_with_no_file_is_refused_before_anything_starts(tmp_path: Path) -> None:
    """The designer process reads the scenario from its file: `run_scenario` on one parsed from
    text says so (it was a TypeError once the router was up and the run folder made)."""
    from rigidswarm.orchestrator.engine import RunConfig, run_scenario
    from rigidswarm.orchestrator.errors import UserError
    from rigidswarm.orchestrator.scenario import parse_scenario_text

    sc = parse_scenario_text('[formation]\nshape = "prism"\n[run]\nduration = 20\n')
    with pytest.raises(UserError, match=r"load_scenario\(PATH\)"):
        run_scenario(RunConfig(sc, tmp_path / "new" / "run", progress=False))
    assert not (tmp_path / "new").exists()


def test_the_last_line_names_a_refused_re_design_also_when_the_run_converged(tmp_path: Path) -> None:
    """A heal the designer found no design for keeps the old epoch (flying on a dead link); when
    the error still ends under the tolerance the line says "converged" and names the refusal."""
    from rigidswarm.orchestrator.cmd_run import report
    from rigidswarm.orchestrator.engine import RunResult
    from rigidswarm.orchestrator.run_phases import REFUSAL, designer_refusals
    from rigidswarm.orchestrator.scenario import parse_scenario_text

    sc = parse_scenario_text('[formation]\nshape = "prism"\n[run]\nduration = 20\n')
    (tmp_path / "logs").mkdir()
    log = tmp_path / "logs" / "designer.log"
    log.write_text(f"[designer] ready\n[designer] link 2-5 dead{REFUSAL}no stress); keeping epoch 1\n")
    refusals = designer_refusals(log)  # summary.json's redesign_refused
    assert refusals == [f"link 2-5 dead{REFUSAL}no stress); keeping epoch 1"]
    summary = {"final_time": 20.0, "interrupted": False, "agents_never_heard": [],
               "redesign_refused": refusals}
    line = report(RunResult(tmp_path, True, False, 4e-4, 2, summary), sc)
    assert line.startswith(f"{sc.name}: converged") and "could not re-design 1 time(s)" in line, line
    log.write_text("[designer] ready\n")
    assert designer_refusals(log) == []
    summary["redesign_refused"] = []
    assert "re-design" not in report(RunResult(tmp_path, True, False, 4e-4, 2, summary), sc)
