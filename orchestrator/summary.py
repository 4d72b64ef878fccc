"""What a run did, as data (`RunHistory`), as ``summary.json`` and as PNG figures.

Convergence: the run has converged when the final tracking error δ is below ``tol`` (1e-3 by
default). After each event at time t_e, the time to converge is t* − t_e where t* is the first
sample time ≥ t_e from which δ stays below ``tol`` until the next disturbance — a fault or the
start of the leaders' maneuver — (None if it never does); epochs, deaths and joins are
responses, they do not end the window. The end of the maneuver is an event of its own.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rigidswarm.model.stress import StressDesign

TOL = 1e-3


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


@dataclass
class LinkStats:
    """Counts for one undirected link, summed over its two directions (from health reports):
    ``sent`` = samples the senders' rates imply, ``received`` accepted, ``dropped`` rejected."""

    sent: int = 0
    received: int = 0
    dropped: int = 0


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

    def add_error(self, step: int, t: float, error: float) -> None:
        self.steps.append(int(step))
        self.times.append(float(t))
        self.errors.append(float(error))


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
        "converged": bool(len(errors) > 0 and final < h.tol),
        "tolerance": h.tol,
        "interrupted": h.interrupted,
        "final_tracking_error": _finite(final),
        "max_tracking_error": _finite(float(np.nanmax(errors))) if len(errors) else None,
        "final_time": float(times[-1]) if len(times) else None,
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


EVENT_COLOURS = {"fault": "#d62728", "epoch": "#2ca02c", "death": "#000000", "join": "#9467bd"}


def plot_error(h: RunHistory, path: Path, title: str = "") -> Path:
    """Tracking error δ(t) on a log scale with the events as vertical lines."""
    from rigidswarm.designer.plot import pyplot, save_figure

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    if h.times:
        ax.semilogy(h.times, np.maximum(h.errors, 1e-16), color="#1f77b4", lw=1.4,
                    label="tracking error δ")
    ax.axhline(h.tol, color="grey", ls=":", lw=1, label=f"tolerance {h.tol:g}")
    if h.maneuver is not None:
        ax.axvspan(*h.maneuver, color="#ff7f0e", alpha=0.12, label="leaders' maneuver")
    seen = set()
    for e in h.events:
        if e.kind not in EVENT_COLOURS:
            continue
        ax.axvline(e.t, color=EVENT_COLOURS[e.kind], ls="--", lw=0.9, alpha=0.8,
                   label=e.kind if e.kind not in seen else None)
        seen.add(e.kind)
        top = e.kind == "fault"  # faults labelled from the top, responses from the bottom
        ax.annotate(e.text, (e.t, 0.99 if top else 0.01), xycoords=("data", "axes fraction"),
                    rotation=90, fontsize=6, va="top" if top else "bottom", ha="right",
                    color=EVENT_COLOURS[e.kind])
    ax.set_xlabel("simulated time t (s)")
    ax.set_ylabel("δ")
    ax.set_title(title or "tracking error", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper right")
    return save_figure(fig, path, dpi=120)


def plot_epochs(h: RunHistory, path: Path) -> Path:
    """The graph of each epoch side by side (sign of ω by colour, |ω| by width; links the
    epoch dropped dashed grey, agents it lost crossed)."""
    from rigidswarm.designer.plot import draw_graph, pyplot, save_figure

    plt = pyplot()
    k = max(1, len(h.designs))
    fig, axes = plt.subplots(1, k, figsize=(3.6 * k, 3.8), squeeze=False)
    for ax, design, rec in zip(axes[0], h.designs, h.epochs, strict=False):
        removed = ", ".join(f"{i}-{j}" for i, j in rec.removed_links)
        draw_graph(ax, design, title=f"epoch {rec.epoch} (t = {rec.t:.1f} s): {rec.n_edges} "
                   f"edges, rate {rec.rate:.3f}" + (f"\nremoved {removed}" if removed else ""))
        pos = design.formation.positions
        for i, j in rec.removed_links:  # links this epoch dropped: dashed grey
            ax.plot([pos[i, 0], pos[j, 0]], [pos[i, 1], pos[j, 1]], color="grey", ls="--",
                    lw=1.2, zorder=0)
        gone = [i for i in range(design.formation.n) if i not in rec.agents]
        if gone:
            ax.scatter(pos[gone, 0], pos[gone, 1], marker="x", s=160, c="black", zorder=4)
    if not h.designs:
        axes[0][0].axis("off")
    return save_figure(fig, path, dpi=110)
