"""Link-fault filter: which received samples an agent drops (pure; no network).

Faults (`wire.messages.Fault`) are applied by the *receiver* on receipt, to both directions of a
link (i, j): agent i drops samples from j and agent j drops samples from i. Per link direction
j → i the filter holds

- ``cut``: drop everything;
- ``loss p``: drop each sample independently with probability p (Bernoulli);
- ``burst p, L``: when not inside a burst, each sample starts a burst with probability p; a burst
  drops that sample and the next L − 1 (so a fraction ≈ pL/(1 + p(L − 1)) is lost, in runs of L).

Each link direction draws from its own generator (`random.Random`: no numpy in an agent
process) seeded by (seed, min(i, j), max(i, j), receiver), one uniform draw per received
sample, so a fault schedule replays identically and two links never share a random stream.
``restore`` clears the faults of the given links, ``clear`` (or ``restore`` without links)
clears every fault. A fault without links applies to every link of the receiver, including
neighbours gained in later epochs.

Radio range (``comm_range`` R, the scenario's ``[run].comm_range``): a sample whose sender's
position (carried in the frame) is farther than R from the receiver's own current position is
dropped, as a real radio would not have heard it (`FaultFilter.out_of_range`). A formation that
a maneuver stretches thus loses its long links, which the designer then sees die.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass, field

from rigidswarm.wire.messages import Fault


@dataclass
class LinkFault:
    """The fault state of one link direction (sender → this receiver)."""

    cut: bool = False
    loss: float = 0.0
    burst_p: float = 0.0
    burst_len: int = 0
    rng: random.Random | None = None
    burst_left: int = 0
    dropped: int = 0

    def drops(self) -> bool:
        if self.cut:
            self.dropped += 1
            return True
        if self.burst_left > 0:
            self.burst_left -= 1
            self.dropped += 1
            return True
        if self.rng is None:
            return False
        u = self.rng.random()
        if self.burst_len > 0 and u < self.burst_p:
            self.burst_left = self.burst_len - 1
            self.dropped += 1
            return True
        if self.loss > 0 and u < self.loss:
            self.dropped += 1
            return True
        return False


@dataclass
class FaultFilter:
    """The faults on the links of agent ``receiver``; `drops(sender)` decides one sample."""

    receiver: int
    links: dict[int, LinkFault] = field(default_factory=dict)
    everywhere: Fault | None = None  # the last fault without links (applies to every sender)
    comm_range: float | None = None

    @property
    def active(self) -> bool:
        """Whether any sample can be dropped at all (a link fault, a fault on every link, or a
        radio range): while not, a receiver can skip `drops` and `out_of_range` per sample."""
        return bool(self.links) or self.everywhere is not None or self.comm_range is not None

    def out_of_range(self, own: Sequence[float] | None, sender_position: Sequence[float]) -> bool:
        """True when ‖z_sender − z_own‖ > comm_range: the radio cannot hear it (the agent counts
        the drop, under ``out_of_range`` or the frame's sequence fault)."""
        if self.comm_range is None or own is None:
            return False
        return math.dist(sender_position, own) > self.comm_range

    def _fresh(self, sender: int, fault: Fault) -> LinkFault:
        a, b = min(sender, self.receiver), max(sender, self.receiver)
        rng = random.Random(f"{fault.seed}:{a}:{b}:{self.receiver}")
        state = self.links.get(sender, LinkFault())
        state.rng = rng
        if fault.action == "cut":
            state.cut = True
        elif fault.action == "loss":
            state.loss = fault.p
        elif fault.action == "burst":
            state.burst_p, state.burst_len = fault.p, max(1, fault.burst)
        return state

    def apply(self, fault: Fault) -> None:
        """Apply a fault message (ignoring links that do not involve this receiver)."""
        if fault.action == "clear" or (fault.action == "restore" and not fault.links):
            self.links.clear()
            self.everywhere = None
            return
        senders = [j if i == self.receiver else i for i, j in fault.links
                   if self.receiver in (i, j)]
        if fault.action == "restore":
            for s in senders:
                self.links[s] = LinkFault(dropped=self.links.get(s, LinkFault()).dropped)
            return
        if not fault.links:
            self.everywhere = fault
            for s in list(self.links):
                self.links[s] = self._fresh(s, fault)
            return
        for s in senders:
            self.links[s] = self._fresh(s, fault)

    def drops(self, sender: int) -> bool:
        """True when the sample just received from ``sender`` is to be dropped."""
        state = self.links.get(sender)
        if state is None:
            if self.everywhere is None:
                return False
            state = self.links[sender] = self._fresh(sender, self.everywhere)
        return state.drops()
