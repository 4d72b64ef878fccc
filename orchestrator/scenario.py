"""Scenario files (TOML): what to fly, how to design it, which faults to inject, where to record.

A scenario is parsed with ``tomllib`` and validated field by field; every error names the field
(``[run].rate``, ``[[faults]] #2``) and says how to fix it. Example::

    name = "demo"

    [formation]
    shape = "xiao-6"          # a built-in (see `rigidswarm design --help`) or a formation
                              # file (JSON, TOML or CSV; relative to this file)
    leaders = [0, 1, 2]       # optional: overrides the formation's leaders ([] = leaderless;
                              # "auto:K": choose K leaders, designer/leaders.py)

    [design]                  # any field of DesignParams (designer/problem.py), and:
    method = "auto"           # "p1", "cluster", or "auto": cluster above N = 150
    gamma = 0.1               # alpha (default 1/||psi||_inf), beta = 1, gamma = 0.1
    objective = "auto"        # "formation" (P1), "followers" (lambda_min(Omega_ff)), "auto"
                              # (followers when the leaders span); gamma_ff (default 3x P1's)
    redesign = "minimal"      # re-design around dead links and dead agents, keeping the
                              # surviving links ("minimal", = true), from scratch ("scratch")
                              # or not at all (false)
    stale_after = 0.5         # s of wall time both ends must report a link stale
    max_range = 1.2           # optional: no designed link longer, where the swarm is now
                              # (gamma then defaults to "auto" = gamma_fraction * gamma_max)

    [run]
    mode = "async"            # "sync" (lockstep) or "async" (free-running)
    rate = 50                 # control ticks per second of wall time
    dt = 0.5                  # simulated seconds per tick; t_k = k dt
    gain = 1.0
    duration = 120            # simulated seconds
    seed = 1
    initial = "random"        # target + spread * N(0, I), or a list of N positions
    spread = 1.0
    comm_range = 1.2          # optional radio range: messages between agents farther apart
                              # are dropped on receipt ([design].max_range defaults to it)
    body = "unicycle"         # optional: "single" (the default), "double", "unicycle",
                              # "quadrotor" (model/bodies); time is then physical: dt = 1/rate
    headings = "random"       # unicycles: "zero" (facing +x) or "random" (seeded)
    robots = "ros2"           # optional: the agents fly `rigidswarm world`'s robots over ROS 2
                              # (docs/robots.md; async, single or unicycle, dt = 1/rate)
    verify = true             # optional: agents check each other's steps, the designer
                              # designs a liar out (docs/security.md; point agents only)
    events = {threshold = 1e-5, heartbeat = 0.25}  # optional, async: a frame when the state
                              # is off its neighbours' first-order hold by threshold × the
                              # formation's extent, else every heartbeat s

    [body]                    # the body's parameters and limits (docs/bodies.md), e.g.
    max_speed = 0.22          # m/s ("none": no limit); max_accel, max_turn_rate (unicycles)
    lookahead = 0.1           # unicycle; double: damping; quadrotor: mass, inertia, ...

    [[maneuver.via]]          # leader via-points (t, A, b): z*_l(t) = A(t) p_l + b(t)
    t = 0
    [[maneuver.via]]
    t = 60
    A = [[0, -1], [1, 0]]
    b = [2, 0]

    [[faults]]
    t = 30
    cut = [0, 3]              # or restore = [i, j], loss = {link = [i, j], p = 0.3},
                              # loss = {p = 0.2} (every link), burst = {link = [i, j],
                              # p = 0.05, length = 10}, delay = {ms = 50, jitter_ms = 10}
                              # (every link; or with link = ..., ms = 0 ends it),
                              # kill = 4, kill = "designer", kill = "router-1" (site 1's
                              # router, `rigidswarm netns` with sites), restart = 4; a
                              # list of links (cut = [[0, 3], [1, 2]],
                              # link = [[0, 3], [1, 2]]) or of agents (kill = [3, 4]) is
                              # one fault each, at the same t

    [safety]                  # optional (docs/safety.md): every agent runs the safety filter
    min_distance = 0.2        # d_s, the distance it keeps (default: half the formation's
                              # smallest); the pre-run check warns when the maneuver brings a
                              # pair closer (without [safety]: no filter, warned at that half)

    [record]
    out = "runs/demo"

    [netns]                   # `rigidswarm netns` only: sites, topology, net (docs/sites.md)

Times in [[faults]] and [maneuver] are simulated seconds. Pure parsing: nothing here opens a
network session or starts a process.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from rigidswarm.designer.problem import (
    DESIGN_METHODS,
    GAMMA_AUTO,
    OBJECTIVES,
    PARAM_KEYS,
    REDESIGN_MODES,
    DesignError,
    DesignParams,
)
from rigidswarm.model.bodies.spec import (
    BODY_KINDS,
    HEADING_KINDS,
    PARAMS,
    BodyError,
    BodySpec,
    Limits,
)
from rigidswarm.model.control import euler_stability_problem
from rigidswarm.model.formations import (
    FILE_SUFFIXES,
    Formation,
    FormationError,
    load_formation,
    parse_auto_leaders,
)
from rigidswarm.orchestrator.errors import UserError
from rigidswarm.orchestrator.sites import NETNS_KEYS, NetnsSpec, NetSpecError, parse_netns_table
from rigidswarm.wire.edges import Edge, normalise_edge
from rigidswarm.wire.messages import MAX_DELAY_MS

MODES = ("sync", "async")
FAULT_KINDS = ("cut", "restore", "loss", "burst", "delay", "kill", "restart")
DESIGNER = "designer"
ROUTER_PREFIX = "router-"  # a site's router (`rigidswarm netns` with sites): router-<site>


def target_name(target: int | str | None) -> str:
    """How a kill/restart target reads in events: "agent 3", "the designer", "router-1"."""
    if target == DESIGNER:
        return "the designer"
    return str(target) if isinstance(target, str) else f"agent {target}"

TOP_KEYS = ("name", "swarm", "formation", "design", "run", "body", "maneuver", "faults",
            "safety", "record", "netns")
FORMATION_KEYS = ("shape", "leaders")
# [design]: the `DesignParams` of a design query but P1's solver options (polish, prune_tol,
# solver_path: the service solves with their defaults), and how the designer service heals
DESIGN_PARAM_KEYS = tuple(k for k in PARAM_KEYS if k not in ("polish", "prune_tol", "solver_path"))
DESIGN_KEYS = ("method", *DESIGN_PARAM_KEYS, "redesign", "stale_after")
RUN_KEYS = ("mode", "rate", "dt", "gain", "duration", "seed", "initial", "spread", "timeout",
            "comm_range", "body", "headings", "robots", "verify", "events", "spawn")
EVENT_KEYS = ("threshold", "heartbeat")
ROBOTS = ("ros2",)
SPAWNS = ("auto", "fork", "exec")  # orchestrator.forkserver.spawn_method
HEADINGS = ("zero", "random")
MANEUVER_KEYS = ("via",)
VIA_KEYS = ("t", "A", "b")
FAULT_KEYS = ("t", *FAULT_KINDS)
LOSS_KEYS = ("link", "p")
BURST_KEYS = ("link", "p", "length")
SAFETY_KEYS = ("min_distance",)
DELAY_KEYS = ("link", "ms", "jitter_ms")
RECORD_KEYS = ("out", "rrd", "figures")
MIN_RATE = 1.0  # Hz: below it every neighbour is stale to an async agent (0.5 s)
MAX_WALL_S = 7 * 24 * 3600.0  # a run longer than a week of wall time is a typo
MAX_SPREAD = 1e6  # initial noise; far beyond it the tracking error overflows
MAX_MANEUVER = 1e6  # |entries| of a via-point's A and b, for the same reason


class ScenarioError(UserError, ValueError):
    """A scenario that cannot be run; the message names the file, the field and the fix."""




@dataclass(frozen=True)
class DesignSpec:
    """How the designer service designs (``params``: method, α, β, γ, the radio range, ...)
    and whether and when it re-designs (a link silent for ``stale_after`` seconds at both ends
    is dead)."""

    params: DesignParams = field(default_factory=DesignParams)
    redesign: bool = True
    stale_after: float = 0.5
    redesign_mode: str = "minimal"  # `designer.problem.REDESIGN_MODES`

    @property
    def max_range(self) -> float | None:
        """The radio range of every design (docs/radio-range.md)."""
        return self.params.max_range


@dataclass(frozen=True)
class EventSpec:
    """Event-triggered frames (`agent.outbox.EventTrigger`): a frame when the state is off
    what the neighbours hold of it (a point's last frame moved by its velocity) by
    ``threshold`` × the formation's extent, else every ``heartbeat`` s."""

    threshold: float = 1e-5
    heartbeat: float = 0.25


@dataclass(frozen=True)
class RunSpec:
    """How the agents fly: mode, wall-clock rate, step, gain, simulated duration, start."""

    mode: str = "async"
    rate: float = 50.0
    dt: float = 0.5
    gain: float = 1.0
    duration: float = 60.0
    seed: int = 0
    initial: str | tuple[tuple[float, ...], ...] = "random"
    spread: float = 1.0
    timeout: float | None = None  # sync mode: wall seconds to wait for a neighbour's step
    comm_range: float | None = None  # messages between agents farther apart are dropped
    body: BodySpec | None = None  # None: point agents (a single integrator without limits)
    headings: tuple[float, ...] | None = None  # unicycles' initial headings (rad)
    robots: str | None = None  # "ros2": fly `rigidswarm world`'s robots (docs/robots.md)
    verify: bool = False  # agents and designer --verify (docs/security.md)
    events: EventSpec | None = None  # None: a frame every tick
    spawn: str = "auto"  # agents forked from a preloaded server or exec'ed (`forkserver`)

    @property
    def steps(self) -> int:
        return math.ceil(self.duration / self.dt - 1e-9)

    @property
    def wall_seconds(self) -> float:
        return self.steps / self.rate


@dataclass(frozen=True)
class Fault:
    """One scheduled fault at simulated time ``t``.

    kind: cut / restore / loss / burst / delay (link faults, sent on ``faults``), kill /
    restart (signals to a process). ``link`` is None for every link; ``p`` the loss probability
    per sample (loss) or the probability per sample that a burst of ``length`` consecutive
    samples is dropped (burst); ``ms`` ± ``jitter_ms`` how long each sample is held (delay,
    `agent.faults`); ``target`` is an agent id, "designer" or "router-S" (site S's router,
    `rigidswarm netns` with sites) for kill/restart.
    """

    t: float
    kind: str
    link: Edge | None = None
    p: float | None = None
    length: int | None = None
    target: int | str | None = None
    ms: float | None = None
    jitter_ms: float | None = None

    def describe(self) -> str:
        if self.kind in ("kill", "restart"):
            return f"{self.kind} {target_name(self.target)}"
        link = "every link" if self.link is None else f"link {self.link[0]}-{self.link[1]}"
        if self.kind == "loss":
            return f"loss p = {self.p:g} on {link}"
        if self.kind == "burst":
            return f"bursts (p = {self.p:g}, {self.length} samples) on {link}"
        if self.kind == "delay":
            return f"delay {self.ms:g} ± {self.jitter_ms or 0:g} ms on {link}"
        return f"{self.kind} {link}"

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"t": self.t, "kind": self.kind}
        for key in ("link", "p", "length", "target", "ms", "jitter_ms"):
            value = getattr(self, key)
            if value is not None:
                out[key] = list(value) if key == "link" else value
        return out


