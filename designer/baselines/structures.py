"""Graphs that the given-graph baselines (Lin et al. 2016, Zhao 2018) design a stress on.

Lin et al. and Zhao need a universally rigid graph before they can compute a stress; the paper
(Section IV) builds one with the sparse constructions of Kelly et al. (2014, "a class of
universally rigid frameworks", Grünbaum polygons) and Connelly et al. (2022). Shipped here:

- ``wheel``: the structure of the paper's code for the regular polygon (the "Grünbaum" graph of
  its Fig. 2c): a hub agent linked to every other agent plus the cycle through the others in
  angular order, 2N − 2 edges. Universally rigid for a regular (convex) polygon with the hub on
  it (verified by a PSD stress of rank N − 3 in the tests); NOT for general point sets.
- ``chords``: the polygon cycle (i, i+1) plus the chords (i, i+k) — Kelly's Grünbaum-polygon
  family; for the regular N-gon the circulant stress ω_cycle = 1,
  ω_chord = −(1 − cos θ)/(1 − cos kθ) (θ = 2π/N) is an equilibrium, and for k = 2 it is PSD of
  rank N − 3. 2N edges.
- ``connelly-xiao6``: the 10-edge structure the paper uses for Lin et al. on xiao-6 (Fig. 4,
  "a structure from Connelly et al. 2022"), as listed in the paper's published code.
- ``henneberg``: a 2-D/3-D construction for any configuration with no D+1 points on a
  hyperplane, reaching the generic lower bound DN − D(D+1)/2 + 1 (2N − 2 in 2-D). Start from
  K_{D+2} on D+2 agents with Ω = u uᵀ (u spans ker P̄ of those agents); add each further agent x
  linked to a (D+1)-clique C of the current graph, Ω ← Ω ⊕ 0 + t v vᵀ with v the affine
  dependency of {x} ∪ C (v ⊥ P̄ᵀ, v_x ≠ 0, so PSD is kept and the rank grows by one), and t > 0
  chosen to cancel one link (a, b) of C whose weight has the sign of v_a v_b — a tensegrity
  vertex addition in the spirit of Yang, Cao & Anderson (IEEE TCYB 2019, "Growing super stable
  tensegrity frameworks"). Each addition costs D links, so the count meets the bound; when no
  (agent, clique, link) triple can cancel, the agent is added with D+1 links (``surplus``
  counts these). The weights of the construction certify that the graph admits a valid stress.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from rigidswarm.designer.problem import DesignError
from rigidswarm.model.formations import Formation, augmented_configuration, normalised_configuration
from rigidswarm.model.stress import check_stress, stress_matrix
from rigidswarm.wire.edges import Edge, normalise_edge

STRUCTURES = ("wheel", "chords", "connelly-xiao6", "henneberg", "zhao-7")

# The paper's code (asil-lab/zli-sparse-urf, state-of-arts/stress_lin2016_Cauchy_xiao.mat, 0-based).
CONNELLY_XIAO6_EDGES: tuple[Edge, ...] = (
    (0, 1), (0, 2), (0, 3), (0, 4), (1, 2), (1, 3), (1, 5), (2, 4), (3, 5), (4, 5),
)
# Zhao (2018), Fig. 2 (the 7-agent maneuver example), 0-based, as in model/reference/zhao-7.json.
ZHAO7_EDGES: tuple[Edge, ...] = (
    (0, 1), (0, 2), (0, 3), (0, 4), (1, 3), (2, 4), (2, 5), (3, 4), (3, 5), (1, 6), (4, 6), (5, 6),
)


class StructureError(DesignError):
    """A structure cannot be built for this formation; the message says why and what to use."""


def _norm(edges: list[Edge] | tuple[Edge, ...]) -> tuple[Edge, ...]:
    return tuple(sorted({normalise_edge(i, j) for i, j in edges}))


def wheel_edges(positions: np.ndarray, hub: int = 0) -> tuple[Edge, ...]:
    """Hub linked to all agents plus the cycle through the others sorted by angle about their
    centroid (2N − 2 edges; the paper's polygon structure for hub = 0)."""
    pos = np.asarray(positions, dtype=float)
    others = [i for i in range(len(pos)) if i != hub]
    centre = pos[others].mean(axis=0)
    ang = np.arctan2(pos[others, 1] - centre[1], pos[others, 0] - centre[0])
    rim = [others[k] for k in np.argsort(ang, kind="stable")]
    cycle = [(rim[k], rim[(k + 1) % len(rim)]) for k in range(len(rim))]
    return _norm([(hub, j) for j in rim] + cycle)


def chord_edges(n: int, span: int = 2) -> tuple[Edge, ...]:
    """Polygon cycle (i, i+1) plus chords (i, i+span), indices mod n (Grünbaum-polygon family)."""
    if not 2 <= span <= n // 2:
        raise StructureError(f"chord span {span} must be between 2 and N/2 = {n // 2}")
    return _norm([(i, (i + 1) % n) for i in range(n)] + [(i, (i + span) % n) for i in range(n)])


@dataclass(frozen=True, eq=False)
class Construction:
    """A graph with a certificate stress on it (weights in ``edges`` order)."""

    edges: tuple[Edge, ...]
    weights: np.ndarray
    order: tuple[int, ...]  # the order in which agents were added
    surplus: int = 0  # additions that could not cancel a link (each costs one link more)


def _dependency(pbar: np.ndarray, idx: list[int]) -> np.ndarray | None:
    ns = scipy.linalg.null_space(pbar[:, idx])
    if ns.shape[1] != 1 or np.min(np.abs(ns[:, 0])) < 1e-9 * np.abs(ns[:, 0]).max():
        return None  # D+1 of these points lie on a hyperplane
    return ns[:, 0]


def _best_addition(pos: np.ndarray, pbar: np.ndarray, omega: np.ndarray, cliques: list[list[int]],
                   candidates: list[int]) -> tuple | None:
    """First (agent, clique, v, cancelled link, t) in nearest-first order; a link (a, b) of the
    clique is cancellable when ω_ab has the sign of v_a v_b (then t = ω_ab/(v_a v_b) > 0). Falls
    back to an addition without cancellation (t = 1) when no pair works."""
    fallback = None
    for x in candidates:
        near = sorted(cliques, key=lambda c: float(np.linalg.norm(pos[c] - pos[x], axis=1).sum()))
        for clique in near:
            v = _dependency(pbar, [x, *clique])
            if v is None:
                continue
            for (a, va), (b, vb) in itertools.combinations(zip(clique, v[1:], strict=True), 2):
                wab = -omega[a, b]
                if abs(wab) > 1e-12 and wab * va * vb > 0:
                    return x, clique, v, (a, b), wab / (va * vb)
            if fallback is None:
                fallback = (x, clique, v, None, 1.0 / float(np.abs(v).max()) ** 2)
    return fallback


def henneberg_construction(positions: np.ndarray) -> Construction:
    """The ``henneberg`` structure of the module doc, with its certificate stress.

    Agents are added nearest-first (to the centroid of those placed), each linked to the
    nearest (D+1)-clique with a cancellable link, so links stay short."""
    pos = np.asarray(positions, dtype=float)
    n, dim = pos.shape
    pbar = augmented_configuration(normalised_configuration(pos))  # same dependencies
    centre = pos.mean(axis=0)
    order = [int(k) for k in np.argsort(((pos - centre) ** 2).sum(axis=1), kind="stable")]
    placed = order[: dim + 2]
    u = _dependency(pbar, placed)
    if u is None:
        raise StructureError(
            "henneberg: D+1 of the first D+2 agents lie on a hyperplane; the construction needs "
            "points in general position (use the complete graph or P1 instead)"
        )
    omega = np.zeros((n, n))
    omega[np.ix_(placed, placed)] = np.outer(u, u)
    cliques = [list(c) for c in itertools.combinations(placed, dim + 1)]
    remaining = order[dim + 2 :]
    surplus = 0
    while remaining:
        cen = pos[placed].mean(axis=0)
        step = _best_addition(pos, pbar, omega, cliques, sorted(
            remaining, key=lambda k: float(((pos[k] - cen) ** 2).sum())))
        if step is None:
            raise StructureError(
                f"henneberg: none of agents {sorted(remaining)} has D+1 placed neighbours in "
                "general position (degenerate configuration); use the complete graph or P1"
            )
        x, clique, v, cut, t = step
        idx = [x, *clique]
        omega[np.ix_(idx, idx)] += t * np.outer(v, v)
        if cut is None:
            cliques += [[x, *c] for c in itertools.combinations(clique, len(clique) - 1)]
            surplus += 1  # no link could be cancelled: D+1 links instead of D
        else:
            a, b = cut
            omega[a, b] = omega[b, a] = 0.0  # exactly cancelled (round-off removed)
            cliques = [c for c in cliques if not (a in c and b in c)]
            cliques += [[x, *(k for k in clique if k != drop)] for drop in (a, b)]
        placed.append(x)
        remaining.remove(x)
    edges = [(i, j) for i in range(n) for j in range(i + 1, n) if omega[i, j] != 0.0]
    weights = np.array([-omega[i, j] for i, j in edges])
    return Construction(tuple(edges), weights, tuple(placed), surplus)


def structure_edges(formation: Formation, name: str) -> tuple[Edge, ...]:
    """The named structure for ``formation`` (see module doc and STRUCTURES)."""
    n = formation.n
    if name in ("wheel", "chords") and formation.dim != 2:
        raise StructureError(f"the {name!r} structure is 2-D; use 'henneberg' in {formation.dim}-D")
    if name == "wheel":
        return wheel_edges(formation.positions)
    if name == "chords":
        return chord_edges(n)
    if name == "connelly-xiao6":
        if n != 6:
            raise StructureError("the 'connelly-xiao6' structure is for the 6 agents of xiao-6")
        return CONNELLY_XIAO6_EDGES
    if name == "zhao-7":
        if n != 7:
            raise StructureError("the 'zhao-7' structure is Zhao's graph of the 7 agents of zhao-7")
        return ZHAO7_EDGES
    if name == "henneberg":
        return henneberg_construction(formation.positions).edges
    raise StructureError(f"unknown structure {name!r}; choose one of {', '.join(STRUCTURES)}")


def default_structure(formation: Formation) -> str:
    """The paper's structure for polygon-N / xiao-6 / zhao-7; henneberg otherwise."""
    if formation.name == "xiao-6" and formation.n == 6:
        return "connelly-xiao6"
    if formation.name == "zhao-7" and formation.n == 7:
        return "zhao-7"
    if formation.dim == 2 and is_regular_polygon(formation.positions):
        return "wheel"
    return "henneberg"


def is_regular_polygon(positions: np.ndarray, tol: float = 1e-6) -> bool:
    """Points on a circle, equally spaced, numbered in angular order (either direction)."""
    pos = np.asarray(positions, dtype=float)
    if pos.shape[1] != 2:
        return False
    rel = pos - pos.mean(axis=0)
    r = np.linalg.norm(rel, axis=1)
    if np.ptp(r) > tol * r.max():
        return False
    ang = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
    steps = np.diff(ang)
    n = len(pos)
    return bool(np.allclose(np.abs(steps), 2 * np.pi / n, atol=tol) and np.ptp(steps) < tol)


def verify_construction(formation: Formation, c: Construction) -> bool:
    """The certificate stress is valid for AFC (PSD, rank N − D − 1, equilibrium)."""
    omega = stress_matrix(formation.n, c.edges, c.weights)
    return check_stress(omega, formation.positions, c.edges).valid
