"""`orchestrator.launch.ProcessGroup` and `wire.session.close_quietly`: a child that cannot start
leaves no open log behind, a stuck one says where it hangs, a hanging close is given up on."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest

from rigidswarm.orchestrator.launch import ProcessGroup


def _open_files() -> set[str]:
    out = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            out.add(os.readlink(f"/proc/self/fd/{fd}"))
        except OSError:
            continue
    return out


def test_a_program_that_does_not_exist_leaves_its_log_closed(tmp_path: Path) -> None:
    with ProcessGroup(tmp_path / "logs") as group:
        with pytest.raises(FileNotFoundError) as failed:
            group.spawn("ghost", [str(tmp_path / "no-such-program")])
        log = str(tmp_path / "logs" / "ghost.log")
        # closed by spawn itself, not by the garbage collector: the traceback (kept here, as by
        # any caller that logs or re-raises it) still holds spawn's frame
        assert failed.tb is not None and log not in _open_files()
        assert "ghost" not in group.children


STUCK = """
import faulthandler, signal, sys, time
faulthandler.enable()
signal.signal(signal.SIGTERM, signal.SIG_IGN)  # deaf to the polite stop


def waiting_for_a_network_that_never_answers():
    print("stuck", flush=True)
    while True:
        time.sleep(0.05)


waiting_for_a_network_that_never_answers()
"""


def test_a_child_stuck_past_the_grace_writes_where_it_hangs_before_it_is_killed(
        tmp_path: Path) -> None:
    """SIGTERM ignored: after the grace the group sends SIGABRT (faulthandler writes the
    stacks to the child's log), then SIGKILL; the child is reaped either way."""
    import sys
    import time

    with ProcessGroup(tmp_path / "logs", grace=0.5) as group:
        child = group.spawn("stuck", [sys.executable, "-c", STUCK])
        log = tmp_path / "logs" / "stuck.log"
        deadline = time.monotonic() + 30
        while "stuck" not in log.read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
    assert child.proc.returncode is not None and child.proc.returncode < 0
    text = log.read_text()
    assert "Fatal Python error: Aborted" in text, text
    assert "waiting_for_a_network_that_never_answers" in text, text


class _DeafSession:
    """A session whose close never returns (what an agent's did under 30 % netns loss)."""

    def __init__(self) -> None:
        self.release = threading.Event()

    def close(self) -> None:
        self.release.wait(60)


def test_a_session_close_that_hangs_is_given_up_on_and_logged(
        capsys: pytest.CaptureFixture[str]) -> None:
    import zenoh

    from rigidswarm.wire.session import close_quietly

    real = zenoh.open(zenoh.Config.from_json5(
        '{mode: "peer", scouting: {multicast: {enabled: false}}, listen: {endpoints: []}}'))
    assert close_quietly(real, "agent 1", wait_s=5.0)
    deaf = _DeafSession()
    try:
        assert not close_quietly(deaf, "agent 2", wait_s=0.2)  # type: ignore[arg-type]
    finally:
        deaf.release.set()
    err = capsys.readouterr().err
    assert "[agent 2] closing the zenoh session: not done after 0.2 s; going on" in err
    assert "agent 1" not in err
