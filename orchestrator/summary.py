"""What a run did, as data (`RunHistory`), as ``summary.json`` and as PNG figures.

Convergence: the run has converged when the final tracking error δ is below ``tol`` (1e-3 times
the formation's extent, `tolerance_for`: 1e-3 for the unit polygons, so that the verdict does not
depend on the unit of the coordinates) and that error covers every agent of the epoch (none of
them never heard from). After each event at time t_e, the time to converge is t* − t_e where t*
is the first sample time ≥ t_e from which δ stays below ``tol`` until the next disturbance — a
fault or the start of the leaders' maneuver — (None if it never does); epochs, deaths and joins
are responses, they do not end the window. The end of the maneuver is an event of its own.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rigidswarm.model.formations import formation_extent
from rigidswarm.model.stress import StressDesign

TOL = 1e-3  # relative to the formation's extent, see `tolerance_for`


def tolerance_for(positions: np.ndarray) -> float:
    """The run's tolerance on δ: TOL · max_i ‖p_i − p̄‖ (the extent of the target P). δ is in the
    unit of the coordinates, so a fixed 1e-3 would call a swarm a micrometre across converged
    before it moved, and one kilometres across never.

    >>> tolerance_for(np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0], [2.0, 2.0]]))  # extent √2
    0.0014142135623730952
    """
    return TOL * formation_extent(positions)


@dataclass(frozen=True)
class Event:
    t: float
    step: int
    kind: str  # fault | epoch | death | join | refusal | exit | stop
    text: str


@dataclass(frozen=True)
class EpochRecord:
    """One weights epoch as seen by the recorder; ``rate`` is λ_min(Ω_ff) with leaders, else
    λ_{D+2}, of the design over the epoch's agents."""

    epoch: int
    t: float
    step: int
    agents: tuple[int, ...]
    n_edges: int
    n_positive: int
    n_negative: int
    rate: float
    convergence_ratio: float
    valid: bool
    removed_links: tuple[tuple[int, int], ...]
    added_links: tuple[tuple[int, int], ...]
    rate_before: float | None = None  # the previous epoch's rate (None for the first)
    leaders: tuple[int, ...] = ()
    promoted: tuple[int, ...] = ()  # leaders that were followers in the previous epoch


@dataclass
class LinkStats:
    """Counts for one undirected link, summed over its two directions (from health reports):
    ``sent`` = frames the senders numbered (the span of their seq), ``received`` accepted,
    ``dropped`` rejected; ``faulted``: frames that arrived while a cut, loss or burst was on
    the link (from the agents' exit reports, 0 without them), of which a loss p drops ~p."""

    sent: int = 0
    received: int = 0
    dropped: int = 0
    faulted: int = 0


@dataclass
class RunHistory:
    """Everything `summarise` needs; filled by the monitor while the run goes."""

    dt: float
    duration: float
    tol: float = TOL
    steps: list[int] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    errors: list[float] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    epochs: list[EpochRecord] = field(default_factory=list)
    designs: list[StressDesign] = field(default_factory=list)  # per epoch, over all N agents
    links: dict[tuple[int, int], LinkStats] = field(default_factory=dict)
    exits: dict[str, int | None] = field(default_factory=dict)
    interrupted: bool = False
    maneuver: tuple[float, float] | None = None  # (start, end) of the leaders' maneuver
    # agents of the epoch that never reported a position: the frames' errors do not cover them
    never_heard: tuple[int, ...] = ()
    stopped_early: str = ""  # why the run stopped before its duration (every agent exited, …)
    unstable: dict[str, float] | None = None  # where the error grew (`growth_problem`), if it did
    # the closest approach over every frame: distance, pair, t and step (`add_closest`)
    closest: dict[str, Any] | None = None

    def add_closest(self, step: int, t: float, distance: float, pair: tuple[int, int]) -> None:
        """A frame's closest pair; kept when it is the closest so far."""
        if self.closest is None or distance < self.closest["distance"]:
            self.closest = {"distance": float(distance), "pair": list(pair), "t": float(t),
                            "step": int(step)}

    def add_error(self, step: int, t: float, error: float) -> bool:
        """Record δ at step k; True when this sample is the first to show growth
        (`growth_problem`: then ``unstable`` says where)."""
        self.steps.append(int(step))
        self.times.append(float(t))
        self.errors.append(float(error))
        if self.unstable is not None or not growth_problem(self.errors[0], error, self.tol):
            return False
        self.unstable = {"t": float(t), "step": int(step), "error": float(error),
                         "initial_error": self.errors[0], "factor": GROWTH_FACTOR}
        return True


