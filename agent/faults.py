"""Link-fault filter: which received samples an agent drops (pure; no network).

Faults (`wire.messages.Fault`) are applied by the *receiver* on receipt, to both directions of a
link (i, j): agent i drops samples from j and agent j drops samples from i. Per link direction
j → i the filter holds

- ``cut``: drop everything;
- ``loss p``: drop each sample independently with probability p (Bernoulli);
- ``burst p, L``: when not inside a burst, each sample starts a burst with probability p; a burst
  drops that sample and the next L − 1 (so a fraction ≈ pL/(1 + p(L − 1)) is lost, in runs of L);
- ``delay D, J`` (ms): a sample received at (monotonic) time a is held and used from its release
  time r = max(a + max(0, D + J·(2u − 1)), r_prev), u uniform in [0, 1): D ± J uniform, and
  never before the sample received before it on the link (r_prev), so a delayed link is a FIFO
  that keeps its order, as one real path does (`LinkFault.release_time`; the receiver holds
  the samples, `agent.links`). Nothing else about a held sample changes; its receipt delay, in
  the agent's report, includes the hold. tc netem would do this in the kernel; it is not there.

Each link direction draws from its own generators (`random.Random`: no numpy in an agent
process) seeded by (seed, min(i, j), max(i, j), receiver): one uniform draw per received
sample for loss and bursts, and from a second one, seeded by the same tuple and ``delay``, one
per held sample for the jitter; so a fault schedule replays identically, adding a delay does
not change which samples a loss drops, and two links never share a random stream.
``restore`` clears the faults of the given links (samples already held are still released in
order), ``clear`` (or ``restore`` without links) clears every fault. A fault without links
applies to every link of the receiver, including neighbours gained in later epochs.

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
    delay_s: float = 0.0
    jitter_s: float = 0.0
    jitter_rng: random.Random | None = None
    last_release: float = -math.inf

    @property
    def delayed(self) -> bool:
        return self.delay_s > 0 or self.jitter_s > 0

    def release_time(self, received: float) -> float:
        """When a sample received at ``received`` (monotonic s) may be used:
        max(received + max(0, D + J·(2u − 1)), the previous sample's release time)."""
        u = self.jitter_rng.random() if self.jitter_rng is not None and self.jitter_s > 0 else 0.5
        hold = max(0.0, self.delay_s + self.jitter_s * (2.0 * u - 1.0))
        self.last_release = max(received + hold, self.last_release)
        return self.last_release

    @property
    def drops_any(self) -> bool:
        """A cut, loss or burst is on the link (a delay alone drops nothing)."""
        return self.cut or self.burst_left > 0 or self.loss > 0 or self.burst_p > 0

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
    # the last fault without links of each action (applies to every sender, in this order)
    everywhere: dict[str, Fault] = field(default_factory=dict)
    comm_range: float | None = None
    judged: dict[int, int] = field(default_factory=dict)  # sender → samples under a drop fault

    @property
    def active(self) -> bool:
        """Whether any sample can be dropped or held at all (a link fault, a fault on every
        link, or a radio range): while not, a receiver can skip `drops`, `out_of_range` and
        `release_time` per sample."""
        return bool(self.links) or bool(self.everywhere) or self.comm_range is not None

    def out_of_range(self, own: Sequence[float] | None, sender_position: Sequence[float]) -> bool:
        """True when ‖z_sender − z_own‖ > comm_range: the radio cannot hear it (the agent counts
        the drop, under ``out_of_range`` or the frame's sequence fault)."""
        if self.comm_range is None or own is None:
            return False
        return math.dist(sender_position, own) > self.comm_range

    def _fresh(self, sender: int, fault: Fault) -> LinkFault:
        a, b = min(sender, self.receiver), max(sender, self.receiver)
        state = self.links.get(sender, LinkFault())
        if fault.action == "delay":
            state.jitter_rng = random.Random(f"{fault.seed}:{a}:{b}:{self.receiver}:delay")
            state.delay_s, state.jitter_s = fault.delay_ms / 1e3, fault.jitter_ms / 1e3
            return state
        state.rng = random.Random(f"{fault.seed}:{a}:{b}:{self.receiver}")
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
            self.links = {s: self._cleared(s) for s, state in self.links.items()
                          if math.isfinite(state.last_release)}  # held samples keep their order
            self.everywhere.clear()
            return
        senders = [j if i == self.receiver else i for i, j in fault.links
                   if self.receiver in (i, j)]
        if fault.action == "restore":
            for s in senders:
                self.links[s] = self._cleared(s)
            return
        if not fault.links:
            self.everywhere.pop(fault.action, None)  # the newest of an action applies last
            self.everywhere[fault.action] = fault
            for s in list(self.links):
                self.links[s] = self._fresh(s, fault)
            return
        for s in senders:
            self.links[s] = self._fresh(s, fault)

    def _cleared(self, sender: int) -> LinkFault:
        """No fault on the link any more; its drop count and the release time of the samples
        it still holds (which later ones may not overtake) are kept."""
        old = self.links.get(sender, LinkFault())
        return LinkFault(dropped=old.dropped, last_release=old.last_release)

    def _state(self, sender: int) -> LinkFault | None:
        state = self.links.get(sender)
        if state is None and self.everywhere:
            state = self.links[sender] = LinkFault()
            for fault in self.everywhere.values():
                self._fresh(sender, fault)
        return state

    def drops(self, sender: int) -> bool:
        """True when the sample just received from ``sender`` is to be dropped."""
        state = self._state(sender)
        if state is None:
            return False
        if state.drops_any:
            self.judged[sender] = self.judged.get(sender, 0) + 1
        return state.drops()

    def release_time(self, sender: int, received: float) -> float | None:
        """When the sample from ``sender`` received at ``received`` (monotonic s) may be used,
        or None when its link holds nothing (no delay, no sample still held)."""
        state = self._state(sender)
        if state is None or not (state.delayed or state.last_release > received):
            return None
        return state.release_time(received)
