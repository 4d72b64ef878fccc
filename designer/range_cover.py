"""A cluster cover for a radio range R (designer/cluster.py with ``max_range``): every link of
every cluster must be no longer than R, so the hierarchy's coarse clusters (representatives of
tiles far apart) cannot link at all when R holds only 10–20 neighbours.

The cover is instead made of *range balls*: cluster c is the ``size`` agents nearest a seed s_c,
and seeds are added where the cover is shallowest until every agent lies deep inside some ball,

    depth_c(i) = 1 − ‖p_i − p_{s_c}‖ / r_c   (r_c: distance to the farthest member of c),
    add a seed at argmin_i max_c depth_c(i)   until   min_i max_c depth_c(i) ≥ ``depth``.

An agent at depth ≥ ``depth`` of its ball has its neighbours within R there as well (when
r_c · (1 − depth) ≥ R), so each agent is held in at least one cluster by links within R, and
neighbouring balls share a band of width about 2·depth·r_c: overlaps of many more than D + 1
affinely independent agents, and a coupling across every border (equal tiles share only the
few agents that make them valid, so their sum converges slowly). The validity argument is the
one of designer/cluster.py (each cluster's stress PSD with rank n_c − D − 1 on links within R,
connected overlaps); `check_cover` and `check_stress` verify it on every result.

Before any SDP, `range_verdict` checks what no cover can repair: the links within R must connect
the swarm, and each agent's links within R must be able to hold it (`designer.range.holds`); it
names the shortest range that passes both (a lower bound of the range a valid stress needs).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rigidswarm.designer.range import holds, poor_agents, range_up
from rigidswarm.wire.edges import Edge

# Measured at random:300:2, R = 0.25 (13 agents within R): depth 0.2 / 0.35 / 0.5 gave 2.4 / 3.3 /
# 5.7 clusters per agent, 5.2 / 5.8 / 6.0 links per agent, λ₄/λ_max 1.1 / 1.5 / 1.9e-5 in 3.0 / 4.3 /
# 8.0 s (γ_max of all links within R: 8.3e-5).
DEFAULT_DEPTH = 0.35
DEGREE_FACTOR = 3  # ball size: this many times the mean number of agents within R, clipped:
MIN_SIZE, MAX_SIZE = 30, 40  # 20-agent balls at 13 neighbours often carry no stress within R
# (their boundary agents see too few members); P1 took 44 s on a ball of 65, 1 s on one of 39


def link_lengths(frames: Sequence[np.ndarray], edges: Sequence[Edge]) -> np.ndarray:
    """max over the configurations ``frames`` of ‖p_i − p_j‖ per link (where the swarm is and
    where it is going: a link must stay within R in all of them)."""
    ends = np.array(edges, dtype=int).reshape(-1, 2)
    return np.max([np.linalg.norm(f[ends[:, 0]] - f[ends[:, 1]], axis=1) for f in frames],
                  axis=0) if len(ends) else np.zeros(0)


def range_edges(frames: Sequence[np.ndarray], agents: Sequence[int], max_range: float,
                excluded: set[Edge] = frozenset()) -> list[Edge]:
    """The pairs of ``agents`` (global ids, i < j) within ``max_range`` in every frame, minus
    ``excluded``: a k-d tree query on the first frame, then the exact test on all of them."""
    from scipy.spatial import cKDTree

    agents = np.asarray(sorted(int(i) for i in agents), dtype=int)
    pairs = cKDTree(frames[0][agents]).query_pairs(max_range * (1 + 1e-12), output_type="ndarray")
    edges = [(int(agents[a]), int(agents[b])) for a, b in pairs]
    edges = [e for e in edges if e not in excluded]
    if not edges:
        return []
    keep = link_lengths(frames, edges) <= max_range * (1 + 1e-12)
    return sorted(e for e, k in zip(edges, keep, strict=True) if k)


def cluster_size(positions: np.ndarray, agents: Sequence[int], max_range: float) -> int:
    """Ball size: `DEGREE_FACTOR` × the mean number of agents within R, in [MIN_SIZE, MAX_SIZE]
    (and at most the swarm)."""
    from scipy.spatial import cKDTree

    pts = positions[np.asarray(agents, dtype=int)]
    counts = cKDTree(pts).query_ball_point(pts, max_range, return_length=True)
    mean = float(np.mean(counts)) - 1.0
    return int(min(len(pts), max(MIN_SIZE, min(MAX_SIZE, round(DEGREE_FACTOR * mean)))))


def ball_cover(positions: np.ndarray, agents: Sequence[int], size: int,
               depth: float = DEFAULT_DEPTH) -> list[np.ndarray]:
    """The members (sorted global ids) of the range balls of the module doc."""
    from scipy.spatial import cKDTree

    agents = np.asarray(sorted(int(i) for i in agents), dtype=int)
    pts = positions[agents]
    size = min(size, agents.size)
    tree = cKDTree(pts)
    best = np.full(agents.size, -np.inf)  # max_c depth_c(i)
    seed = int(np.argmax(np.linalg.norm(pts - pts.mean(axis=0), axis=1)))
    balls = []
    while True:
        dist, idx = tree.query(pts[seed], size)
        dist, idx = np.atleast_1d(dist), np.atleast_1d(idx)
        radius = max(float(dist[-1]), 1e-300)
        balls.append(np.sort(agents[idx]))
        best[idx] = np.maximum(best[idx], 1.0 - dist / radius)
        best[seed] = 1.0
        if best.min() >= depth or size == agents.size:
            return balls
        seed = int(np.argmin(best))


@dataclass(frozen=True)
class RangeGraphVerdict:
    """What the links within R allow before any design: the connected groups of the range
    graph, the agents whose links within R cannot hold them, and the shortest range at which
    the graph is connected and every agent is held (a lower bound of the range a stress needs)."""

    max_range: float
    groups: int
    poor: tuple[int, ...]
    floor: float

    @property
    def ok(self) -> bool:
        return self.groups == 1 and not self.poor

    def explain(self) -> str:
        """One line: what is wrong within R and the range to try."""
        why = []
        if self.groups > 1:
            why.append(f"the links within it split the swarm into {self.groups} groups that no "
                       "stress can hold together")
        if self.poor:
            named = ", ".join(map(str, self.poor[:6])) + (", …" if len(self.poor) > 6 else "")
            why.append(f"{len(self.poor)} agent(s) ({named}) have too few links within it to be "
                       "held (p_i must be an affine combination of its neighbours)")
        return (f"no valid stress within R = {self.max_range:g}: {'; '.join(why)}; raise the "
                f"range to at least {range_up(self.floor)} (connected, every agent held)")


def range_verdict(frames: Sequence[np.ndarray], agents: Sequence[int], max_range: float,
                  excluded: set[Edge] = frozenset()) -> RangeGraphVerdict:
    """`RangeGraphVerdict` of the links of ``agents`` within ``max_range`` (in all ``frames``) minus
    ``excluded``. The floor is max(longest link of a minimum spanning tree, the largest over
    agents of the distance at which its nearest neighbours first hold it)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
    from scipy.spatial.distance import pdist, squareform

    agents = sorted(int(i) for i in agents)
    index = {g: k for k, g in enumerate(agents)}
    n = len(agents)
    edges = range_edges(frames, agents, max_range, excluded)
    ij = np.array([(index[i], index[j]) for i, j in edges], dtype=int).reshape(-1, 2)
    graph = coo_matrix((np.ones(len(ij)), (ij[:, 0], ij[:, 1])), shape=(n, n))
    groups = int(connected_components(graph, directed=False)[0])
    p0 = frames[0][agents]
    poor = tuple(agents[k] for k in poor_agents(p0, [(int(a), int(b)) for a, b in ij]))
    if groups == 1 and not poor:
        return RangeGraphVerdict(max_range, groups, poor, max_range)
    dist = np.max([squareform(pdist(f[agents])) for f in frames], axis=0)
    for i, j in excluded:
        if i in index and j in index:
            dist[index[i], index[j]] = dist[index[j], index[i]] = np.inf
    finite = np.where(np.isfinite(dist), dist, 0.0)
    floor = float(minimum_spanning_tree(finite).max()) if n > 1 else 0.0
    for k in range(n):  # the nearest neighbours that first hold agent k
        order = np.argsort(dist[k], kind="stable")[1:]
        for m in range(p0.shape[1] + 1, n):
            if not np.isfinite(dist[k, order[m - 1]]):
                break
            if holds(p0, k, order[:m].tolist()):
                floor = max(floor, float(dist[k, order[m - 1]]))
                break
    return RangeGraphVerdict(max_range, groups, poor, max(floor, max_range))
