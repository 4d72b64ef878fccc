"""Restart with backoff: when a supervised process (the designer) that died may start again.

The first restart comes ``first`` seconds after the death; each further death within
``stable`` seconds of a start doubles the wait (up to ``cap``), so a process that cannot start
does not spin; one that ran for ``stable`` seconds starts over from ``first``. Pure: the
run engine asks `due` each turn of its loop and reports `died` / `started`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class Backoff:
    first: float = 0.5
    cap: float = 10.0
    stable: float = 30.0
    wait: float = 0.0  # the wait before the pending restart
    died_at: float | None = None  # a death not yet followed by a restart
    started_at: float = -math.inf
    restarts: int = 0

    def died(self, now: float) -> float:
        """Note a death; returns the wait before the restart."""
        if now - self.started_at >= self.stable or self.wait == 0.0:
            self.wait = self.first
        else:
            self.wait = min(self.cap, 2.0 * self.wait)
        self.died_at = now
        return self.wait

    def due(self, now: float) -> bool:
        return self.died_at is not None and now - self.died_at >= self.wait

    def started(self, now: float) -> None:
        self.died_at = None
        self.started_at = now
        self.restarts += 1
