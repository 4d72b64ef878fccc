"""Figures of stress designs, in the style of the paper's Fig. 2–4 (matplotlib, Agg)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rigidswarm.model.stress import StressDesign

POSITIVE = "#1f77b4"  # ω > 0: attracting link
NEGATIVE = "#d62728"  # ω < 0: repelling link


def pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def is_3d(ax: Any) -> bool:
    """Whether ``ax`` is a matplotlib 3-D axes (``projection="3d"``)."""
    return getattr(ax, "name", "") == "3d"


def coords(ax: Any, points: np.ndarray) -> tuple[np.ndarray, ...]:
    """The columns of ``points`` (K, D) that ``ax`` draws: (x, y, z) on 3-D axes, else (x, y)."""
    pts = np.asarray(points, dtype=float)
    return tuple(pts[:, k] for k in range(3 if is_3d(ax) and pts.shape[1] == 3 else 2))


def draw_graph(ax: Any, design: StressDesign, title: str | None = None) -> None:
    """The formation with its links: colour by sign of ω, width by |ω|, leaders as squares.
    3-D formations are drawn in 3-D on 3-D axes (``projection="3d"``), otherwise in the (x, y)
    plane with z as marker shade."""
    pos = design.formation.positions
    w = np.abs(design.weights)
    wmax = float(w.max(initial=1.0)) or 1.0
    for (i, j), wij in zip(design.edges, design.weights, strict=True):
        ax.plot(
            *coords(ax, pos[[i, j]]),
            color=POSITIVE if wij > 0 else NEGATIVE,
            linewidth=0.5 + 3.0 * abs(wij) / wmax,
            alpha=0.8,
            zorder=1,
        )
    leaders = set(design.formation.leaders)
    shade = pos[:, 2] if pos.shape[1] == 3 and not is_3d(ax) else np.zeros(len(pos))
    for k, p in enumerate(pos):
        ax.scatter(
            *coords(ax, p[None]),
            s=140 if k in leaders else 90,
            marker="s" if k in leaders else "o",
            c=[[0.15 + 0.3 * (shade[k] - shade.min()) / (np.ptp(shade) or 1.0)] * 3],
            edgecolors="gold" if k in leaders else "white",
            linewidths=2,
            zorder=2,
            **({"depthshade": False} if is_3d(ax) else {}),
        )
        if is_3d(ax):
            ax.text(*p, f"   {k}", color="#1a1a6e", fontsize=8, zorder=5)
        else:
            ax.annotate(str(k), p[:2], color="white", fontsize=7, ha="center", va="center",
                        zorder=3)
    m = design.metrics
    ax.set_title(
        title
        or f"{design.method}: {m.n_edges} edges, λ$_{{D+2}}$/λ$_{{max}}$ = "
        f"{m.convergence_ratio:.3f}",
        fontsize=9,
    )
    if is_3d(ax):
        ax.set_box_aspect(tuple(np.ptp(pos, axis=0) + 1e-9))
        ax.set_axis_off()
    else:
        ax.set_aspect("equal")
        ax.axis("off")


def draw_eigenvalues(ax: Any, designs: Sequence[StressDesign], labels: Sequence[str]) -> None:
    """Normalised eigenvalues λ_k/λ_max of each design against k (the paper's Fig. 3 right)."""
    for design, label in zip(designs, labels, strict=True):
        eig = np.asarray(design.metrics.eigenvalues)
        lmax = eig[-1] if eig[-1] > 0 else 1.0
        ax.plot(np.arange(1, len(eig) + 1), eig / lmax, marker="o", markersize=4, label=label)
    if designs:
        d = designs[0].formation.dim
        ax.axvline(d + 2, color="grey", linestyle=":", linewidth=1)
        ax.text(d + 2.1, 0.02, f"λ$_{{{d + 2}}}$", color="grey", fontsize=8)
    ax.set_xlabel("k")
    ax.set_ylabel("λ$_k$ / λ$_{max}$")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def save_figure(fig: Any, path: str | Path, dpi: int = 120) -> Path:
    """Lay out, write (creating the folder) and close a matplotlib figure; a path without a
    suffix gets ``.png`` (as matplotlib would add), and the path written is returned."""
    fig.tight_layout()
    path = Path(path)
    if not path.suffix:
        path = path.with_suffix(".png")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def plot_design(design: StressDesign, path: str | Path) -> Path:
    """Write a two-panel PNG: the graph and the normalised eigenvalues."""
    plt = pyplot()
    fig, (ax_g, ax_e) = plt.subplots(1, 2, figsize=(9, 4.2), gridspec_kw={"width_ratios": [1.2, 1]})
    draw_graph(ax_g, design)
    draw_eigenvalues(ax_e, [design], [design.method])
    fig.suptitle(f"{design.formation.name} (N = {design.formation.n}, D = {design.formation.dim})")
    return save_figure(fig, path, dpi=120)
