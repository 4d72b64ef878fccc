"""The Rerun recording of a run (rerun-sdk 0.41): what the swarm did, frame by frame.

Entities (2-D formations use Points2D/LineStrips2D, 3-D ones the 3-D archetypes):

| entity                  | archetype      | content                                             |
|-------------------------|----------------|-----------------------------------------------------|
| ``swarm/agents``        | Points         | positions z_i, labels "i" (leaders "L i"), leaders  |
|                         |                | gold and larger, followers blue                     |
| ``swarm/target``        | Points         | the target: A(t)P + b(t), or the nearest affine     |
|                         |                | image of P (leaderless); small grey points, so that |
|                         |                | they hide neither the agents nor their labels       |
| ``swarm/edges/positive``| LineStrips     | active links with ω_ij > 0 (blue)                   |
| ``swarm/edges/negative``| LineStrips     | active links with ω_ij < 0 (red)                    |
| ``swarm/edges/failed``  | LineStrips     | links that are cut, dead or removed (grey, labelled)|
| ``metrics/tracking_error``, ``metrics/log10_tracking_error`` | Scalars                  |
| ``safety/closest_approach`` | Scalars  | the smallest distance between two agents         |
| ``epoch/number``, ``epoch/edges``, ``epoch/rate`` | Scalars: the rate is λ_{D+2}, or        |
|                         |                | λ_min(Ω_ff) with leaders (edges and rate each have  |
|                         |                | their own panel: ≈ 13 and ≈ 0.03 share no axis)     |
| ``events``              | TextLog        | faults, epochs, deaths, exits                       |
| ``coordinates``         | AnyValues      | static: ``origin`` (float64) and ``size``, see below|
| ``swarm/headings``      | Arrows2D       | unicycles (``body``): each agent's heading θ        |
| ``swarm/bodies/<i>``    | Transform3D    | quadrotors: position and attitude quaternion, with  |
|                         | TransformAxes3D| the body axes drawn                                 |
| ``robots/pose_age/<i>`` | Scalars        | ``[run] robots``: robot i's pose age (s, `log_pose_ |
|                         |                | ages`); static ``robots/agents``: who flies what    |

Positions are stored as float32 (Rerun's Vec2D/Vec3D), relative to ``origin``: 0 for formations
near the origin, else their centroid rounded (`recording_frame`), so that UTM-like coordinates
(1e6) keep the formation's shape instead of a 0.5 m grid; add ``origin`` for absolute ones.
Point radii and line widths are fractions of the formation's ``size`` (its extent), so that a
swarm a micrometre or a kilometre across is drawn like a unit one.

Timelines: ``step`` (control step k) and ``sim_time`` (t_k = k·dt, seconds). The file is written
incrementally (`rr.RecordingStream.save`) and flushed about once a second, so a killed run still
leaves a stream-readable file; closing the recorder writes the footer that ``rerun rrd verify``
wants. `rrd_contents` reads a file back with ``rerun.chunk.RrdReader``.

Live view (`LiveView`): the same stream is teed (``RecordingStream.set_sinks``) to the file and
to a gRPC server hosted in this process (``rr.RelayServerSink``, what ``rr.serve_grpc`` starts)
with Rerun's web viewer served next to it (``rr.serve_web_viewer``), or to a viewer that is
already running (``rr.GrpcSink``, as ``rr.connect_grpc``). The server keeps what was logged, so
a viewer opened late still gets the whole run.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from rigidswarm.model.formations import formation_extent
from rigidswarm.orchestrator.errors import UserError
from rigidswarm.orchestrator.live import LiveView, viewer_url
from rigidswarm.wire.edges import Edge

APPLICATION_ID = "rigidswarm"
LEADER = (230, 170, 20)
FOLLOWER = (40, 110, 200)
TARGET = (150, 150, 150, 120)
POSITIVE = (31, 119, 180)
NEGATIVE = (214, 39, 40)
FAILED = (90, 90, 90)
LEVELS = ("INFO", "WARN", "ERROR", "DEBUG")


FLOAT32_LOSS = 1e-6  # largest float32 round-off of a position, relative to the formation's size


def recording_frame(positions: np.ndarray) -> tuple[np.ndarray, float]:
    """(origin, size) in which to record a swarm flying ``positions`` (N, D): size is the
    extent max_i ‖p_i − p̄‖; origin is 0 when float32 holds the positions to FLOAT32_LOSS · size,
    else the centroid rounded to a multiple of 10^⌊log₁₀ size⌋ (within 2 · size of every agent,
    where float32 resolves ~1e-7 of it).

    >>> recording_frame(np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]]))[0].tolist()
    [0.0, 0.0]
    >>> utm = np.array([[450000.1, 5400000.2], [450020.1, 5400000.2], [450000.1, 5400020.2]])
    >>> recording_frame(utm)[0].tolist()
    [450010.0, 5400010.0]
    """
    pos = np.asarray(positions, dtype=float)
    size = formation_extent(pos) or 1.0
    lost = float(np.abs(pos.astype(np.float32).astype(float) - pos).max(initial=0.0))
    if lost <= FLOAT32_LOSS * size:
        return np.zeros(pos.shape[1]), size
    step = 10.0 ** np.floor(np.log10(size))
    return np.round(pos.mean(axis=0) / step) * step, size


def _rr() -> Any:
    import rerun as rr

    return rr


def _blueprint(dim: int, robots: bool = False) -> Any:
    import rerun.blueprint as rrb

    spatial = rrb.Spatial2DView if dim == 2 else rrb.Spatial3DView
    extra = [rrb.TimeSeriesView(origin="/robots/pose_age", name="pose age (s)")] if robots else []
    return rrb.Blueprint(
        rrb.Horizontal(
            spatial(origin="/swarm", name="swarm"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/metrics", name="tracking error"),
                rrb.TimeSeriesView(origin="/safety", name="closest approach"),
                rrb.TimeSeriesView(origin="/epoch/edges", name="links per epoch"),
                rrb.TimeSeriesView(origin="/epoch/rate", name="convergence rate"),
                *extra,
                rrb.TextLogView(origin="/events", name="events"),
                row_shares=[3, 2, 2, 2, *[2] * len(extra), 3],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class RunRecorder:
    """Write one run to ``path`` (an .rrd). Use as a context manager; ``close`` writes the footer.

    dim: 2 or 3; leaders: indices drawn as leaders; flush_every: seconds of wall time between
    flushes to disk; live: also stream to a served or running viewer (``url`` is then where to
    look); frame: (origin, size) of `recording_frame` (default: the origin and unit size);
    body: the agents' body kind ("unicycle": heading arrows, "quadrotor": attitude transforms,
    from the attitudes `log_frame` is given); robots: agent id → the (pose, command) topics of
    the robot it flies (``[run] robots``: a pose-age panel, and ``robots/agents`` says who flies
    what).
    """

    def __init__(self, path: str | Path, dim: int, leaders: Sequence[int] = (),
                 recording_id: str | None = None, flush_every: float = 1.0,
                 live: LiveView | None = None,
                 frame: tuple[np.ndarray, float] | None = None, body: str = "single",
                 robots: Mapping[int, tuple[str, str]] | None = None) -> None:
        rr = _rr()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.dim = int(dim)
        self.body = body
        self.leaders = frozenset(int(i) for i in leaders)
        self.flush_every = flush_every
        self._last_flush = time.monotonic()
        self._rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        self.url: str | None = None
        self.reach = ""  # served: where the URL opens from (`LiveView.reach`)
        self.robots = dict(robots or {})
        self._open_sinks(live or LiveView())
        self._points = rr.Points2D if self.dim == 2 else rr.Points3D
        self._strips = rr.LineStrips2D if self.dim == 2 else rr.LineStrips3D
        self._closed = False
        self._epoch: tuple[float, float, float] | None = None  # number, edges, rate
        self._cleared: set[str] = set()  # link entities whose last frame logged no strip
        origin, self.size = frame if frame is not None else (np.zeros(self.dim), 1.0)
        self.origin = np.asarray(origin, dtype=float)
        self._rec.log("coordinates", rr.AnyValues(origin=self.origin, size=float(self.size)),
                      static=True)
        self._rec.log("metrics/tracking_error", rr.SeriesLines(names="tracking error"), static=True)
        self._rec.log("metrics/log10_tracking_error", rr.SeriesLines(names="log10 error"),
                      static=True)
        self._rec.log("safety/closest_approach", rr.SeriesLines(names="closest approach"),
                      static=True)
        if self.robots:
            self._log_robots()

    def _log_robots(self) -> None:
        """Static: ``robots/agents``, a table of which agent flies which robot's topics, and a
        series name per ``robots/pose_age/<i>``."""
        rr = _rr()
        rows = "\n".join(f"| {i} | `{pose}` | `{command}` |"
                         for i, (pose, command) in sorted(self.robots.items()))
        self._rec.log("robots/agents", rr.TextDocument(
            "Agents flying external bodies over ROS 2 (PoseStamped in, Twist out):\n\n"
            "| agent | pose | command |\n|---|---|---|\n" + rows, media_type="text/markdown"),
            static=True)
        for i in self.robots:
            self._rec.log(f"robots/pose_age/{i}", rr.SeriesLines(names=f"robot {i}"), static=True)

    def _open_sinks(self, live: LiveView) -> None:
        rr = _rr()
        sinks: list[Any] = [rr.FileSink(str(self.path))]
        if live.serve:
            from rigidswarm.orchestrator.launch import free_port

            grpc_port = live.grpc_port or free_port()
            web_port = live.web_port or free_port()
            try:
                sinks.append(rr.RelayServerSink(bind_ip=live.bind, port=grpc_port))
            except Exception as exc:
                raise UserError(f"cannot serve gRPC on port {grpc_port} ({exc}): choose another "
                                "--grpc-port, or leave it out for a free one") from None
            self.url = viewer_url(live.public_host, web_port, grpc_port)
            self.reach = live.reach(web_port, grpc_port)
        elif live.connect is not None:
            sinks.append(rr.GrpcSink(live.connect))
            self.url = live.connect
        self._rec.set_sinks(*sinks, default_blueprint=_blueprint(self.dim, bool(self.robots)))
        if live.serve:
            try:
                rr.serve_web_viewer(bind_ip=live.bind, web_port=web_port, open_browser=False)
            except Exception as exc:
                self._rec.disconnect()
                raise UserError(f"cannot serve the web viewer on port {web_port} ({exc}): choose "
                                "another --web-port, or leave it out for a free one") from None

    # --- context manager ---
    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Flush and write the footer (idempotent)."""
        if not self._closed:
            self._closed = True
            self._rec.flush()
            self._rec.disconnect()

    def flush(self) -> None:
        """Flush to disk when ``flush_every`` seconds have passed since the last flush."""
        now = time.monotonic()
        if now - self._last_flush >= self.flush_every:
            self._rec.flush()
            self._last_flush = now

    # --- logging ---
    def _time(self, step: int, t: float) -> None:
        self._rec.set_time("step", sequence=int(step))
        self._rec.set_time("sim_time", duration=float(t))

    def set_leaders(self, leaders: Sequence[int]) -> None:
        self.leaders = frozenset(int(i) for i in leaders)

    def log_frame(self, step: int, t: float, positions: np.ndarray, agents: Sequence[int],
                  active: Sequence[tuple[int, int, float]] | None = (),
                  failed: Sequence[Edge] = (), target: np.ndarray | None = None,
                  error: float | None = None,
                  attitudes: Mapping[int, Sequence[float]] | None = None,
                  closest: float | None = None) -> None:
        """One snapshot: positions (N, D) indexed by agent id (rows of absent agents unused),
        ``agents`` the ids to draw, ``active`` the links (i, j, ω_ij) in use (None: not logged
        on this frame, the viewer keeps the last ones: a swarm of thousands of agents), ``failed``
        links that are down, ``target`` (N, D) target positions, ``error`` the tracking error,
        ``attitudes`` the bodies' unit quaternions (w, x, y, z) by agent id (`_log_bodies`),
        ``closest`` the smallest distance between two agents."""
        rr = _rr()
        self._time(step, t)
        agents = [int(i) for i in agents]
        pos = np.asarray(positions, dtype=float) - self.origin
        size = self.size
        is_leader = [i in self.leaders for i in agents]
        self._rec.log("swarm/agents", self._points(
            pos[agents] if agents else np.zeros((0, self.dim)),
            labels=[f"L{i}" if lead else str(i) for i, lead in zip(agents, is_leader, strict=True)],
            colors=[LEADER if lead else FOLLOWER for lead in is_leader],
            radii=[(0.09 if lead else 0.06) * size for lead in is_leader],
            show_labels=True,
        ))
        if target is not None:
            tgt = np.asarray(target, dtype=float) - self.origin
            self._rec.log("swarm/target", self._points(
                tgt[agents] if agents else np.zeros((0, self.dim)), colors=[TARGET] * len(agents),
                radii=[0.04 * size] * len(agents),
            ))
        shown = set(agents)
        for name, keep in (("positive", lambda w: w > 0), ("negative", lambda w: w < 0)):
            if active is None:
                break
            strips = [[pos[i], pos[j]] for i, j, w in active if keep(w) and {i, j} <= shown]
            widths = [(0.01 + 0.04 * min(abs(w), 1.0)) * size for i, j, w in active
                      if keep(w) and {i, j} <= shown]
            color = POSITIVE if name == "positive" else NEGATIVE
            self._log_strips(f"swarm/edges/{name}", strips, colors=[color] * len(strips),
                             radii=widths)
        down = [(i, j) for i, j in failed if {i, j} <= shown]
        self._log_strips("swarm/edges/failed", [[pos[i], pos[j]] for i, j in down],
                         colors=[FAILED] * len(down), radii=[0.015 * size] * len(down),
                         labels=[f"{i}-{j} down" for i, j in down])
        if attitudes:
            self._log_bodies(pos, [i for i in agents if i in attitudes], attitudes)
        if error is not None and np.isfinite(error):
            self._rec.log("metrics/tracking_error", rr.Scalars(float(error)))
            self._rec.log("metrics/log10_tracking_error",
                          rr.Scalars(float(np.log10(max(error, 1e-16)))))
        if closest is not None and np.isfinite(closest):
            self._rec.log("safety/closest_approach", rr.Scalars(float(closest)))
        self._log_epoch_scalars()
        self.flush()

    def _log_strips(self, entity: str, strips: list, **style: Any) -> None:
        """Log ``strips`` at ``entity``; none again after none is not logged (the viewer shows
        the latest: nothing), which spares most frames their failed and negative links."""
        if strips or entity not in self._cleared:
            self._rec.log(entity, self._strips(strips, **style))
        if strips:
            self._cleared.discard(entity)
        else:
            self._cleared.add(entity)

    def _log_bodies(self, pos: np.ndarray, ids: list[int],
                    attitudes: Mapping[int, Sequence[float]]) -> None:
        """Unicycles: an arrow of 0.15 · size along each heading θ = atan2(2(wz + xy),
        1 − 2(y² + z²)) (the quaternion's yaw). Quadrotors: ``swarm/bodies/<i>``, a transform
        to the body frame (position; attitude, Rerun's quaternion order x, y, z, w) with its
        axes drawn (0.1 · size); a 2-D formation at z = 0."""
        rr = _rr()
        if self.body == "unicycle" and self.dim == 2:
            q = np.array([attitudes[i] for i in ids], dtype=float).reshape(-1, 4)
            yaw = np.arctan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]),
                             1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2))
            self._rec.log("swarm/headings", rr.Arrows2D(
                origins=pos[ids] if ids else np.zeros((0, 2)),
                vectors=0.15 * self.size * np.column_stack([np.cos(yaw), np.sin(yaw)]),
                colors=[FOLLOWER] * len(ids)))
        elif self.body == "quadrotor":
            for i in ids:
                w, x, y, z = attitudes[i]
                p3 = np.zeros(3)
                p3[: self.dim] = pos[i]
                self._rec.log(f"swarm/bodies/{i}", rr.Transform3D(
                    translation=p3, quaternion=rr.Quaternion(xyzw=[x, y, z, w])),
                    rr.TransformAxes3D(axis_length=0.1 * self.size))

    def _log_epoch_scalars(self) -> None:
        # Logged with every frame so that the plots are step functions, not ramps between epochs.
        if self._epoch is not None:
            rr = _rr()
            for name, value in zip(("number", "edges", "rate"), self._epoch, strict=True):
                self._rec.log(f"epoch/{name}", rr.Scalars(value))

    def log_epoch(self, step: int, t: float, epoch: int, n_edges: int, rate: float,
                  text: str) -> None:
        """A new weight epoch: its number, edge count and convergence rate, and an event."""
        self._time(step, t)
        self._epoch = (float(epoch), float(n_edges), float(rate))
        self._log_epoch_scalars()
        self.log_event(step, t, text)

    def log_pose_ages(self, step: int, t: float, ages: Mapping[int, float]) -> None:
        """Robot id → its newest pose age (s, `robot_view.pose_age`) at step ``step``."""
        rr = _rr()
        self._time(step, t)
        for i, age in ages.items():
            self._rec.log(f"robots/pose_age/{i}", rr.Scalars(float(age)))

    def log_event(self, step: int, t: float, text: str, level: str = "INFO") -> None:
        rr = _rr()
        self._time(step, t)
        self._rec.log("events", rr.TextLog(text, level=level if level in LEVELS else "INFO"))
        self.flush()


