"""Agents forked from a preloaded server (orchestrator/forkserver.py, ``[run] spawn``): each is
still its own OS process, in its own session, with its environment and log; it stops on
SIGTERM and dies with the orchestrator, SIGKILL included; a run of forked agents flies, loses
and restarts an agent, and reports how long its agents took to fly (summary.json startup).
Real processes throughout; the process group lives in a child interpreter so that its fork
server is not this test process's."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rigidswarm.orchestrator.errors import UserError
from rigidswarm.orchestrator.forkserver import FORK_FROM, forkable, spawn_method
from rigidswarm.orchestrator.scenario import ScenarioError, load_scenario, parse_scenario_text
from rigidswarm.wire.report import AgentReport

ROOT = Path(__file__).resolve().parents[1]

GROUP = """
import json, os, sys, time
from pathlib import Path
from rigidswarm.orchestrator.forkserver import BODY_PRELOAD
from rigidswarm.orchestrator.launch import ProcessGroup, free_port

def stat(pid):
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[1]), int(fields[2])  # ppid, process group

agent = [sys.executable, "-m", "rigidswarm.agent", "--swarm", "fk", "--id", "0", "--connect",
         f"tcp/127.0.0.1:{free_port()}", "--wait-router", "120"]
preload = BODY_PRELOAD if sys.argv[3] == "bodies" else ()
with ProcessGroup(Path(sys.argv[1]), fork=True, preload=preload) as g:
    helped = g.spawn("agent-help", [sys.executable, "-m", "rigidswarm.agent", "--help"])
    child = g.spawn("agent-0", agent)
    code = helped.proc.wait(60)
    log, deadline = Path(sys.argv[1]) / "agent-0.log", time.monotonic() + 60
    while time.monotonic() < deadline and \
            "waiting up to" not in (log.read_text() if log.exists() else ""):  # made by the fork
        time.sleep(0.05)  # its signal handlers are set: a SIGTERM now is a clean stop
    ppid, pgid = stat(child.pid)
    numpy = "_multiarray_umath" in Path(f"/proc/{ppid}/maps").read_text()  # in the server
    argv = [a.decode() for a in Path(f"/proc/{child.pid}/cmdline").read_bytes().split(b"\\0") if a]
    print(json.dumps({"help": code, "pid": child.pid, "ppid": ppid, "pgid": pgid,
                      "me": os.getpid(), "server_numpy": numpy, "argv": argv}),
          flush=True)
    if sys.argv[2] == "hold":
        time.sleep(300)
    print(json.dumps({"stopped": g.stop("agent-0")}), flush=True)
children = [e for e in os.listdir("/proc") if e.isdigit() and Path(f"/proc/{e}/stat").exists()
            and stat(e)[0] == os.getpid()]
