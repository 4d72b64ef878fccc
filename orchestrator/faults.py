"""The fault schedule of a scenario, applied as the run's simulated time passes.

Link faults become `wire.messages.Fault` messages on ``rs/<swarm>/faults`` (the agents drop
matching samples on receipt, seeded per link); ``kill`` SIGKILLs a process (a crash: its
liveliness token vanishes), ``restart`` spawns it again with the arguments it had.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from rigidswarm.orchestrator.scenario import Fault


def fault_message(f: Fault, seed: int, seq: int, also: tuple[Fault, ...] = ()) -> Any:
    """The wire message for a link fault (cut/restore/loss/burst/delay); ``link`` None = every
    link (the delay's jitter is drawn from the agents' generators seeded by ``seed``).
    The links of ``also`` (cuts or restores like ``f``, at its time) go in the same message."""
    from rigidswarm.wire.messages import Fault as WireFault

    links = () if f.link is None else (f.link, *(g.link for g in also if g.link is not None))
    if f.kind in ("cut", "restore"):
        return WireFault(f.kind, links=links, seed=seed, seq=seq)
    if f.kind == "loss":
        return WireFault("loss", links=links, p=float(f.p or 0.0), seed=seed, seq=seq)
    if f.kind == "burst":
        return WireFault("burst", links=links, p=float(f.p or 0.0), burst=int(f.length or 1),
                         seed=seed, seq=seq)
    if f.kind == "delay":
        return WireFault("delay", links=links, delay_ms=float(f.ms or 0.0),
                         jitter_ms=float(f.jitter_ms or 0.0), seed=seed, seq=seq)
    raise ValueError(f"{f.kind} is not a link fault")


def process_name(target: int | str | None) -> str:
    """The process a kill/restart target names: "designer", "router-S", or agent-<i>."""
    return target if isinstance(target, str) else f"agent-{target}"


@dataclass
class FaultSchedule:
    """Faults due at simulated times; `due(t)` pops those with fault.t ≤ t, in order."""

    faults: list[Fault]

    def due(self, t: float) -> list[Fault]:
        out = []
        while self.faults and self.faults[0].t <= t + 1e-9:
            out.append(self.faults.pop(0))
        return out


@dataclass
class FaultInjector:
    """Applies faults: ``publish(bytes)`` puts on the faults key, ``kill(name)`` and
    ``restart(name)`` act on processes; ``note(kind, text, level, t)`` records what happened
    at simulated time t. ``design()`` gives the epoch in force and its links (None before the
    first): a fault on a link outside it is noted as such, since it changes nothing the swarm
    flies (a cut still keeps the link out of later designs)."""

    publish: Callable[[bytes], None]
    kill: Callable[[str], Any]
    restart: Callable[[str], Any]
    note: Callable[[str, str, str, float], None]
    on_link_fault: Callable[[str, tuple[tuple[int, int], ...]], None]
    design: Callable[[], tuple[int, set[tuple[int, int]]] | None] = lambda: None
    seed: int = 0
    seq: int = 0
    sent: list[bytes] = field(default_factory=list)

    def replay(self) -> None:
        """Publish every link fault sent so far again, in order: a (re)started agent did not
        hear them."""
        for payload in self.sent:
            self.publish(payload)

    def apply_all(self, faults: list[Fault], t: float) -> None:
        """Apply faults due together. The cuts (or restores) of one instant go in one message:
        the designer then re-designs once, around all of them; one by one it could publish an
        epoch around the first that still needs the next."""
        def batch(f: Fault) -> object:  # consecutive faults with one key share a message
            return (f.kind, f.t) if f.kind in ("cut", "restore") and f.link is not None else id(f)

        for _, group in itertools.groupby(faults, key=batch):
            first, *also = group
            self.apply(first, t, tuple(also))

    def apply(self, f: Fault, t: float, also: tuple[Fault, ...] = ()) -> None:
        """Apply ``f`` (and the cuts or restores ``also`` in its message, see `apply_all`)."""
        if f.kind in ("kill", "restart"):
            name = process_name(f.target)
            result = (self.kill if f.kind == "kill" else self.restart)(name)
            idle = " (not running: nothing to do)" if f.kind == "kill" else \
                " (running, or not started here: nothing to do)"
            self.note("fault", f"t = {f.t:g}: {f.describe()}" + ("" if result is not False else idle),
                      "WARN", t)
            return
        self.seq += 1
        msg = fault_message(f, self.seed, self.seq, also)
        self.sent.append(msg.encode())
        self.publish(self.sent[-1])
        self.on_link_fault(msg.action, msg.links)
        for g in (f, *also):
            self.note("fault", f"t = {g.t:g}: {g.describe()}{self._outside(g)}", "WARN", t)

    def _outside(self, f: Fault) -> str:
        """What a link fault's note adds when its link is not in the design in force."""
        design = self.design()
        if f.link is None or f.kind == "restore" or design is None:
            return ""
        epoch, links = design
        if f.link in links:  # both i < j
            return ""
        later = "; later designs leave it out" if f.kind == "cut" else ""
        return f" (not a link of epoch {epoch}: no weight on it{later})"
