"""The agent's two control loops and their timing.

- ``sync`` (lockstep, `run_sync`): z_i(k+1) is computed from the neighbours' step-k states, so
  a swarm of agents reproduces `model.simulator.simulate_discrete` step for step. Agent i waits
  for the step-k state of every neighbour; while waiting it re-sends its own current frame
  every ``resend`` seconds (a neighbour may have missed it), and each frame also carries the
  state at step − 1, since a neighbour can be one step ahead (never more: it waits for i). A
  neighbour that has not delivered within ``sync_timeout`` is treated as a lost link for that
  step (left out of the sum, counted as ``sync_timeout``): never a deadlock. After the last
  step an agent lingers until its neighbours have reached the last step too (bounded), so they
  can finish.
- ``async`` (free-running at ``rate`` Hz, `run_async`; ticks on the wall clock's grid of
  periods, in this agent's phase slot of the period, `agent.phases`): each tick uses the latest
  state of each neighbour. One older than ``stale_after`` seconds (by receipt time) is counted
  as stale and reported so in health (the designer declares a link dead when both ends do);
  its last value is still used (``hold_stale``, the default): a delayed z_j keeps P an
  equilibrium of the sum, a missing term does not (Ω without ω_ij is no longer a stress). A
  link known to be lost (its frames dropped by a cut or the radio range) is not held: that
  value will not come. With ``hold_stale = False`` (``--drop-stale``) every stale neighbour is
  dropped. With ``--event-threshold`` a tick sends its frame only on an event or a heartbeat
  (`agent.outbox.EventTrigger`): a quiet neighbour's last value stays in the sum (a point's
  extrapolated by the velocity its frame carries), and it is not stale while its heartbeats
  (more than two per ``stale_after``) arrive.

Both start with a barrier: before the first step the agent waits (bounded by ``start_wait``)
until it has heard from every neighbour (sync: their step-0 state), publishing meanwhile, so
agents that start early do not count late starters as lost links.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING

from rigidswarm.agent.drops import DropCounts
from rigidswarm.agent.links import Neighbour
from rigidswarm.agent.phases import auto_slots, phase_slots, tick_offset
from rigidswarm.model.control import State, first_order_hold
from rigidswarm.wire.messages import Weights

if TYPE_CHECKING:
    import threading

    from rigidswarm.agent.agent import Agent

POLL_S = 0.0005  # sync mode: sleep between polls while waiting for neighbours
STOP_POLL_S = 0.1  # async mode: a signal ends the loop within this long


def sync_values(neighbours: Mapping[int, Neighbour], k: int) -> dict[int, State]:
    """The neighbours' step-k states that arrived (counted as ``used``)."""
    values = {}
    for j, nb in neighbours.items():
        if k in nb.states:
            values[j] = nb.states[k]
            nb.used += 1
    return values


def async_values(neighbours: Mapping[int, Neighbour], now: float, stale_after: float,
                 hold_stale: bool, drops: DropCounts) -> dict[int, State]:
    """The neighbours' latest states for a tick at ``now``: a stale one (not heard for
    ``stale_after`` s, or never) is counted as ``missed`` and ``stale``, and still used when
    ``hold_stale`` unless its link is known lost (see the module docstring). A value that came
    with a velocity v (a point's event frame) is held first-order: z_j + v·τ, τ its age since
    receipt, at most ``stale_after``."""
    values = {}
    for j, nb in neighbours.items():
        z_j = nb.latest
        if z_j is None or now - nb.latest_rx > stale_after:
            nb.missed += 1
            drops["stale"] += 1
            if not (hold_stale and z_j is not None and not nb.known_lost):
                continue
        if nb.latest_rate is not None and z_j is not None:  # first-order hold, up to stale
            held = first_order_hold(z_j, nb.latest_rate, min(now - nb.latest_rx, stale_after))
            z_j = held if all(map(math.isfinite, held)) else z_j  # a forged vel overflows
        values[j] = z_j
        nb.used += 1
    return values


def next_grid_tick(tick: float, period: float, now: float) -> tuple[float, bool]:
    """The tick after ``tick`` on its grid of ``period``, and whether this tick was late (it
    ran into the next one, then the grid skips the ticks already past, keeping one to catch up).

    >>> next_grid_tick(1.0, 0.5, 1.2), next_grid_tick(1.0, 0.5, 2.7)
    ((1.5, False), (2.5, True))
    """
    tick += period
    if now <= tick:
        return tick, False
    return tick + period * max(0, math.floor((now - tick) / period)), True


def phase_of(w: Weights, i: int, slots: int | None) -> tuple[int, int]:
    """(slot, slots) of agent i's grid ticks in design ``w`` (`agent.phases`; None: auto)."""
    count = slots or auto_slots(w.n)
    return phase_slots(w.n, ((a, b) for a, b, _ in w.edges), count)[i], count


