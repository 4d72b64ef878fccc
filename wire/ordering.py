"""Receiver-side plausibility of what a sender says about its own progress: frame order,
steps and epochs. Pure rules, shared by the agents, the designer and the orchestrator.

Without them one well-formed forged frame could poison a receiver for ever (a frame with
``k = 10⁶`` made every later real frame "older"; a weights epoch of 10⁹ made every real epoch
"older"). Each rule here either bounds the damage of one frame to that frame, or lets the real
sender win back within a bounded time:

- `SenderOrder` (async frames): a frame is newer than the last accepted one when its
  publication counter ``seq`` is larger; it is a late duplicate (dropped) when it is at most
  `REORDER_WINDOW` behind; a forward jump larger than what the sender could have published
  since the last accepted frame (``JUMP_SLACK + 2 · rate · Δt``) *and* since the first frame
  of its incarnation was heard is implausible (dropped): after a TCP stall the frames queued
  during it arrive at once, then the next ones, with the gap the router dropped meanwhile, which
  is a large jump a few ms after the queued ones but not since the first; a frame further back than
  the window is taken as a sample but does not move the counter back (forged frames may have
  pushed it ahead: the real sender must still be heard; a replayed old frame must not make the
  real next one look like a jump). A frame of another incarnation (``inc``, drawn at every
  process start) is a restarted sender and is accepted at once.
- `sync_step_plausible`: in lockstep a neighbour is never more than one step from us.
- `epoch_plausible`: a newer epoch is at most `MAX_EPOCH_JUMP` ahead of the current one.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

REORDER_WINDOW = 16  # frames a sender's counter may go back by (reordering, duplicates)
JUMP_SLACK = 16  # frames a sender may be ahead of its rate (bursts after a stall)
MAX_EPOCH_JUMP = 1000  # epochs a newer weights epoch may be ahead of the current one
MAX_COUNTER = 2**63 - 1  # seq, step, epoch and inc all fit an int64


def new_incarnation() -> int:
    """A random non-zero 63-bit id for this process start (carried as ``inc`` in frames)."""
    return int.from_bytes(os.urandom(8), "big") >> 1 or 1


@dataclass
class SenderOrder:
    """The order of one sender's frames as a receiver sees them (see the module docstring).

    ``rate``: the sender's publication rate in Hz (bounds forward jumps of ``seq``).
    """

    rate: float
    inc: int | None = None
    last_seq: int = -1
    last_rx: float = -math.inf
    restarts: int = 0  # incarnation changes seen
    first_seq: int = -1  # the first frame heard of this incarnation, and when
    first_rx: float = -math.inf

    def accept(self, inc: int, seq: int, now: float) -> str:
        """"" when the frame is newer (and becomes the last accepted), else the drop reason
        (``reordered`` or ``implausible``)."""
        if self.inc != inc:
            self.restarts += self.inc is not None
            self.inc, self.last_seq, self.last_rx = inc, seq, now
            self.first_seq, self.first_rx = seq, now
            return ""
        d = seq - self.last_seq
        if d > 0:
            if (d > self._could_publish(now - self.last_rx)
                    and seq - self.first_seq > self._could_publish(now - self.first_rx)):
                return "implausible"
        elif d >= -REORDER_WINDOW:
            return "reordered"
        else:  # far behind: a sample, but the counter stays where it is
            self.last_rx = now
            return ""
        self.last_seq, self.last_rx = seq, now
        return ""

    def _could_publish(self, elapsed: float) -> float:
        """The most frames the sender can have published in ``elapsed`` seconds (2× its rate,
        plus a burst of `JUMP_SLACK`)."""
        return JUMP_SLACK + 2.0 * self.rate * max(0.0, elapsed)


def sync_step_plausible(step: int, own: int) -> bool:
    """Lockstep: a neighbour's frame is for our step, the one before or the one after."""
    return abs(step - own) <= 1


def epoch_plausible(epoch: int, current: int | None) -> bool:
    """A weights epoch worth switching to: newer, and at most `MAX_EPOCH_JUMP` ahead."""
    return current is None or current < epoch <= current + MAX_EPOCH_JUMP
