"""Receipt delays of position frames split into latency and clock offset (pure).

A `pos` frame carries its sender's wall clock ``t``; the receiver's delay is
d = t_rx − t = latency + (receiver's clock − sender's clock). On machines whose clocks are not
synchronised (no NTP, a robot that booted without a real-time clock), the offset swamps the
latency: a sender 2 min behind adds 120 000 ms to every delay. Latency is never negative and
its minimum over many frames is close to 0 (sub-millisecond on a LAN, a few ms over Wi-Fi), so
min d estimates the offset. Nothing else in the agent reads ``t``: staleness and order use the
receiver's own monotonic receipt times, so a skewed sender is heard and used like any other.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

CLOCK_SKEW_S = 0.5  # a sender whose smallest delay is beyond ±this runs on another clock


def split_clock_skew(delays: Mapping[int, Iterable[float]], bound: float = CLOCK_SKEW_S,
                     ) -> tuple[list[float], dict[int, float]]:
    """Delays (s) of the senders whose clocks agree with the receiver's to within ``bound``,
    and {sender: how far its clock is ahead of the receiver's, −min d} for the others.

    A sender's delays d_k = ℓ_k − δ with latencies ℓ_k ≥ 0 and δ its clock's lead; min_k d_k
    = min ℓ − δ ≈ −δ. |min d| ≤ ``bound`` keeps the sender's delays as latencies (an offset
    smaller than ``bound`` goes unnoticed and adds to them); otherwise its delays are no
    latencies at all and only −min d is reported.

    >>> split_clock_skew({1: [0.002, 0.004], 2: [-119.998, -119.99]})
    ([0.002, 0.004], {2: 119.998})
    """
    kept: list[float] = []
    skew: dict[int, float] = {}
    for sender, ds in delays.items():
        ds = list(ds)
        if not ds:
            continue
        if abs(least := min(ds)) > bound:
            skew[sender] = -least
        else:
            kept += ds
    return kept, skew
