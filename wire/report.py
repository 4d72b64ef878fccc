"""The agent's exit report (``--report FILE``): what one agent did, as a typed record.

An agent writes it as one JSON object when it stops (`AgentReport.to_dict`); the run engine,
the benchmarks and the tests read it back with `AgentReport.load`, which names the file and
the field when something is wrong with it. The JSON keys are the field names below, except
that the per-link counts travel as one map per count keyed by the neighbour's id as a string
(``received``, ``expected``, ``dropped``, ``used``, ``missed``, ``delayed``, ``faulted``), the
form the file has always had. Positions and the history may hold NaN or ±inf (a diverging run
is reported as it is).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

LINK_COUNTS = ("received", "expected", "dropped", "used", "missed", "delayed",
               "faulted")  # LinkReport's
OPTIONAL_COUNTS = ("delayed", "faulted")  # 0 when a report (of an older agent) has no map of it


class ReportError(ValueError):
    """A report file that is not an agent report; the message names the file and the field."""


@dataclass(frozen=True)
class LinkReport:
    """One link j → i as agent i saw it over its run (frames, steps).

    ``received``: frames from j kept (valid, not dropped by a fault or the radio range, in
    order); ``expected``: frames j published on the link (the span of its ``seq``, summed over
    its incarnations), so ``expected − received − dropped`` is what the network lost;
    ``dropped``: frames from j dropped by this agent for any reason; ``used``: steps/ticks in
    which z_j entered the sum; ``missed``: steps/ticks in which it was missing (sync timeout or
    stale); ``delayed``: frames of ``received`` that a delay fault held before use;
    ``faulted``: frames from j that arrived while a cut, loss or burst fault was on the link
    (those the fault judged: a loss p drops about p of them).
    """

    received: int
    expected: int
    dropped: int
    used: int
    missed: int
    delayed: int = 0
    faulted: int = 0


@dataclass(frozen=True)
class LatencyReport:
    """Receipt delay of neighbours' frames, in milliseconds (receipt time − the frame's ``t``),
    over the senders whose clocks agree with this agent's (`agent.clocks`): ``n`` samples, the
    median ``p50`` and the 99th percentile ``p99`` (None without samples)."""

    n: int
    p50: float | None
    p99: float | None


@dataclass(frozen=True)
class SafetyReport:
    """The safety filter in one agent (`agent.guard`): ``min_distance`` d_s and the
    ``sensing_radius``; ``filtered``: commands it filtered (follower ticks); ``changed``: of
    them, those a sensed agent changed (a barrier row active, an escape, or infeasible: not a
    limit alone); ``closest``: the nearest sensed agent over the run (None: none sensed);
    ``sensed_frames``: the frames received on its spatial cells (`agent.sensing`); ``held``:
    commands held still before its sensing could see (`agent.sensing.Sensing.sees`)."""

    min_distance: float
    sensing_radius: float | None
    filtered: int
    changed: int
    closest: float | None
    sensed_frames: int
    held: int = 0


@dataclass(frozen=True)
class RobotReport:
    """An agent flying a body it does not simulate (``--pose-from``, `agent.robot`): the ROS 2
    topics ``pose_from`` and ``command_to``, the drive ``kind`` ("holonomic" or "unicycle"),
    ``pose_timeout_s``; ``poses`` received and ``pose_drops`` (did not decode); ``commands``
    Twists sent; ``stale_ticks``: ticks whose pose was older than the timeout (a zero Twist
    sent); ``stale_stops``: how often the pose went stale; the pose's age at the ticks (this
    agent's clock minus the pose's header stamp), median and maximum (ms, None without
    ticks)."""

    pose_from: str
    command_to: str
    kind: str
    pose_timeout_s: float
    poses: int
    pose_drops: int
    commands: int
    stale_ticks: int
    stale_stops: int
    pose_age_ms_p50: float | None
    pose_age_ms_max: float | None


@dataclass(frozen=True)
class AgentReport:
    """What agent ``id`` of swarm ``swarm`` did, written when it stops.

    - ``mode``: "sync" or "async"; ``epoch``: the weights epoch it ended on (None: it never
      had weights); ``epochs``: every epoch it switched to, in order; ``leader``: whether it
      was a leader in the last one.
    - ``step``: steps (sync) or ticks (async) taken; ``ticks``: control ticks run;
      ``late_ticks``: ticks that overran their period; ``sent``: position frames published.
    - ``dt`` (s): the Euler step of the last epoch (None without weights); ``gain``: g.
    - ``position``: its final state z_i (None if it never started).
    - ``links``: per current neighbour j, its `LinkReport`.
    - ``drops``: frames dropped per reason (`agent.drops.DROP_REASONS`), over every key.
    - ``latency_ms``: `LatencyReport`; ``clock_skew_s``: per sender whose clock is off by more
      than `agent.clocks.CLOCK_SKEW_S`, how far (s) it runs ahead of this agent's clock.
    - ``elapsed_s`` (s): from the first step to the end; ``cpu_s`` (s): user + system CPU of
      the process, start-up included; ``flight_cpu_s`` (s): the part of it spent from the
      first step on (None in reports written before it was added); ``max_rss_mib`` (MiB): its
      peak resident memory.
    - ``stopped_by``: "done" (steps or duration reached), "signal", "ctl stop", or why the
      orchestrator was taken to be gone.
    - ``startup_s``: start-up phase → seconds since the process started when it ended
      ("imports", "session", "weights", "first_frame").
    - ``phase_slot``: (slot, slots) of its async grid ticks (`agent.phases`), or None.
    - ``history``: with ``--history``, one row (wall-clock time in s, step, *z) per step.
    - ``body``: the body flown (``--body``, `model.bodies`; "single" for the point agent);
      ``saturated_fraction``: the fraction of its control ticks in which a limit clipped the
      command (None: no body, or a leader, which is placed); ``body_state``: its final state
      (`Body.state_names` order, SI units), None without a body. Reports written before
      bodies lack the three keys and read as a point agent's.
    - ``safety``: with the safety filter on (``--min-distance``), `SafetyReport`; else None.
    - ``robot``: flying a robot over ROS 2 (``--pose-from``), `RobotReport`; else None.
    - ``verification``: with ``--verify`` (`agent.verifier`), the neighbours' steps checked,
      by outcome (``ok``, ``violation``, ``skipped``, ``reported``, ``witness_frames``); else None.
    """

    swarm: str
    id: int
    mode: str
    epoch: int | None
    epochs: tuple[int, ...]
    leader: bool
    step: int
    ticks: int
    late_ticks: int
    dt: float | None
    gain: float
    position: tuple[float, ...] | None
    sent: int
    links: Mapping[int, LinkReport]
    drops: Mapping[str, int]
    latency_ms: LatencyReport
    clock_skew_s: Mapping[int, float]
    elapsed_s: float
    cpu_s: float
    max_rss_mib: float
    stopped_by: str
    startup_s: Mapping[str, float]
    phase_slot: tuple[int, int] | None
    history: tuple[tuple[float, ...], ...] | None = None
    body: str = "single"
    saturated_fraction: float | None = None
    body_state: tuple[float, ...] | None = None
    safety: SafetyReport | None = None
    robot: RobotReport | None = None
    verification: Mapping[str, int] | None = None
    flight_cpu_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of the report file."""
        out: dict[str, Any] = {
            "swarm": self.swarm, "id": self.id, "mode": self.mode, "epoch": self.epoch,
            "epochs": list(self.epochs), "leader": self.leader, "step": self.step,
            "ticks": self.ticks, "late_ticks": self.late_ticks, "dt": self.dt, "gain": self.gain,
            "position": None if self.position is None else list(self.position),
            "sent": self.sent,
            **{name: {str(j): getattr(link, name) for j, link in self.links.items()}
               for name in LINK_COUNTS},
            "drops": dict(self.drops),
            "latency_ms": {"n": self.latency_ms.n, "p50": self.latency_ms.p50,
                           "p99": self.latency_ms.p99},
            "clock_skew_s": {str(j): v for j, v in self.clock_skew_s.items()},
            "elapsed_s": self.elapsed_s, "cpu_s": self.cpu_s, "max_rss_mib": self.max_rss_mib,
            "stopped_by": self.stopped_by, "startup_s": dict(self.startup_s),
            "phase_slot": None if self.phase_slot is None else list(self.phase_slot),
        }
        if self.history is not None:
            out["history"] = [list(row) for row in self.history]
        out["body"] = self.body
        out["saturated_fraction"] = self.saturated_fraction
        out["body_state"] = None if self.body_state is None else list(self.body_state)
        out["safety"] = None if self.safety is None else asdict(self.safety)
        if self.robot is not None:
            out["robot"] = asdict(self.robot)
        if self.verification is not None:
            out["verification"] = dict(self.verification)
        if self.flight_cpu_s is not None:
            out["flight_cpu_s"] = self.flight_cpu_s
        return out

    @classmethod
    def from_dict(cls, data: Any) -> AgentReport:
        """The report in a decoded JSON object; `ReportError` names the first bad field."""
        if not isinstance(data, Mapping):
            raise ReportError(f"not a JSON object but {type(data).__name__}")
        d = _Fields(data)
        return cls(
            swarm=d.get("swarm", _str), id=d.get("id", _int), mode=d.get("mode", _str),
            epoch=d.optional("epoch", _int), epochs=tuple(d.list_of("epochs", _int)),
            leader=d.get("leader", _bool), step=d.get("step", _int), ticks=d.get("ticks", _int),
            late_ticks=d.get("late_ticks", _int), dt=d.optional("dt", _float),
            gain=d.get("gain", _float), position=d.optional("position", _floats),
            sent=d.get("sent", _int), links=_links(d), drops=d.map_of("drops", _int, ids=False),
            latency_ms=_latency(d), clock_skew_s=d.map_of("clock_skew_s", _float),
            elapsed_s=d.get("elapsed_s", _float), cpu_s=d.get("cpu_s", _float),
            max_rss_mib=d.get("max_rss_mib", _float), stopped_by=d.get("stopped_by", _str),
            startup_s=d.map_of("startup_s", _float, ids=False),
            phase_slot=d.optional("phase_slot", _slot),
            history=d.optional("history", _rows) if "history" in data else None,
            body=d.get("body", _str) if "body" in data else "single",
            saturated_fraction=d.optional("saturated_fraction", _float)
            if "saturated_fraction" in data else None,
            body_state=d.optional("body_state", _floats) if "body_state" in data else None,
            safety=d.optional("safety", _safety) if "safety" in data else None,
            robot=d.optional("robot", _robot) if "robot" in data else None,
            verification=d.map_of("verification", _int, ids=False)
            if "verification" in data else None,
            flight_cpu_s=d.optional("flight_cpu_s", _float) if "flight_cpu_s" in data else None,
        )

    @classmethod
    def load(cls, path: Path | str) -> AgentReport:
        """The report in file ``path``. OSError when it cannot be read (an agent killed before
        it wrote one has none); `ReportError` naming the file when it is not a report."""
        text = Path(path).read_text()
        try:
            return cls.from_dict(json.loads(text))
        except ValueError as exc:  # json's errors and ReportError
            raise ReportError(f"agent report {path}: {exc}; it is written by `rigidswarm agent "
                              "--report FILE` when the agent stops") from None

    def save(self, path: Path | str) -> None:
        """Write the report to ``path`` in one step (a reader never sees half a file)."""
        path = Path(path)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(self.to_dict()) + "\n")
        tmp.replace(path)


