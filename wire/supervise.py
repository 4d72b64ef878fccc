"""Process supervision shared by every rigidswarm process: no orphans, honest figures.

- `die_with_parent`: a process started by the orchestrator (which sets `ENV_PARENT_PID` in its
  children's environment) asks the kernel for SIGKILL when its parent dies
  (``prctl(PR_SET_PDEATHSIG)``, Linux), so it ends at once with the orchestrator, SIGKILL
  included, even in the middle of a long solve, and writes nothing more into the run folder
  (an orchestrator that ends normally stops its children first). The process calls it itself
  at start: ``subprocess``'s ``preexec_fn`` would run Python between fork and exec of a
  multi-threaded (Zenoh) parent.
- `LivelinessWatchdog`: the same for processes the orchestrator did not fork (docker compose):
  once the orchestrator's liveliness token (``alive/orchestrator``) has been seen, its
  disappearance for longer than ``grace`` seconds stops the process.
- `peak_rss_mib`: the process's own peak RSS (``VmHWM``); ``ru_maxrss`` survives exec and would
  report the parent's peak for a child spawned by a large parent.
"""

from __future__ import annotations

import ctypes
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

ENV_PARENT_PID = "RIGIDSWARM_PARENT_PID"
PR_SET_PDEATHSIG = 1
ORCHESTRATOR = "orchestrator"  # the liveliness role of the orchestrator


def die_with_parent(sig: int = signal.SIGKILL) -> bool:
    """When `ENV_PARENT_PID` is set: get ``sig`` when the parent dies; if it is already gone
    (we were re-parented before the call), send ``sig`` to ourselves now. True when armed."""
    expected = os.environ.get(ENV_PARENT_PID, "")
    if not expected.isdigit():
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        armed = libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):  # not Linux
        armed = False
    if os.getppid() == 1 and int(expected) != 1:
        os.kill(os.getpid(), sig)
    return armed


def peak_rss_mib() -> float | None:
    """This process's peak resident set size in MiB (``VmHWM`` of /proc/self/status)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return None


class LivelinessWatchdog:
    """Set ``stop`` when the token ``key`` was seen and then stays gone for ``grace`` s.

    ``poll()`` drains the liveliness subscription (call it from the process's loop); it returns
    True once the watchdog fired.
    """

    def __init__(self, session: Any, key: str, stop: threading.Event, grace: float = 1.0) -> None:
        import zenoh

        self.key, self.stop, self.grace = key, stop, grace
        self.seen = False
        self.gone_at: float | None = None
        self.fired = False
        self._delete = zenoh.SampleKind.DELETE
        self._sub = session.liveliness().declare_subscriber(
            key, zenoh.handlers.FifoChannel(64), history=True)

    def poll(self) -> bool:
        while (s := self._sub.try_recv()) is not None:
            if s.kind == self._delete:
                if self.seen:
                    self.gone_at = time.monotonic()
            else:
                self.seen, self.gone_at = True, None
        if self.gone_at is not None and time.monotonic() - self.gone_at >= self.grace:
            self.fired = True
            self.stop.set()
        return self.fired

    def undeclare(self) -> None:
        self._sub.undeclare()