@dataclass(frozen=True)
class SafetySpec:
    """``[safety]``: d_s, the distance every pair keeps: each agent runs the safety filter
    (`agent.guard`). Without the table no agent filters, and the pre-run warning takes
    `model.safety.default_min_distance` (half the formation's smallest inter-agent distance)."""

    min_distance: float


@dataclass(frozen=True)
class RecordSpec:
    out: Path = Path("runs/run")
    rrd: bool = True
    figures: bool = True


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario. ``formation`` is loaded and checked; ``initial_positions`` is the
    (N, D) start; ``maneuver_points`` the via-points as dicts (see `maneuver`)."""

    name: str
    swarm: str
    formation: Formation
    design: DesignSpec
    run: RunSpec
    maneuver_points: tuple[dict[str, Any], ...]
    faults: tuple[Fault, ...]
    record: RecordSpec
    source: Path | None = None
    initial_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    netns: NetnsSpec = field(default_factory=NetnsSpec)  # `rigidswarm netns` only
    safety: SafetySpec | None = None  # None: the default d_s of the formation

    @property
    def min_distance(self) -> float:
        """d_s of ``[safety]``, else half the formation's smallest inter-agent distance."""
        from rigidswarm.model.safety import default_min_distance

        if self.safety is not None:
            return self.safety.min_distance
        return default_min_distance(self.formation.positions)

    def maneuver(self) -> Any:
        """The leaders' maneuver as an ``model.maneuver.Maneuver`` (hold at identity when the
        scenario gives none)."""
        from rigidswarm.model.maneuver import Maneuver

        if not self.maneuver_points:
            return Maneuver.hold(self.formation.dim)
        return Maneuver.from_dict({"via_points": [dict(v) for v in self.maneuver_points]})

    def agent_maneuver(self) -> dict[str, Any] | None:
        """The maneuver in the agents' own time: sync agents use t_k = k dt (simulated seconds,
        as written); async agents use wall seconds since their start, so via-point times are
        divided by the simulated seconds per wall second, dt * rate."""
        if not self.maneuver_points:
            return None
        scale = 1.0 if self.run.mode == "sync" else 1.0 / (self.run.dt * self.run.rate)
        return {"via_points": [{**v, "t": v["t"] * scale} for v in self.maneuver_points]}