# ---- reading the JSON object --------------------------------------------------------------
# Each reader returns the value or raises TypeError saying what the value should be.


def _int(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError("an integer")
    return value


def _float(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError("a number")
    return float(value)


def _str(value: Any) -> str:
    if not isinstance(value, str):
        raise TypeError("a string")
    return value


def _bool(value: Any) -> bool:
    if not isinstance(value, bool):
        raise TypeError("true or false")
    return value


def _floats(value: Any) -> tuple[float, ...]:
    if not isinstance(value, list) or any(isinstance(v, bool) or not isinstance(v, (int, float))
                                          for v in value):
        raise TypeError("a list of numbers")
    return tuple(float(v) for v in value)


def _slot(value: Any) -> tuple[int, int]:
    if not isinstance(value, list) or len(value) != 2 or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in value):
        raise TypeError("a pair of integers [slot, slots]")
    return value[0], value[1]


def _rows(value: Any) -> tuple[tuple[float, ...], ...]:
    rows = "a list of rows [t, step, *z] of numbers"
    if not isinstance(value, list):
        raise TypeError(rows)
    try:
        return tuple(_floats(row) for row in value)
    except TypeError:
        raise TypeError(rows) from None


class _Fields:
    """Typed access to the fields of a report's JSON object; a missing or mistyped field is a
    `ReportError` that names it and says what it should be."""

    def __init__(self, data: Mapping[str, Any], where: str = "") -> None:
        self.data = data
        self.where = where  # "latency_ms." for a nested map

    def _read(self, name: str, read: Callable[[Any], Any], value: Any) -> Any:
        try:
            return read(value)
        except TypeError as exc:
            raise ReportError(f"field {self.where}{name} must be {exc}, got {value!r:.60}") \
                from None

    def raw(self, name: str) -> Any:
        if name not in self.data:
            raise ReportError(f"field {self.where}{name} is missing")
        return self.data[name]

    def get(self, name: str, read: Callable[[Any], Any]) -> Any:
        return self._read(name, read, self.raw(name))

    def optional(self, name: str, read: Callable[[Any], Any]) -> Any:
        value = self.raw(name)
        return None if value is None else self._read(name, read, value)

    def list_of(self, name: str, read: Callable[[Any], Any]) -> list[Any]:
        value = self.get(name, _list)
        return [self._read(f"{name}[{k}]", read, v) for k, v in enumerate(value)]

    def map_of(self, name: str, read: Callable[[Any], Any], ids: bool = True) -> dict[Any, Any]:
        """A JSON map, its keys agent ids (strings of digits in JSON) when ``ids``."""
        value = self.get(name, _map)
        out = {}
        for k, v in value.items():
            if ids and not (isinstance(k, str) and k.isdigit()):
                raise ReportError(f"field {self.where}{name} has the key {k!r}, not an agent id")
            out[int(k) if ids else k] = self._read(f"{name}.{k}", read, v)
        return out


def _list(value: Any) -> list[Any]:
    if not isinstance(value, list):
        raise TypeError("a list")
    return value


def _map(value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise TypeError("a map")
    return value


def _links(d: _Fields) -> dict[int, LinkReport]:
    """The `LinkReport` of every neighbour in ``received`` from the per-link maps (a count
    missing for a neighbour is a ReportError; ``expected`` may hold former neighbours too)."""
    maps = {name: d.map_of(name, _int) for name in LINK_COUNTS
            if name in d.data or name not in OPTIONAL_COUNTS}
    links = {}
    for j in maps["received"]:
        missing = [name for name, counts in maps.items() if j not in counts]
        if missing:
            raise ReportError(f"field {missing[0]} has no count for neighbour {j}")
        links[j] = LinkReport(**{name: counts[j] for name, counts in maps.items()})
    return links


def _latency(d: _Fields) -> LatencyReport:
    sub = _Fields(d.get("latency_ms", _map), "latency_ms.")
    return LatencyReport(sub.get("n", _int), sub.optional("p50", _float),
                         sub.optional("p99", _float))


def _safety(value: Any) -> SafetyReport:
    sub = _Fields(_map(value), "safety.")
    return SafetyReport(sub.get("min_distance", _float), sub.optional("sensing_radius", _float),
                        sub.get("filtered", _int), sub.get("changed", _int),
                        sub.optional("closest", _float), sub.get("sensed_frames", _int),
                        sub.optional("held", _int) or 0)


def _robot(value: Any) -> RobotReport:
    sub = _Fields(_map(value), "robot.")
    return RobotReport(
        sub.get("pose_from", _str), sub.get("command_to", _str), sub.get("kind", _str),
        sub.get("pose_timeout_s", _float), sub.get("poses", _int), sub.get("pose_drops", _int),
        sub.get("commands", _int), sub.get("stale_ticks", _int), sub.get("stale_stops", _int),
        sub.optional("pose_age_ms_p50", _float), sub.optional("pose_age_ms_max", _float))