# --- reading back -----------------------------------------------------------------------------


@dataclass(frozen=True)
class RrdContents:
    """What an .rrd holds: rows per entity, the event texts, and the columns of each entity
    (lists of per-row values, component name → list)."""

    rows: dict[str, int]
    events: list[str]
    columns: dict[str, dict[str, list[Any]]] = field(default_factory=dict)

    def column(self, entity: str, component: str) -> list[Any]:
        return self.columns.get(entity, {}).get(component, [])


def rrd_contents(path: str | Path) -> RrdContents:
    """Read every chunk of the first recording in ``path`` (also files without a footer, as a
    killed recorder leaves them)."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    columns: dict[str, dict[str, list[Any]]] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer" on an interrupted file is expected
        reader = RrdReader(str(path))
        for chunk in reader.stream():
            entity = chunk.entity_path
            rows[entity] = rows.get(entity, 0) + chunk.num_rows
            batch = chunk.to_record_batch()
            cols = columns.setdefault(entity, {})
            for name in batch.schema.names:
                col = batch.column(name)
                if pa.types.is_timestamp(col.type) or pa.types.is_duration(col.type):
                    col = col.cast(pa.int64())  # nanoseconds
                cols.setdefault(name, []).extend(col.to_pylist())
    events = [t for row in columns.get("/events", {}).get("TextLog:text", []) for t in row or []]
    return RrdContents(rows=rows, events=events, columns=columns)


def rerun_cli() -> str:
    """Path of the ``rerun`` CLI shipped in the rerun-sdk wheel (next to this interpreter)."""
    local = Path(sys.executable).with_name("rerun")
    return str(local) if local.exists() else (shutil.which("rerun") or "rerun")


def verify_rrd(path: str | Path, timeout: float = 60.0) -> tuple[bool, str]:
    """Run ``rerun rrd verify PATH``; returns (ok, output)."""
    proc = subprocess.run([rerun_cli(), "rrd", "verify", str(path)], capture_output=True,
                          text=True, timeout=timeout)
    return proc.returncode == 0, (proc.stdout + proc.stderr).strip()