# --- validation helpers --------------------------------------------------------------------


def _fail(where: str, problem: str, fix: str) -> ScenarioError:
    return ScenarioError(f"{where}: {problem}; {fix}")


def _check_keys(table: Any, allowed: tuple[str, ...], where: str,
                example: str | None = None) -> dict[str, Any]:
    if not isinstance(table, dict):
        header = where.split(" #")[0] if " #" in where else f"[{where.strip('[]')}]"
        fix = f"e.g. {example}" if example else f"write it as a {header} table of key = value lines"
        raise _fail(where, f"must be a table, got {table!r}", fix)
    for key in table:
        if key not in allowed:
            near = difflib.get_close_matches(key, allowed, n=1)
            hint = f"did you mean {near[0]!r}?" if near else f"allowed keys: {', '.join(allowed)}"
            raise _fail(where, f"unknown key {key!r}", hint)
    return table


def _number(value: Any, where: str, example: str, *, positive: bool = False,
            minimum: float | None = None, maximum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _fail(where, f"must be a finite number, got {value!r}", f"e.g. {example}")
    if positive and value <= 0:
        raise _fail(where, f"must be > 0, got {value!r}", f"e.g. {example}")
    if minimum is not None and value < minimum:
        raise _fail(where, f"must be >= {minimum:g}, got {value!r}", f"e.g. {example}")
    if maximum is not None and value > maximum:
        raise _fail(where, f"must be <= {maximum:g}, got {value!r}", f"e.g. {example}")
    return float(value)


def _integer(value: Any, where: str, example: str, n: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _fail(where, f"must be an integer, got {value!r}", f"e.g. {example}")
    if n is not None and not 0 <= value < n:
        raise _fail(where, f"agent {value} does not exist", f"agents are numbered 0..{n - 1}")
    return int(value)


def _choice(value: Any, choices: tuple[str, ...], where: str) -> str:
    if value not in choices:
        raise _fail(where, f"{value!r} is not allowed", f"choose one of {', '.join(choices)}")
    return str(value)


def _bool(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        raise _fail(where, f"must be true or false, got {value!r}", "write true or false")
    return value


def _link(value: Any, where: str, n: int) -> Edge:
    if not (isinstance(value, list) and len(value) == 2):
        raise _fail(where, f"a link is two agent ids, got {value!r}",
                    "e.g. [0, 3], or a list of links [[0, 3], [1, 2]]")
    i, j = (_integer(v, where, "[0, 3]", n) for v in value)
    if i == j:
        raise _fail(where, f"a link joins two different agents, got [{i}, {j}]", "e.g. [0, 3]")
    return normalise_edge(i, j)


def _links(value: Any, where: str, n: int) -> list[Edge]:
    """One link ``[i, j]`` or a list of them ``[[i, j], [k, l], ...]`` (each its own fault)."""
    if not (isinstance(value, list) and value and all(isinstance(v, list) for v in value)):
        if isinstance(value, list) and any(isinstance(v, list) for v in value):
            raise _fail(where, f"mixes links and agent ids: {value!r}",
                        "write one link [0, 3] or a list of links [[0, 3], [1, 2]]")
        return [_link(value, where, n)]
    links = [_link(v, f"{where}[{k}]", n) for k, v in enumerate(value)]
    twice = sorted({e for e in links if links.count(e) > 1})
    if twice:
        raise _fail(where, f"link {twice[0][0]}-{twice[0][1]} is listed twice", "list each link once")
    return links


def _matrix(value: Any, rows: int, cols: int, where: str, example: str) -> list[list[float]]:
    if not (isinstance(value, list) and len(value) == rows
            and all(isinstance(r, list) and len(r) == cols for r in value)):
        raise _fail(where, f"must be {rows} rows of {cols} numbers, got {value!r}",
                    f"e.g. {example}")
    return [[_number(x, where, example) for x in r] for r in value]


# --- sections ------------------------------------------------------------------------------


def _parse_formation(table: Any, base: Path | None) -> Formation:
    table = _check_keys(table, FORMATION_KEYS, "[formation]")
    if "shape" not in table:
        raise _fail("[formation]", "missing 'shape'",
                    'add shape = "xiao-6" (a built-in) or shape = "my-formation.csv"')
    shape = table["shape"]
    if not isinstance(shape, str) or not shape:
        raise _fail("[formation].shape", f"must be a string, got {shape!r}",
                    'e.g. shape = "xiao-6"')
    spec = shape
    if base is not None and Path(shape).suffix.lower() in FILE_SUFFIXES and \
            not Path(shape).is_absolute():
        spec = str(base / shape)
    leaders = None
    auto_k = None
    if "leaders" in table:
        raw = table["leaders"]
        try:
            auto_k = parse_auto_leaders(raw)
        except FormationError as exc:
            raise ScenarioError(f"[formation].leaders: {exc}") from None
        if auto_k is None and not isinstance(raw, list):
            raise _fail("[formation].leaders", f"must be a list of agent ids, got {raw!r}",
                        "e.g. leaders = [0, 1, 2], or [] for a leaderless swarm")
        if auto_k is None:
            leaders = [_integer(v, "[formation].leaders", "leaders = [0, 1, 2]") for v in raw]
    try:
        formation = load_formation(spec, leaders)
    except FormationError as exc:
        raise ScenarioError(f"[formation]: {exc}") from None
    if auto_k is not None:
        formation = _auto_leaders(formation, auto_k)
    if formation.leaders_problem():
        raise ScenarioError(f"[formation].leaders: {formation.leaders_problem()}, or leaders = [] "
                            "for a leaderless swarm")
    return formation


def _auto_leaders(formation: Formation, k: int) -> Formation:
    """``leaders = "auto:K"``: the K leaders that maximise λ_min(Ω_ff) on the P1 design (a solve
    here, so that the agents know their roles before they start)."""
    from rigidswarm.designer.leaders import choose_leaders

    try:
        _, choice = choose_leaders(formation, k, "formation")
    except DesignError as exc:
        raise ScenarioError(f"[formation].leaders: {exc}") from None
    return formation.with_leaders(choice.leaders)


def _redesign(value: Any, where: str) -> str | None:
    """``redesign``: a mode of REDESIGN_MODES, true (= "minimal") or false (None)."""
    if isinstance(value, str):
        return _choice(value, REDESIGN_MODES, where)
    return "minimal" if _bool(value, where) else None


# examples for the numbers of [design]
_PARAM_EXAMPLES = {"alpha": "alpha = 0.5", "beta": "beta = 1", "gamma": 'gamma = 0.1 or gamma = "auto"',
                   "gamma_ff": "gamma_ff = 0.01", "max_range": "max_range = 1.2"}


def _design_param(key: str, value: Any, where: str) -> Any:
    """One `DesignParams` field of [design], checked as the scenario's other fields are."""
    if key == "objective":
        return _choice(value, OBJECTIVES, where)
    if key == "gamma" and value == GAMMA_AUTO:
        return value
    if key == "gamma_fraction":
        return _number(value, where, "gamma_fraction = 0.5", positive=True, maximum=0.99)
    return _number(value, where, _PARAM_EXAMPLES[key], positive=True)


def _parse_design(table: Any, comm_range: float | None) -> DesignSpec:
    """[design]: `DesignParams` (``max_range`` defaults to [run].comm_range, and with a range γ
    to "auto") and the service's healing options."""
    table = _check_keys(table, DESIGN_KEYS, "[design]")
    w = "[design]."
    given = {k: _design_param(k, table[k], w + k) for k in DESIGN_PARAM_KEYS if k in table}
    if "max_range" not in given and comm_range is not None:
        given["max_range"] = comm_range
    try:  # e.g. beta > gamma, as the designer service would find only when it starts
        params = DesignParams(method=_choice(table.get("method", "auto"), DESIGN_METHODS,
                                             w + "method"), **given)
    except DesignError as exc:
        raise ScenarioError(f"[design]: {exc}") from None
    return DesignSpec(
        params=params,
        redesign=_redesign(table.get("redesign", True), w + "redesign") is not None,
        redesign_mode=_redesign(table.get("redesign", True), w + "redesign") or "minimal",
        stale_after=_number(table.get("stale_after", 0.5), w + "stale_after", "stale_after = 0.5",
                            positive=True),
    )


def _limit_or_param(key: str, value: Any, where: str) -> Any:
    """A [body] value: a number, "none" (no limit) or a list of numbers (a tuple parameter)."""
    if value == "none":
        return None
    if isinstance(value, list):
        return tuple(_number(v, f"{where}[{k}]", f"{key} = [1.4e-5, 1.4e-5, 2.9e-5]")
                     for k, v in enumerate(value))
    return _number(value, where, f'{key} = 1.0 (or "none" for no limit)')


def _parse_body(kind: Any, table: Any, dim: int) -> BodySpec | None:
    """[run].body and the [body] table: a `BodySpec` (its kind's defaults overridden), None
    for today's point agents (no body, or "single" with no limits)."""
    if not isinstance(table, dict):
        raise _fail("[body]", f"must be a table, got {table!r}", "write it as [body] with "
                    "key = value lines, e.g. max_speed = 0.5")
    if kind is None:
        if table:
            raise _fail("[body]", "parameters for a body, but [run].body is not set",
                        f'add body = "double" (one of {", ".join(BODY_KINDS)}) under [run], '
                        "or remove [body]")
        return None
    kind = _choice(kind, BODY_KINDS, "[run].body")
    params = tuple(f.name for f in fields(PARAMS[kind]))
    limits = tuple(f.name for f in fields(Limits)
                   if f.name != "max_turn_rate" or kind in HEADING_KINDS)
    table = _check_keys(table, (*limits, *params), "[body]")
    values = {k: _limit_or_param(k, v, f"[body].{k}") for k, v in table.items()}
    try:
        spec = BodySpec.default(kind).with_params(**{k: v for k, v in values.items()
                                                     if k in params})
        spec = spec.with_limits(**{k: v for k, v in values.items() if k in limits})
        spec.check_dim(dim)
    except BodyError as exc:
        raise _fail("[body]", str(exc), f"see docs/bodies.md for the {kind} body's keys") from None
    return None if spec == BodySpec() else spec


def _parse_run(table: Any, formation: Formation, body_table: Any) -> tuple[RunSpec, np.ndarray]:
    table = _check_keys(table, RUN_KEYS, "[run]")
    w = "[run]."
    gain = _number(table.get("gain", 1.0), w + "gain", "gain = 1", positive=True)
    rate = _number(table.get("rate", 50.0), w + "rate", "rate = 50", positive=True, minimum=MIN_RATE,
                   maximum=1000)
    body = _parse_body(table.get("body"), body_table, formation.dim)
    robots = None if "robots" not in table else _choice(table["robots"], ROBOTS, w + "robots")
    if robots is not None:
        _check_robots(table, body)
    physical = "robots" if body is None else f"a {body.kind} body"
    if (body is not None or robots) and "dt" in table and not math.isclose(table["dt"], 1.0 / rate):
        raise _fail(w + "dt", f"{physical} {'fly' if body is None else 'flies'} in physical "
                    "time, one tick of "
                    f"1/rate = {1.0 / rate:g} s, not dt = {table['dt']!r}",
                    f"remove dt (it is 1/rate with {physical}) or change rate")
    dt = 1.0 / rate if body is not None or robots else _number(table.get("dt", 0.5), w + "dt", "dt = 0.5",
                                                     positive=True)
    unstable = euler_stability_problem(gain, dt)
    if unstable and (body is None or body.kind in ("single", "unicycle")):
        raise _fail(w + "dt", unstable, "use e.g. dt = 0.5 with gain = 1")
    duration = _number(table.get("duration", 60.0), w + "duration", "duration = 60", positive=True)
    if duration < dt:
        raise _fail(w + "duration", f"{duration:g} simulated s is less than one step (dt = {dt:g})",
                    "raise duration (it is simulated seconds, t_k = k dt) or lower dt")
    wall = math.ceil(duration / dt - 1e-9) / rate
    if wall > MAX_WALL_S:
        raise _fail(w + "duration", f"{duration:g} simulated s at dt = {dt:g} and rate = {rate:g} "
                    f"would take {wall / 3600:.3g} h of wall time (limit {MAX_WALL_S / 3600:g} h)",
                    "lower duration, or raise dt or rate")
    seed = _integer(table.get("seed", 0), w + "seed", "seed = 1")
    if not 0 <= seed < 2**63:
        raise _fail(w + "seed", f"must be in 0 .. 2**63 - 1, got {seed}", "e.g. seed = 1")
    spread = _number(table.get("spread", 1.0), w + "spread", "spread = 1", minimum=0,
                     maximum=MAX_SPREAD)
    timeout = table.get("timeout")
    if timeout is not None:
        timeout = _number(timeout, w + "timeout", "timeout = 0.2", positive=True)
    comm_range = table.get("comm_range")
    if comm_range is not None:
        comm_range = _number(comm_range, w + "comm_range", "comm_range = 1.2", positive=True)
    raw = table.get("initial", "random")
    n, d = formation.positions.shape
    if raw == "random":
        z0 = formation.positions + spread * np.random.default_rng(seed).standard_normal((n, d))
        initial: Any = "random"
    elif isinstance(raw, list):
        z0 = np.array(_matrix(raw, n, d, w + "initial", f"{n} rows like [0.0, 1.5]"))
        initial = tuple(tuple(r) for r in z0.tolist())
    else:
        raise _fail(w + "initial", f"{raw!r} is not allowed",
                    f'use "random" (target + spread * noise) or a list of {n} positions')
    headings = _choice(table.get("headings", "zero"), HEADINGS, w + "headings")
    if headings == "random" and (body is None or body.kind != "unicycle"):
        raise _fail(w + "headings", "random headings are for unicycles",
                    'set body = "unicycle" or remove headings')
    verify = _bool(table.get("verify", False), w + "verify")
    if verify and (body is not None or robots):
        what = "robots" if robots else f"a {body.kind} body"
        raise _fail(w + "verify", f"verification checks the point agent's law, not {what}",
                    "remove verify, or the body and robots")
    if verify and "events" in table:
        raise _fail(w + "verify", "verification checks every step, which needs every step's "
                    "frame: event-triggered frames leave most out", "remove verify or events")
    mode = _choice(table.get("mode", "async"), MODES, w + "mode")
    spec = RunSpec(
        mode=mode, rate=rate, dt=dt, gain=gain,
        duration=duration, seed=seed, initial=initial, spread=spread, timeout=timeout,
        comm_range=comm_range, body=body, verify=verify,
        headings=tuple(np.random.default_rng([seed, 1]).uniform(-math.pi, math.pi, n).tolist())
        if headings == "random" else None, robots=robots,
        events=None if "events" not in table else _parse_events(table["events"], mode, rate),
        spawn=_choice(table.get("spawn", "auto"), SPAWNS, w + "spawn"),
    )
    return spec, z0


def _parse_events(table: Any, mode: str, rate: float) -> EventSpec:
    w = "[run].events"
    if mode != "async":
        raise _fail(w, "event-triggered frames need async mode (a lockstep agent waits for "
                    "every neighbour's frame of every step)", 'set mode = "async" or remove events')
    table = _check_keys(table, EVENT_KEYS, w, "events = {threshold = 1e-5, heartbeat = 0.25}")
    threshold = _number(table.get("threshold", EventSpec.threshold), w + ".threshold",
                        "threshold = 1e-5", positive=True, maximum=1)
    heartbeat = _number(table.get("heartbeat", EventSpec.heartbeat), w + ".heartbeat",
                        "heartbeat = 0.25", positive=True, maximum=60)
    if heartbeat <= 1 / rate:
        raise _fail(w + ".heartbeat", f"{heartbeat:g} s is not longer than a tick (1/rate = "
                    f"{1 / rate:g} s): every tick would send", "use a few ticks, e.g. 0.25")
    return EventSpec(threshold, heartbeat)


def _check_robots(table: dict[str, Any], body: BodySpec | None) -> None:
    """``robots = "ros2"``: what `rigidswarm world` and `agent.robot` can fly."""
    if table.get("mode", "async") != "async":
        raise _fail("[run].robots", "robots fly in async mode (their world runs in real time)",
                    'set mode = "async" or remove robots')
    if body is not None and body.kind not in ("single", "unicycle"):
        raise _fail("[run].robots", f"a {body.kind} robot: the world's robots take velocity "
                    "commands", 'use body = "single" or "unicycle", or remove robots')


def _parse_maneuver(table: Any, dim: int, duration: float) -> tuple[dict[str, Any], ...]:
    table = _check_keys(table, MANEUVER_KEYS, "[maneuver]")
    via = table.get("via", [])
    if not isinstance(via, list):
        raise _fail("[maneuver].via", "must be an array of tables", "write [[maneuver.via]] blocks")
    eye = np.eye(dim).tolist()
    points: list[dict[str, Any]] = []
    last = -math.inf
    for k, v in enumerate(via, start=1):
        where = f"[[maneuver.via]] #{k}"
        v = _check_keys(v, VIA_KEYS, where)
        if "t" not in v:
            raise _fail(where, "missing 't'", "add t = <simulated seconds>")
        t = _number(v["t"], where + ".t", "t = 10", minimum=0)
        if t <= last:
            raise _fail(where + ".t", f"times must increase, got {t:g} after {last:g}",
                        "list via-points in time order")
        last = t
        a = _matrix(v.get("A", eye), dim, dim, where + ".A", f"A = {eye}")
        b = v.get("b", [0.0] * dim)
        if not (isinstance(b, list) and len(b) == dim):
            raise _fail(where + ".b", f"must be {dim} numbers, got {b!r}",
                        f"e.g. b = {[0.0] * dim}")
        b = [_number(x, where + ".b", f"b = {[0.0] * dim}") for x in b]
        big = max(abs(x) for x in [*b, *(y for row in a for y in row)])
        if big > MAX_MANEUVER:
            raise _fail(where, f"A and b must stay within +-{MAX_MANEUVER:g}, got {big:g} (the "
                        "tracking error would overflow)", "scale the maneuver down")
        points.append({"t": t, "A": a, "b": b})
    if points:
        from rigidswarm.model.maneuver import CollapseError, Maneuver, ManeuverError

        try:
            Maneuver.from_dict({"via_points": points})
        except CollapseError as exc:  # the agents refuse a collapse: no allow_collapse to offer
            raise ScenarioError(f"[maneuver] (via-points counted from 0): {exc.core}") from None
        except ManeuverError as exc:
            raise ScenarioError(f"[maneuver]: {exc}") from None
    if points and points[-1]["t"] > duration:
        raise _fail(f"[[maneuver.via]] #{len(points)}.t",
                    f"t = {points[-1]['t']:g} is after the end of the run ({duration:g})",
                    "raise [run].duration or move the via-point earlier")
    return tuple(points)


def _parse_fault(entry: Any, k: int, n: int, duration: float) -> list[Fault]:
    """One [[faults]] block: one fault, or one per link (per agent) when it lists several, all
    at the same time with the same parameters, as if written as that many blocks."""
    where = f"[[faults]] #{k}"
    entry = _check_keys(entry, FAULT_KEYS, where)
    if "t" not in entry:
        raise _fail(where, "missing 't'", "add t = <simulated seconds>")
    t = _number(entry["t"], where + ".t", "t = 10", minimum=0)
    if t > duration:
        raise _fail(where + ".t", f"t = {t:g} is after the end of the run ({duration:g})",
                    "raise [run].duration or move the fault earlier")
    kinds = [key for key in FAULT_KINDS if key in entry]
    if len(kinds) != 1:
        raise _fail(where, f"needs exactly one of {', '.join(FAULT_KINDS)}, got {kinds or 'none'}",
                    "write one fault per [[faults]] block, e.g. cut = [0, 3]")
    kind = kinds[0]
    value = entry[kind]
    w = f"{where}.{kind}"
    if kind in ("cut", "restore"):
        return [Fault(t, kind, link=e) for e in _links(value, w, n)]
    if kind in ("loss", "burst", "delay"):
        example, allowed, needed = {
            "loss": ("loss = {link = [0, 3], p = 0.3}", LOSS_KEYS, ("p",)),
            "burst": ("burst = {link = [0, 3], p = 0.05, length = 10}", BURST_KEYS,
                      ("p", "length")),
            "delay": ("delay = {link = [0, 3], ms = 50, jitter_ms = 10}", DELAY_KEYS, ("ms",)),
        }[kind]
        value = _check_keys(value, allowed, w,
                            example.replace("link = [0, 3], ", "") + " (every link) or " + example)
        for key in needed:
            if key not in value:
                raise _fail(w, f"missing {key!r}", f"e.g. {example}")
        link = value.get("link", "all")
        links = [None] if link == "all" else _links(link, w + ".link", n)
        if kind == "delay":
            ms, jitter = (_number(value.get(key, 0), f"{w}.{key}", example, minimum=0,
                                  maximum=MAX_DELAY_MS) for key in ("ms", "jitter_ms"))
            return [Fault(t, kind, link=e, ms=ms, jitter_ms=jitter) for e in links]
        p = _number(value["p"], w + ".p", example, minimum=0, maximum=1)
        length = value.get("length")
        if kind == "burst" and (isinstance(length, bool) or not isinstance(length, int)
                                or length < 1):
            raise _fail(w + ".length", f"must be a positive integer (samples), got {length!r}",
                        f"e.g. {example}")
        return [Fault(t, kind, link=e, p=p, length=length) for e in links]
    example = f'{kind} = 3, {kind} = [3, 4], {kind} = "designer" or {kind} = "router-1"'
    targets = value if isinstance(value, list) and value else [value]
    if len(set(map(repr, targets))) < len(targets):
        raise _fail(w, f"{value!r} names an agent twice", "list each agent once")
    return [Fault(t, kind, target=v if v == DESIGNER or _is_router(v, w, example)
                  else _integer(v, w, example, n)) for v in targets]


def _is_router(value: Any, where: str, example: str) -> bool:
    """``value`` names a site's router (router-S); another string is refused."""
    if not isinstance(value, str):
        return False
    site = value[len(ROUTER_PREFIX):]
    if not (value.startswith(ROUTER_PREFIX) and site.isdigit()):
        raise _fail(where, f"{value!r} is no process of the run", f"e.g. {example}")
    return True


def _check_restarts(faults: tuple[Fault, ...]) -> None:
    """Each restart of a process follows a kill of it (in time order, a kill and a restart at the
    same t in the order written): a running process cannot be started again."""
    down: set[int | str | None] = set()
    for f in faults:
        if f.kind == "kill":
            down.add(f.target)
        elif f.kind == "restart":
            if f.target not in down:
                who = target_name(f.target)
                value = f'"{f.target}"' if isinstance(f.target, str) else f.target
                raise _fail("[[faults]]", f"restart of {who} at t = {f.t:g}, which is running "
                            "then (no kill of it before)", f"add a kill = {value} block before "
                            "it, or remove the restart")
            down.discard(f.target)


def _check_safety_body(safety: SafetySpec, body: Any) -> None:
    """The filter's limits for the body (`model.safety.SafetyLimits.for_body`), checked before
    any agent starts: e.g. a double integrator's barrier needs a braking limit (every agent
    would otherwise exit with it after the designer came up)."""
    from rigidswarm.model.safety import SafetyError, SafetyLimits

    try:
        SafetyLimits.for_body(body, safety.min_distance)
    except SafetyError as exc:
        raise ScenarioError(f"[safety] with [run].body = \"{body.kind}\": {exc} (in the [body] "
                            "table) or remove [safety]") from None


def _parse_safety(table: Any, formation: Formation) -> SafetySpec | None:
    """None without the table; with it, even empty, the filter on at ``min_distance`` or the
    default d_s (`model.safety.default_min_distance`)."""
    from rigidswarm.model.safety import default_min_distance, min_distance_problem

    if table is None:
        return None
    table = _check_keys(table, SAFETY_KEYS, "[safety]")
    if "min_distance" not in table:  # an empty [safety] once meant no filter, silently
        return SafetySpec(default_min_distance(formation.positions))
    d_s = _number(table["min_distance"], "[safety].min_distance", "min_distance = 0.2",
                  positive=True)
    problem = min_distance_problem(formation.positions, d_s)
    if problem:
        raise ScenarioError(f"[safety].min_distance: {problem}")
    return SafetySpec(d_s)


def _parse_record(table: Any, name: str, base: Path | None) -> RecordSpec:
    table = _check_keys(table, RECORD_KEYS, "[record]")
    out = table.get("out", f"runs/{name}")
    if not isinstance(out, str) or not out:
        raise _fail("[record].out", f"must be a folder name, got {out!r}", 'e.g. out = "runs/demo"')
    return RecordSpec(
        out=Path(out),
        rrd=_bool(table.get("rrd", True), "[record].rrd"),
        figures=_bool(table.get("figures", True), "[record].figures"),
    )


def _name(value: Any, where: str) -> str:
    if not isinstance(value, str) or not 0 < len(value) <= 64 or \
            not all(c.isascii() and (c.isalnum() or c in "-_") for c in value):
        raise _fail(where, f"{value!r} is not a plain name",
                    "use 1-64 ASCII letters, digits, '-' and '_' (it becomes a Zenoh key segment)")
    return value


def parse_scenario(data: dict[str, Any], name: str = "scenario", base: Path | None = None,
                   source: Path | None = None) -> Scenario:
    """Validate a decoded TOML document and build a `Scenario` (``base`` resolves relative
    formation files)."""
    _check_keys(data, TOP_KEYS, "scenario")
    name = _name(data.get("name", name), "name")
    swarm = _name(data.get("swarm", name), "swarm")
    if "formation" not in data:
        raise _fail("scenario", "missing [formation]", 'add [formation] with shape = "xiao-6"')
    formation = _parse_formation(data["formation"], base)
    run, z0 = _parse_run(data.get("run", {}), formation, data.get("body", {}))
    design = _parse_design(data.get("design", {}), run.comm_range)
    maneuver = _parse_maneuver(data.get("maneuver", {}), formation.dim, run.duration)
    if maneuver and not formation.leaders:
        raise _fail("[maneuver]", "a maneuver needs leaders, and this formation has none",
                    "add leaders = [...] under [formation] or remove [maneuver]")
    faults = data.get("faults", [])
    if not isinstance(faults, list):
        raise _fail("faults", "must be an array of tables", "write [[faults]] blocks")
    parsed = tuple(sorted((fault for k, f in enumerate(faults, start=1)
                           for fault in _parse_fault(f, k, formation.n, run.duration)),
                          key=lambda f: f.t))
    if run.mode == "sync" and any(f.kind == "restart" and isinstance(f.target, int)
                                  for f in parsed):
        raise _fail("[[faults]]", "restarting an agent needs [run].mode = \"async\" (a "
                    "restarted agent cannot rejoin a lockstep run at its step)",
                    'set mode = "async" or remove the restart')
    _check_restarts(parsed)
    record = _parse_record(data.get("record", {}), name, base)
    safety = _parse_safety(data.get("safety"), formation)
    if safety is not None and run.body is not None:
        _check_safety_body(safety, run.body)
    if safety is not None and run.robots is not None and run.body is not None \
            and run.body.kind != "single":
        raise _fail("[safety]", "the safety filter drives holonomic robots only",
                    "remove [safety] or [run].body")
    if safety is not None and run.verify:
        raise _fail("[run].verify", "verification checks the law without the safety filter",
                    "remove verify or [safety]")
    try:
        netns = parse_netns_table(_check_keys(data.get("netns", {}), NETNS_KEYS, "[netns]"),
                                  formation.n)
    except NetSpecError as exc:
        raise ScenarioError(f"[netns].{exc}") from None
    return Scenario(
        name=name, swarm=swarm, formation=formation, design=design, run=run,
        maneuver_points=maneuver, faults=parsed, record=record, source=source,
        initial_positions=z0, netns=netns, safety=safety,
    )


def parse_scenario_text(text: str, name: str = "scenario", base: Path | None = None,
                        source: Path | None = None) -> Scenario:
    where = str(source) if source else name
    fly = (f'to fly the formation in it, write a scenario with [formation] shape = "{source}" '
           "(see examples/*.toml)")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        if source is not None and source.suffix.lower() in FILE_SUFFIXES and \
                source.suffix.lower() != ".toml":
            raise ScenarioError(f"{where}: a scenario is a TOML file, and this is not one; "
                                f"{fly}") from None
        raise ScenarioError(f"{where}: not valid TOML: {exc}") from None
    if "positions" in data and "formation" not in data:
        raise ScenarioError(f"{where}: this is a formation file (it has positions), not a "
                            f"scenario; {fly}")
    try:
        return parse_scenario(data, name, base, source)
    except ScenarioError as exc:
        raise ScenarioError(f"{where}: {exc}") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file (see ``examples/`` and docs/running.md).

    Parameters
    ----------
    path : str or Path
        The scenario file.

    Returns
    -------
    Scenario
        The formation, design parameters, run settings, maneuver, faults and record options.

    Raises
    ------
    ScenarioError
        Naming the key (with line and column for TOML syntax errors) and the fix.

    Examples
    --------
    >>> sc = load_scenario("examples/demo.toml")
    >>> sc.formation.name, sc.formation.n, sc.run.mode
    ('xiao-6', 6, 'async')
    """
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"{path}: no such scenario file; see examples/*.toml")
    return parse_scenario_text(path.read_text(), path.stem, path.parent, path)