print(json.dumps({"children_after_close": children}), flush=True)
"""


def test_spawn_resolves_auto_by_size_and_refuses_a_fork_into_namespaces() -> None:
    assert spawn_method("auto", FORK_FROM, placed=False) == "fork"
    assert spawn_method("auto", FORK_FROM - 1, placed=False) == "exec"
    assert spawn_method("auto", 500, placed=True) == "exec"
    assert spawn_method("exec", 500, placed=False) == "exec"
    assert spawn_method("fork", 3, placed=False) == "fork"
    with pytest.raises(ValueError, match=r'ip netns exec.*spawn = "exec"'):
        spawn_method("fork", 3, placed=True)
    assert forkable([sys.executable, "-m", "rigidswarm.agent", "--id", "1"])
    assert not forkable([sys.executable, "-m", "rigidswarm.orchestrator.cli", "designer"])
    assert not forkable(["/usr/bin/python3", "-m", "rigidswarm.agent"]) or \
        sys.executable == "/usr/bin/python3"


def test_the_scenario_key_is_checked_and_a_fork_into_namespaces_is_refused_early(
        tmp_path: Path) -> None:
    base = '[formation]\nshape = "xiao-6"\n[run]\n'
    assert parse_scenario_text(base).run.spawn == "auto"
    assert parse_scenario_text(base + 'spawn = "fork"\n').run.spawn == "fork"
    with pytest.raises(ScenarioError, match=r"\[run\]\.spawn: 'clone' is not allowed; choose "
                                            "one of auto, fork, exec"):
        parse_scenario_text(base + 'spawn = "clone"\n')
    from rigidswarm.orchestrator.engine import RunConfig
    from rigidswarm.orchestrator.run_phases import prepare

    path = tmp_path / "s.toml"
    path.write_text(base + 'spawn = "fork"\n')
    out = tmp_path / "run"
    with pytest.raises(UserError, match="a fork cannot do"):
        prepare(RunConfig(load_scenario(path), out, wrap=lambda name, argv: argv))
    assert not out.exists()  # refused before the run folder is made


def _group(tmp_path: Path, mode: str, bodies: bool = False) -> tuple[subprocess.Popen, dict]:
    proc = subprocess.Popen([sys.executable, "-c", GROUP, str(tmp_path / "logs"), mode,
                             "bodies" if bodies else "points"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()  # bounded: the agent waits 120 s at most, --help not at all
    if not line:
        proc.kill()
        pytest.fail(f"the group script printed nothing: {proc.communicate(timeout=60)[1][-2000:]}")
    return proc, json.loads(line)


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state == "Z"


def _wait_gone(pids: tuple[int, ...], seconds: float = 30) -> None:
    """Until every pid is gone or ``seconds`` passed: the server notices its client's exit on
    its own (the client's end of its liveness pipe closes), after the client has exited."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not all(_gone(pid) for pid in pids):
        time.sleep(0.1)


def test_a_forked_agent_is_its_own_process_with_its_log_and_env_and_stops_on_sigterm(
        tmp_path: Path) -> None:
    proc, info = _group(tmp_path, "stop")
    out, err = proc.communicate(timeout=90)
    assert proc.returncode == 0, err[-2000:]
    assert info["help"] == 0
    assert "usage: python -m rigidswarm.agent" in (tmp_path / "logs" / "agent-help.log").read_text()
    assert info["ppid"] != info["me"]  # forked by the server, not by the group's process
    assert info["pgid"] == info["pid"]  # its own session, like start_new_session
    assert json.loads(out.splitlines()[-2]) == {"stopped": 0}  # SIGTERM while waiting: exit 0
    assert "[agent 0]" in (tmp_path / "logs" / "agent-0.log").read_text()
    assert info["server_numpy"] is False  # a point agent's server has no numpy
    # ps and pgrep -f see the agent's own command line, not the server's
    assert info["argv"][:4] == [sys.executable, "-m", "rigidswarm.agent", "--swarm"]
    assert "forkserver" not in " ".join(info["argv"])
    # the closed group stopped its server and the resource tracker: no child of it is left
    assert json.loads(out.splitlines()[-1]) == {"children_after_close": []}
    _wait_gone((info["pid"], info["ppid"]))
    assert _gone(info["pid"]) and _gone(info["ppid"])


def test_a_server_for_body_agents_imported_numpy_before_it_forks(tmp_path: Path) -> None:
    proc, info = _group(tmp_path, "stop", bodies=True)
    out, err = proc.communicate(timeout=90)
    assert proc.returncode == 0, err[-2000:]
    assert info["server_numpy"] is True
    assert json.loads(out.splitlines()[-2]) == {"stopped": 0}
    _wait_gone((info["pid"], info["ppid"]))


def test_forked_agents_and_their_server_die_with_a_sigkilled_orchestrator(tmp_path: Path) -> None:
    """The server leaves when its client does; the agent then by its parent-death signal,
    armed only when the group's environment (RIGIDSWARM_PARENT_PID) reached it."""
    proc, info = _group(tmp_path, "hold")
    try:
        assert not _gone(info["pid"]) and not _gone(info["ppid"])
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
        _wait_gone((info["pid"], info["ppid"]))
        assert _gone(info["ppid"]), "the fork server outlived the orchestrator"
        assert _gone(info["pid"]), "a forked agent outlived the orchestrator"
    finally:
        for pid in (info["pid"], info["ppid"]):
            if not _gone(pid):
                os.kill(pid, signal.SIGKILL)
        proc.kill()
        proc.communicate(timeout=30)


SCENARIO = """
name = "forked-8"
[formation]
shape = "random:8:2:seed=2"
leaders = [0, 1, 2]
[run]
mode = "async"
rate = 20
dt = 1.0
gain = 1.5
duration = 360
spawn = "fork"
[[faults]]
t = 80
kill = 5
[[faults]]
t = 110
restart = 5
[[faults]]
t = 20
loss = {p = 0.1}
"""


def test_a_run_of_forked_agents_loses_and_restarts_one_converges_and_reports_its_start(
        tmp_path: Path) -> None:
    path = tmp_path / "forked.toml"
    path.write_text(SCENARIO)
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(path),
                           "--out", str(out), "--no-progress"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    summary = json.loads((out / "summary.json").read_text())
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert summary["converged"] is True
    assert summary["exits"]["agent-5"] == [-signal.SIGKILL, 0]  # the fault, then the restart
    assert all(summary["exits"][f"agent-{i}"] == 0 for i in range(8) if i != 5)
    assert [e["kind"] for e in summary["events"]].count("join") >= 1
    start = summary["startup"]
    assert start["spawn"] == "fork"
    assert 0 < start["first_agent_flying_s"] <= start["all_agents_flying_s"]
    assert start["agents_spawned_s"] > 0
    reports = [AgentReport.load(out / "agents" / f"agent-{i}.json") for i in range(8)]
    assert start["ticks"] == sum(r.ticks for r in reports) > 0
    assert 0 <= start["late_ticks"] <= start["ticks"]
    assert start["load_1min_peak"] >= max(start["load_1min_at_start"], 0)
    assert start["cpu_count"] == os.cpu_count()
    # each agent's log is its own; the restarted one's has both incarnations, one SIGKILLed
    log = (out / "logs" / "agent-5.log").read_text()
    assert log.count("first frame on epoch") == 2 and log.count("stopped (") == 1
