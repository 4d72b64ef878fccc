"""Tick phases of a swarm's agents: which slot of the period each agent publishes in.

Async agents tick on the wall clock's grid of periods, so agents on one host publish together
and the router hands each agent its neighbours' frames in one batch (one wake-up, not one per
neighbour). With hundreds of agents on a few cores, though, everyone waking at the same instant
is a burst that takes most of the period to clear, and every frame sent in it waits for the end
of the burst (docs/scale.md: at N = 200 a frame's median latency was half the burst, ~24 ms).

The period is therefore cut into S slots. Agent i ticks at the grid instant plus
slot(i) · period / S, and the slots hold graph neighbourhoods: the agents are listed in
breadth-first order of the design's graph (from a least-connected agent, neighbours in
ascending id), and that list is cut into S consecutive runs of ⌈N/S⌉ or ⌊N/S⌋ agents. Most of an
agent's neighbours then publish in its own slot, and their frames still reach it in one batch.
Every agent computes the same slots from the same weights (pure functions, no messages).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

# "auto": one slot per this many agents, at most MAX_SLOTS. At N = 200 on 2 cores, 16 slots of
# ~12 agents gave a third of the one-slot p99 latency and no more CPU (docs/scale.md).
AGENTS_PER_SLOT = 12
MAX_SLOTS = 16


def auto_slots(n: int) -> int:
    """S for ``--phase-slots auto``: round(N / `AGENTS_PER_SLOT`), between 1 and `MAX_SLOTS`.

    >>> auto_slots(6), auto_slots(50), auto_slots(200), auto_slots(5000)
    (1, 4, 16, 16)
    """
    return max(1, min(MAX_SLOTS, round(n / AGENTS_PER_SLOT)))


def breadth_first_order(n: int, edges: Iterable[tuple[int, int]]) -> list[int]:
    """Agents 0…N−1 in breadth-first order of the graph ``edges``: each component from its
    least-connected agent (lowest id among ties), neighbours visited in ascending id.

    >>> breadth_first_order(5, [(0, 4), (4, 2), (2, 1)])
    [3, 0, 4, 2, 1]
    """
    adjacent: list[set[int]] = [set() for _ in range(n)]
    for i, j in edges:
        if i != j:
            adjacent[i].add(j)
            adjacent[j].add(i)
    order: list[int] = []
    seen = [False] * n
    for root in sorted(range(n), key=lambda i: (len(adjacent[i]), i)):
        if seen[root]:
            continue
        seen[root] = True
        queue = deque([root])
        while queue:
            i = queue.popleft()
            order.append(i)
            for j in sorted(adjacent[i]):
                if not seen[j]:
                    seen[j] = True
                    queue.append(j)
    return order


def phase_slots(n: int, edges: Iterable[tuple[int, int]], slots: int) -> tuple[int, ...]:
    """slot(i) for every agent: `breadth_first_order` cut into ``slots`` consecutive runs of
    equal size (±1), so slot k holds positions ⌊k N / S⌋ … ⌊(k+1) N / S⌋ − 1 of the order.

    >>> phase_slots(6, [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5)], 2)
    (0, 0, 0, 1, 1, 1)
    """
    if slots < 1:
        raise ValueError(f"{slots} phase slots: use at least 1")
    slot = [0] * n
    for position, i in enumerate(breadth_first_order(n, edges)):
        slot[i] = position * slots // n
    return tuple(slot)


def tick_offset(slot: int, slots: int, period: float) -> float:
    """Where in the period (s after the grid instant) an agent of ``slot`` ticks.

    >>> tick_offset(1, 4, 0.05)
    0.0125
    """
    return period * slot / slots
