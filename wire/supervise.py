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
  disappearance for longer than ``grace`` seconds stops the process; a router restart (every
  token gone at once, the session disconnected) does not.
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
PR_SET_TIMERSLACK = 29
ORCHESTRATOR = "orchestrator"  # the liveliness role of the orchestrator


def _prctl(option: int, value: int) -> int | None:
    """``prctl(option, value)``'s result; None where there is no prctl (not Linux)."""
    try:
        return int(ctypes.CDLL(None, use_errno=True).prctl(option, value, 0, 0, 0))
    except (OSError, AttributeError):
        return None


def die_with_parent(sig: int = signal.SIGKILL) -> bool:
    """When `ENV_PARENT_PID` is set: get ``sig`` when the parent dies; if it is already gone
    (we were re-parented before the call), send ``sig`` to ourselves now. True when armed."""
    expected = os.environ.get(ENV_PARENT_PID, "")
    if not expected.isdigit():
        return False
    armed = _prctl(PR_SET_PDEATHSIG, int(sig)) == 0
    if os.getppid() == 1 and int(expected) != 1:
        os.kill(os.getpid(), sig)
    return armed


def set_timer_slack(seconds: float) -> bool:
    """Let the kernel fire this thread's timers up to ``seconds`` late (``PR_SET_TIMERSLACK``,
    Linux; 50 µs by default), so the wake-ups of processes due within that window come in one
    timer interrupt. Threads started afterwards inherit it. True when set."""
    return _prctl(PR_SET_TIMERSLACK, max(1, round(seconds * 1e9))) == 0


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
    """Set ``stop`` when the token ``key`` was seen and then stays gone for ``grace`` s while this
    session is connected, or when the session has reached no router or peer for ``outage`` s.

    A router restart takes every token away at once, the orchestrator's included, and clients
    reconnect one by one (Zenoh's retry backoff), so absence only counts while connected, and
    after a reconnect the orchestrator gets ``reconnect_grace`` s to come back.

    ``poll()`` drains the liveliness subscription (call it from the process's loop); it returns
    True once the watchdog fired, with the reason in ``why``.
    """

    def __init__(self, session: Any, key: str, stop: threading.Event, grace: float = 1.0,
                 reconnect_grace: float = 10.0, outage: float = 30.0) -> None:
        import zenoh

        self.key, self.stop, self.session = key, stop, session
        self.grace, self.reconnect_grace, self.outage = grace, reconnect_grace, outage
        self.seen = self.present = False
        self.deadline: float | None = None  # fire at this time unless the token comes back
        self.outage_since: float | None = None
        self.why = ""
        self._delete = zenoh.SampleKind.DELETE
        self._sub = session.liveliness().declare_subscriber(
            key, zenoh.handlers.FifoChannel(64), history=True)

    def connected(self) -> bool:
        """Does this session reach a router or a peer (where the token would come from)?"""
        info = self.session.info
        return any(True for _ in info.routers_zid()) or any(True for _ in info.peers_zid())

    def poll(self) -> bool:
        now = time.monotonic()
        while (s := self._sub.try_recv()) is not None:
            self.present = s.kind != self._delete
            self.seen |= self.present
            self.deadline = None if self.present else now + self.grace
        if self.fired or not self.seen or self.present:
            return self.fired
        if not self.connected():  # the absence says nothing about the orchestrator
            self.outage_since = self.outage_since or now
            self.deadline = None
            if now - self.outage_since >= self.outage:
                self._fire(f"no router reached for {self.outage:.0f} s")
        else:
            if self.outage_since is not None:  # reconnected: the others reconnect too
                self.outage_since, self.deadline = None, now + self.reconnect_grace
            elif self.deadline is None:
                self.deadline = now + self.grace
            if now >= self.deadline:
                self._fire("orchestrator gone")
        return self.fired

    @property
    def fired(self) -> bool:
        return bool(self.why)

    def _fire(self, why: str) -> None:
        self.why = why
        self.stop.set()

    def undeclare(self) -> None:
        self._sub.undeclare()