GROWTH_FACTOR = 10.0  # δ beyond this many times max(δ(0), the formation's extent): diverging


def growth_problem(initial: float, error: float, tol: float, factor: float = GROWTH_FACTOR
                   ) -> bool:
    """Whether δ = ``error`` shows a diverging swarm: δ > factor·max(δ(0), extent), or not
    finite; extent = tol/`TOL` (the formation's, `tolerance_for`).

    A stable loop's δ stays within a constant of δ(0) (it decays; faults and maneuvers add
    transients, a maneuver's lag below the formation's size), an unstable one (a delay beyond
    the margin, `model.delay`) grows geometrically and crosses any such bound.

    >>> growth_problem(1.0, 5.0, 1e-3), growth_problem(1.0, 11.0, 1e-3)
    (False, True)
    """
    return not math.isfinite(error) or error > factor * max(initial, tol / TOL)


def time_to_converge(times: np.ndarray, errors: np.ndarray, start: float, end: float,
                     tol: float) -> float | None:
    """t* − start for the first t* in [start, end) from which errors stay < tol up to end."""
    mask = (times >= start) & (times < end)
    ts, es = times[mask], errors[mask]
    if len(ts) == 0 or es[-1] >= tol:
        return None
    above = np.nonzero(es >= tol)[0]
    first = 0 if len(above) == 0 else int(above[-1]) + 1
    return float(ts[first] - start)


DECAY_WINDOW = 0.25  # decay_rate_at_end is fitted over this last fraction of the run


def decay_rate(times: np.ndarray, errors: np.ndarray, fraction: float = DECAY_WINDOW
               ) -> float | None:
    """−d ln δ/dt fitted (least squares) over the last ``fraction`` of the run's time span:
    > 0 while the error still falls, ≈ 0 when it stalls; None with fewer than 5 samples."""
    ok = np.isfinite(errors) & (errors > 0)
    t, e = times[ok], errors[ok]
    if len(t) < 5:
        return None
    tail = t >= t[-1] - fraction * (t[-1] - t[0])
    if tail.sum() < 5:
        tail = np.arange(len(t)) >= len(t) - 5
    return float(-np.polyfit(t[tail], np.log(e[tail]), 1)[0])


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def summarise(h: RunHistory) -> dict[str, Any]:
    """The content of ``summary.json``."""
    times, errors = np.asarray(h.times), np.asarray(h.errors)
    final = float(errors[-1]) if len(errors) else math.nan
    marks = [(e.t, e.kind, e.text) for e in h.events
             if e.kind in ("fault", "epoch", "death", "join")]
    # Disturbances end a window: faults, and the leaders starting to move (tracking lags then).
    ends = sorted(e.t for e in h.events if e.kind == "fault")
    if h.maneuver is not None:
        ends = sorted([*ends, h.maneuver[0]])
        marks.append((h.maneuver[1], "maneuver", f"t = {h.maneuver[1]:g}: maneuver ends"))
    after = []
    for t, kind, text in sorted(marks, key=lambda m: m[0]):
        # Until the next disturbance: epochs, deaths and joins are the swarm's responses.
        end = min((te for te in ends if te > t), default=math.inf)
        ttc = time_to_converge(times, errors, t, end, h.tol) if len(times) else None
        after.append({"t": t, "kind": kind, "event": text, "time_to_converge": ttc})
    start_ttc = time_to_converge(times, errors, 0.0, ends[0] if ends else math.inf,
                                 h.tol) if len(times) else None
    return {
        # a run cut short did not hold the formation to its end, whatever its last error
        "converged": bool(len(errors) > 0 and final < h.tol and not h.never_heard
                          and not h.stopped_early),
        "tolerance": h.tol,
        "interrupted": h.interrupted,
        "final_tracking_error": _finite(final),
        "max_tracking_error": _finite(float(np.nanmax(errors))) if len(errors) else None,
        "final_time": float(times[-1]) if len(times) else None,
        "agents_never_heard": list(h.never_heard),
        "stopped_early": h.stopped_early or None,
        "unstable": h.unstable,
        "closest_approach": h.closest,
        "decay_rate_at_end": _finite(decay_rate(times, errors)),
        "samples": len(errors),
        "time_to_converge_from_start": start_ttc,
        "after_events": after,
        "epochs": [asdict(e) for e in h.epochs],
        "links": {f"{i}-{j}": asdict(s) for (i, j), s in sorted(h.links.items())},
        "exits": h.exits,
        "events": [asdict(e) for e in h.events],
    }