def sleep_until(deadline: float, stop: threading.Event) -> None:
    """Sleep until ``deadline`` (monotonic) or ``stop``. ``time.sleep`` is one system call where
    ``Event.wait`` runs two locks and a condition in Python every tick; a signal sets ``stop``
    without cutting a sleep short, so the sleep comes in slices of at most `STOP_POLL_S`."""
    while not stop.is_set() and (left := deadline - time.monotonic()) > 0:
        time.sleep(min(left, STOP_POLL_S))


def wait_for_step(agent: Agent, k: int, next_step: float, last_send: float) -> list[int]:
    """Sync: poll until every neighbour's step-k state is in and the rate allows the step, or
    the wait is over (``start_wait`` at step 0, the start barrier, else ``sync_timeout``);
    re-send the own frame every ``resend`` s meanwhile. The neighbours still missing."""
    cfg = agent.cfg
    wait = cfg.start_wait if agent.ticks == 0 else cfg.sync_timeout
    deadline = time.monotonic() + max(wait, cfg.sync_timeout)
    while True:
        agent.poll_control()
        agent.poll_positions()
        missing = [j for j, nb in agent.links.neighbours.items() if k not in nb.states]
        now = time.monotonic()
        if (not missing and now >= next_step) or now >= deadline or agent.stop.is_set():
            return missing
        if now - last_send >= cfg.resend:
            agent.publish()
            last_send = now
        agent.tick_health()
        time.sleep(POLL_S)


def run_sync(agent: Agent, t0: float) -> None:
    """Lockstep steps until done (see the module docstring), then `linger`."""
    period = 1.0 / agent.cfg.rate if agent.cfg.rate > 0 else 0.0
    agent.publish()
    next_step = time.monotonic()
    while not agent.done(t0):
        k = agent.step
        missing = wait_for_step(agent, k, next_step, time.monotonic())
        if agent.stop.is_set():
            break
        for j in missing:
            agent.links.neighbours[j].missed += 1
            agent.drops["sync_timeout"] += 1
        values = sync_values(agent.links.neighbours, k)
        agent.ticks += 1
        if period and time.monotonic() > next_step + period:
            agent.late_ticks += 1
        next_step = max(next_step + period, time.monotonic() - period)
        agent.advance(values)
        for nb in agent.links.neighbours.values():
            for s in [s for s in nb.states if s < agent.step - 1]:
                del nb.states[s]
                nb.refs.pop(s, None)
        agent.maybe_switch()
        agent.publish()
    linger(agent)


def linger(agent: Agent) -> None:
    """Sync mode, after the last step: keep answering until every neighbour has reached our
    last step (it may still need our state), bounded by 2 sync timeouts."""
    deadline = time.monotonic() + 2 * agent.cfg.sync_timeout
    last_send = time.monotonic()
    while time.monotonic() < deadline and not agent.stop.is_set():
        agent.poll_control()
        agent.poll_positions()
        if all(nb.latest_step >= agent.step for nb in agent.links.neighbours.values()):
            break
        if time.monotonic() - last_send >= agent.cfg.resend:
            agent.publish()
            last_send = time.monotonic()
        time.sleep(POLL_S)


def start_barrier(agent: Agent, period: float) -> None:
    """Async: hear every neighbour once (bounded by ``start_wait``), publishing meanwhile."""
    barrier = time.monotonic() + agent.cfg.start_wait
    while not agent.stop.is_set() and time.monotonic() < barrier:
        # An epoch published since the query (a re-design taking a restarted agent back in)
        # is switched to before the first frame, so it is not sent on the superseded one.
        agent.poll_control()
        agent.maybe_switch()
        agent.publish()
        agent.poll_positions()
        if all(nb.latest is not None for nb in agent.links.neighbours.values()):
            break
        agent.stop.wait(period)


def run_async(agent: Agent) -> None:
    """Free-running ticks at ``rate`` until done (see the module docstring)."""
    cfg = agent.cfg
    period = 1.0 / cfg.rate
    start_barrier(agent, period)
    if agent.weights.t_start is None:
        agent.t_start_wall = time.time()
    # Ticks fall on the wall clock's grid of periods, in this agent's phase slot: agents of
    # a slot (graph neighbourhoods) publish together and the router hands each its
    # neighbours' frames in one batch, one wake-up instead of one per neighbour (≈ 20 % of
    # an agent's CPU), while the slots spread a host's burst over the period (agent.phases).
    # --own-phase: tick on this agent's own clock.
    t0 = time.monotonic()
    next_tick = t0
    if cfg.grid_ticks:
        agent.phase = phase_of(agent.weights, cfg.id, cfg.phase_slots)
        next_tick += (tick_offset(*agent.phase, period) - time.time()) % period
    sleep_until(next_tick, agent.stop)
    while not agent.done(t0):
        agent.poll_control()
        agent.poll_positions()
        agent.maybe_switch()
        agent.advance(async_values(agent.links.neighbours, time.monotonic(), cfg.stale_after,
                                   cfg.hold_stale, agent.drops))
        agent.ticks += 1
        agent.publish_tick()
        agent.tick_health()
        next_tick, late = next_grid_tick(next_tick, period, time.monotonic())
        agent.late_ticks += late
        sleep_until(next_tick, agent.stop)
