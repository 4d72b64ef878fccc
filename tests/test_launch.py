"""`orchestrator.launch.ProcessGroup`: a child that cannot start leaves no open log behind."""

from __future__ import annotations

import os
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