def write_summary(h: RunHistory, out: Path, extra: dict[str, Any] | None = None) -> Path:
    """``out/summary.json``: `summarise` of ``h`` with the entries of ``extra`` added."""
    path = Path(out) / "summary.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**summarise(h), **(extra or {})}, indent=1, default=_json_default))
    return path


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


EVENT_COLOURS = {"fault": "#d62728", "epoch": "#2ca02c", "death": "#000000", "join": "#9467bd",
                 "unstable": "#e377c2", "jump": "#ff7f0e"}
TABLE_ROWS = 30  # events listed under error.png; the rest are in summary.json


def _shorten(text: str, width: int) -> str:
    return text if len(text) <= width else text[:width - 1] + "…"


def event_label(e: Event, epochs: list[EpochRecord], width: int = 34) -> str:
    """A short label for an event: "epoch 1: −9 links, rate 0.008" (links removed and added
    against the previous epoch), a fault without its "t = …:" prefix, other texts cut to
    ``width`` characters."""
    if e.kind == "epoch":
        rec = next((r for r in epochs if r.step == e.step and r.t == e.t), None)
        if rec is not None:
            diff = " ".join(([f"−{len(rec.removed_links)}"] if rec.removed_links else []) +
                            ([f"+{len(rec.added_links)}"] if rec.added_links else []))
            return f"epoch {rec.epoch}: {diff or rec.n_edges} links, rate {rec.rate:.3g}"
    text = e.text.split(": ", 1)[1] if e.kind == "fault" and e.text.startswith("t = ") else e.text
    return _shorten(text, width)


def plot_error(h: RunHistory, path: Path, title: str = "") -> Path:
    """Write `error_figure` to ``path``."""
    from rigidswarm.designer.plot import save_figure

    return save_figure(error_figure(h, title), path, dpi=120)


def error_figure(h: RunHistory, title: str = "") -> Any:
    """Tracking error δ(t) on a log scale with the events as numbered vertical lines, each with
    a short label inside the axes (faults from the top, responses from the bottom; a label that
    would overlap the previous one on its side shows only its number), and a table of the
    numbered events under the plot."""
    from rigidswarm.designer.plot import pyplot

    plt = pyplot()
    marked = sorted((e for e in h.events if e.kind in EVENT_COLOURS), key=lambda e: e.t)
    listed = marked[:TABLE_ROWS]
    table_h = 0.2 * (len(listed) + 1 + (len(marked) > TABLE_ROWS)) + 0.2 if marked else 0.0
    fig = plt.figure(figsize=(9.5, 4 + table_h))
    grid = fig.add_gridspec(2 if marked else 1, 1, height_ratios=[4, table_h] if marked else [1])
    ax = fig.add_subplot(grid[0])
    if h.times:
        ax.semilogy(h.times, np.maximum(h.errors, 1e-16), color="#1f77b4", lw=1.4,
                    label="tracking error δ")
    ax.axhline(h.tol, color="grey", ls=":", lw=1, label=f"tolerance {h.tol:g}")
    if h.maneuver is not None:
        ax.axvspan(*h.maneuver, color="#ff7f0e", alpha=0.12, label="leaders' maneuver")
    t_end = max([*h.times, *(e.t for e in marked), h.duration if math.isfinite(h.duration) else 0.0,
                 1e-9])
    ax.set_xlim(0.0, 1.02 * t_end)
    gap = 0.02 * t_end  # closer than this, two labels on one side would overlap
    last = {True: -math.inf, False: -math.inf}
    crowd = {True: 0, False: 0}  # numbers stacked since the last full label
    rows = []
    seen = set()
    for k, e in enumerate(marked, start=1):
        colour = EVENT_COLOURS[e.kind]
        ax.axvline(e.t, color=colour, ls="--", lw=0.9, alpha=0.8,
                   label=e.kind if e.kind not in seen else None)
        seen.add(e.kind)
        top = e.kind == "fault"  # faults labelled from the top, responses from the bottom
        if e.t - last[top] >= gap:
            last[top], crowd[top] = e.t, 0
            ax.text(e.t, 0.98 if top else 0.02, f"{k}  {event_label(e, h.epochs)}",
                    transform=ax.get_xaxis_transform(), rotation=90, fontsize=6,
                    va="top" if top else "bottom", ha="left" if e.t < gap else "right",
                    color=colour, clip_on=True)
        else:  # crowded: only the number, stacked mid-height clear of the long labels
            crowd[top] += 1
            ax.text(e.t, 0.5 + (0.08 if top else -0.08) * crowd[top], str(k), fontsize=6,
                    transform=ax.get_xaxis_transform(), ha="left", va="center", color=colour,
                    clip_on=True, bbox={"boxstyle": "round,pad=0.15", "fc": "white",
                                        "ec": colour, "lw": 0.5})
        if k <= TABLE_ROWS:
            rows.append([str(k), f"{e.t:.1f}", e.kind, _shorten(e.text, 80)])
    ax.set_xlabel("simulated time t (s)")
    ax.set_ylabel("δ")
    ax.set_title(title or "tracking error", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # clear of the labels
    if marked:
        tab = fig.add_subplot(grid[1])
        tab.axis("off")
        if len(marked) > TABLE_ROWS:
            rows.append(["…", "", "", f"{len(marked) - TABLE_ROWS} more events in summary.json"])
        table = tab.table(cellText=rows, colLabels=["#", "t (s)", "kind", "event"],
                          colWidths=[0.05, 0.09, 0.08, 0.78], cellLoc="left", loc="upper center")
        table.auto_set_font_size(False)
        table.set_fontsize(7)
    return fig


def plot_epochs(h: RunHistory, path: Path) -> Path:
    """Write `epochs_figure` to ``path``."""
    from rigidswarm.designer.plot import save_figure

    return save_figure(epochs_figure(h), path, dpi=110)


def epochs_figure(h: RunHistory) -> Any:
    """The graph of each epoch side by side, in 3-D for 3-D formations (sign of ω by colour,
    |ω| by width; links the epoch dropped dashed grey, agents it lost crossed)."""
    from rigidswarm.designer.plot import coords, draw_graph, pyplot

    plt = pyplot()
    k = max(1, len(h.designs))
    dim = h.designs[0].formation.dim if h.designs else 2
    fig, axes = plt.subplots(1, k, figsize=(3.6 * k, 3.8), squeeze=False,
                             subplot_kw={"projection": "3d"} if dim == 3 else None)
    for ax, design, rec in zip(axes[0], h.designs, h.epochs, strict=False):
        changes = ", ".join(([f"−{len(rec.removed_links)} links"] if rec.removed_links else []) +
                            ([f"+{len(rec.added_links)}"] if rec.added_links else []))
        draw_graph(ax, design, title=f"epoch {rec.epoch} (t = {rec.t:.1f} s): {rec.n_edges} "
                   f"links, rate {rec.rate:.3g}" + (f"\n{changes}" if changes else ""))
        pos = design.formation.positions
        for i, j in rec.removed_links:  # links this epoch dropped: dashed grey
            ax.plot(*coords(ax, pos[[i, j]]), color="grey", ls="--", lw=1.2, zorder=0)
        gone = [i for i in range(design.formation.n) if i not in rec.agents]
        if gone:
            ax.scatter(*coords(ax, pos[gone]), marker="x", s=160, c="black", zorder=4)
    if not h.designs:
        axes[0][0].axis("off")
    return fig
