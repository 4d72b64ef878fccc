"""The designer service: one process per swarm that owns the stress design and heals it.

It serves, over Zenoh (keys in `wire.keys`):

- ``design`` (queryable): a `DesignRequest` (configuration, leaders, method, parameters,
  excluded links, optional candidate set) → a `DesignReply` with a StressDesign dict, or an
  error text. Methods: P1 (any candidate set) and the baselines of `QUERY_BASELINES`. A bad
  request gets an error reply and is counted; the service never crashes. Queries are solved in
  a worker thread (`designer.queries`), so a long solve stops neither heals nor SIGTERM.
- ``weights`` (publisher + queryable): the swarm's current `Weights` with an epoch number; late
  joiners query it, running agents receive each new epoch.

and it watches ``alive/*`` (liveliness tokens), ``health/*`` and ``faults``:

- a link (i, j) is *dead* when both ends report it stale for longer than ``stale_after``
  seconds, or when a ``cut`` of it is reported on ``faults``. A dead link's term
  ω_ij (e_i − e_j)(e_i − e_j)ᵀ is missing from every agent's sum, so Ω is no longer the designed
  stress (P stops being an equilibrium and, if ω_ij > 0, Ω can become indefinite). The service
  re-designs without the dead links and publishes epoch k+1: by default with the fewest
  changes (`designer.healing`: keep every surviving link, re-weight them, add links only when
  they must), or by P1 from scratch on K_N minus the dead links (``redesign_mode = "scratch"``).
- a link declared dead by staleness comes back (`HoldDown`): agents keep hearing their former
  neighbours and report those links in their health; once both ends of a dead link have
  reported it fresh for a hold-down time (which doubles each time the same link
  dies again, so a link that is really gone does not flap), it is a candidate again and the
  service re-designs: after any transient fault it returns to the best design it can make.
- the current epoch is re-announced every ``announce_s`` seconds, so an agent that missed one
  (a flood on ``weights``) catches up; a foreign epoch seen on ``weights`` (a forged one, or
  a dead designer's) makes the service continue its count above it. So does an agent's health
  report on a newer epoch (this service was restarted without ``--first-epoch``); then the
  agents with no liveliness token are designed out (they died before it came).
- an agent whose token disappears is removed: the formation is re-designed over the remaining
  agents (same ids). When the remaining leaders no longer affinely span ℝ^D (leader–follower
  needs Ω_ff ≻ 0), followers are promoted to leader (`designer.healing.promote_leader`: the one
  leaving the largest λ_min(Ω_ff)); they fly the maneuver from the new epoch. When too few
  agents remain for a stress (N < D + 2), the service logs so and keeps the last epoch. A
  token that comes back re-joins its agent.

The healing logic (`SwarmDesigner`, `LinkWatch`) is pure; `run_service` is the Zenoh shell.
"""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from rigidswarm.designer.healing import (
    follower_floor_of,
    heal_design,
    lift_design,
    promote_leader,
    sub_formation,
    support_rate,
)
from rigidswarm.designer.p1 import design_sparse_stress
from rigidswarm.designer.problem import AUTO_CLUSTER_N, GAMMA_AUTO, DesignError, DesignParams
from rigidswarm.model.formations import (
    Formation,
    FormationError,
    affine_rank,
    normalised_configuration,
)
from rigidswarm.model.stress import StressDesign, check_stress, design_from_weights
from rigidswarm.wire.edges import Edge, normalise_edge

METHODS: dict[str, Callable[..., StressDesign]] = {"p1": design_sparse_stress}
PARAM_KEYS = ("alpha", "beta", "gamma", "polish", "prune_tol", "solver_path", "objective",
              "gamma_ff", "max_range", "gamma_fraction")
# Keys a cluster query takes (`designer.cluster.design_multicluster`).
CLUSTER_KEYS = ("alpha", "beta", "gamma", "gamma_fraction", "max_range")
# Other methods a design query may ask for (`designer.compare.run_method`, NAME or NAME:ARG),
# on the complete graph and without parameters. The exact Xiao branch-and-bound is left out:
# it can run for many seconds and the service solves queries one at a time (designer.queries).
QUERY_BASELINES = ("reweighted", "lin", "zhao", "yang", "xiao-published")


def _method(name: str) -> Callable[..., StressDesign]:
    if name not in METHODS:
        raise DesignError(f"unknown design method {name!r}; use one of "
                          f"{', '.join((*METHODS, 'cluster', *QUERY_BASELINES))}")
    return METHODS[name]


def design_request(positions: Any, leaders: Sequence[int], method: str, params: dict[str, Any],
                   excluded: Sequence[Edge] = (), candidates: Sequence[Edge] | None = None,
                   name: str = "request") -> StressDesign:
    """Answer a design query: solve ``method`` on ``positions`` with the candidate links
    (complete graph by default) minus ``excluded``; a baseline of `QUERY_BASELINES` runs on the
    complete graph. ``max_range``, ``gamma_fraction`` or ``gamma = "auto"`` in ``params`` give the
    restricted design of `rigidswarm design` (`designer.api.design`); ``method = "cluster"`` the
    multicluster design (`CLUSTER_KEYS`). Raises FormationError/DesignError with a message for
    the requester."""
    formation = Formation(name or "request", np.asarray(positions, dtype=float), tuple(leaders))
    if method.partition(":")[0] in QUERY_BASELINES:
        if params or excluded or candidates is not None:
            raise DesignError(f"method {method!r} takes no parameters and no candidate links; "
                              "use method 'p1' for those")
        from rigidswarm.designer.compare import parse_method, run_method

        return run_method(formation, parse_method(method))
    unknown = sorted(set(params) - set(PARAM_KEYS))
    if unknown:
        raise DesignError(f"unknown design parameter(s) {unknown}; allowed: {list(PARAM_KEYS)}")
    n = formation.n
    pool = candidates if candidates is not None else itertools.combinations(range(n), 2)
    drop = {normalise_edge(i, j) for i, j in excluded}
    cand = [normalise_edge(i, j) for i, j in pool if normalise_edge(i, j) not in drop]
    restricted = candidates is not None or bool(drop)
    solve = None if method == "cluster" else _method(method)  # an unknown one raises here
    if solve is None:
        extra = sorted(set(params) - set(CLUSTER_KEYS))
        if restricted or extra:
            raise DesignError(f"method 'cluster' takes {list(CLUSTER_KEYS)} and no candidate or "
                              f"excluded links (got {extra or 'links'}); use method 'p1' for those")
        from rigidswarm.designer.cluster import design_multicluster

        return design_multicluster(formation, **params)
    if "max_range" in params or "gamma_fraction" in params or params.get("gamma") == GAMMA_AUTO:
        # within a radio range and/or γ from γ_max: the restricted design of `rigidswarm design`
        from rigidswarm.designer.api import design

        return design(formation, **params, **({"candidates": cand} if restricted else {}))
    return solve(formation, candidates=cand if restricted else None, **params)


def current_configuration(target: np.ndarray, reported: dict[int, Any]) -> np.ndarray | None:
    """The affine image A P + b of the target P that best fits the reported positions z_i
    (least squares of [p_i 1] X ≈ z_i over the reporters): where the formation is now, for every
    agent. None unless the reporters affinely span ℝ^D. A stress of P is one of A P + b, so
    this frame only decides which links are within radio range."""
    ids = sorted(reported)
    if affine_rank(target[ids]) < target.shape[1] + 1:
        return None
    unit = normalised_configuration(target)  # the same affine images, without an offset's round-off
    x, *_ = np.linalg.lstsq(np.c_[unit[ids], np.ones(len(ids))],
                            np.array([reported[i] for i in ids], dtype=float), rcond=None)
    return np.c_[unit, np.ones(len(unit))] @ x


def design_over(formation: Formation, agents: Sequence[int], dead_links: set[Edge],
                params: DesignParams, max_range: float | None = None,
                frames: Sequence[np.ndarray] = ()) -> StressDesign:
    """P1 on the sub-formation of ``agents`` (global ids kept) without ``dead_links``.

    The sub-configuration P_S (rows ``agents``) with the leaders that remain is designed on
    K_S minus the dead links (and, with ``max_range``, minus the links longer than it in any
    of the configurations ``frames``, default P); its edges are mapped back to global ids, so the
    result is an N×N stress with zero rows for absent agents. γ = "auto" (or a range) designs
    at a fraction of γ_max (`designer.candidates.design_restricted`); so does a fixed γ that
    the links left without the dead ones cannot reach (γ_max below it). Raises
    DesignError/FormationError saying why not.
    """
    agents = sorted(int(i) for i in agents)
    sub = sub_formation(formation, agents)
    if sub.leaders and not sub.leaders_span():
        raise DesignError(
            f"the remaining leaders {[agents[k] for k in sub.leaders]} no longer affinely span "
            f"R^{sub.dim}, so the followers' target is not unique (needs {sub.dim + 1} leaders "
            "in general position)")
    dead = {(a, b) for a, b in itertools.combinations(range(len(agents)), 2)
            if (agents[a], agents[b]) in dead_links}
    configurations = [np.asarray(f)[agents] for f in frames or [formation.positions]]
    if max_range is None and params.gamma != GAMMA_AUTO:
        cand = [(a, b) for a, b in itertools.combinations(range(len(agents)), 2)
                if (a, b) not in dead]
        try:
            design = _method(params.method)(sub, candidates=cand, **params.kwargs())
        except DesignError:
            if not dead:
                raise
            # The links left may carry valid stresses only below the fixed γ: a heal at a
            # fraction of their γ_max beats keeping an epoch that needs a dead link.
            design = design_in_range(sub, configurations, dead, None,
                                     replace(params, gamma=GAMMA_AUTO))
    else:
        design = design_in_range(sub, configurations, dead, max_range, params)
    return lift_design(formation, agents, design, {"excluded": sorted(dead_links)})


def design_in_range(sub: Formation, frames: Sequence[np.ndarray], dead: set[Edge],
                    max_range: float | None, params: DesignParams) -> StressDesign:
    """`design_restricted` on the links of ``sub`` not ``dead`` and, with ``max_range``, no
    longer than it in any configuration of ``frames`` (rows as ``sub``); when no valid stress
    exists there, the error gives the smallest range that would admit one in them."""
    from rigidswarm.designer.candidates import design_restricted
    from rigidswarm.designer.range import pair_lengths, range_up, smallest_range

    pairs, _ = pair_lengths(sub.positions)
    longest = dict(zip(pairs, np.max([pair_lengths(f)[1] for f in frames], axis=0), strict=True))
    cand = [e for e in pairs if e not in dead and (max_range is None or longest[e] <= max_range)]
    try:
        return design_restricted(sub, candidates=cand, alpha=params.alpha, beta=params.beta,
                                 gamma=params.gamma, gamma_fraction=params.gamma_fraction,
                                 objective=params.objective, gamma_ff=params.gamma_ff)
    except DesignError as exc:
        if max_range is None or "no valid stress" not in str(exc):
            raise
        v = smallest_range(sub.positions, sorted(dead), beta=params.beta, frames=frames)
        hint = ("no range admits one without the dead links" if v.smallest_range is None else
                f"the smallest range that admits one now is {range_up(v.smallest_range)}")
        raise DesignError(f"no valid stress within R = {max_range:g} where the swarm is and "
                          f"is going ({exc}); {hint}") from None


@dataclass
class LinkWatch:
    """Per-link staleness from both ends' health reports.

    ``since[(i, j)][r]`` is when reporter r ∈ {i, j} first reported the link stale in its
    current run of stale reports; a fresh report clears it. `dead` gives the links whose two ends
    have both been reporting stale for at least ``stale_after`` seconds.
    """

    stale_after: float
    since: dict[Edge, dict[int, float]] = field(default_factory=dict)

    def report(self, reporter: int, stale: dict[int, bool], now: float) -> None:
        for j, is_stale in stale.items():
            link = normalise_edge(reporter, j)
            ends = self.since.setdefault(link, {})
            if is_stale:
                ends.setdefault(reporter, now)
            else:
                ends.pop(reporter, None)

    def dead(self, now: float) -> set[Edge]:
        return {link for link, ends in self.since.items()
                if len(ends) == 2 and now - max(ends.values()) >= self.stale_after}

    def forget(self, links: set[Edge]) -> None:
        for link in links:
            self.since.pop(link, None)


@dataclass
class HoldDown:
    """When links declared dead by staleness may come back.

    ``fresh_since[(link, r)]``: since when end r has reported the link fresh (agents keep
    hearing their former neighbours and report those links too). A dead link (i, j) is due
    back when it has been dead for its hold-down h and both i and j have heard each other for
    h; h starts at ``base`` and doubles (up to ``cap``) each time the same link dies again.
    """

    base: float
    cap: float = 60.0
    fresh_since: dict[tuple[Edge, int], float] = field(default_factory=dict)
    dead_at: dict[Edge, float] = field(default_factory=dict)
    hold: dict[Edge, float] = field(default_factory=dict)

    def report(self, reporter: int, stale: dict[int, bool], now: float) -> None:
        for j, is_stale in stale.items():
            key = (normalise_edge(reporter, j), reporter)
            if is_stale:
                self.fresh_since.pop(key, None)
            else:
                self.fresh_since.setdefault(key, now)

    def died(self, link: Edge, now: float) -> None:
        self.hold[link] = min(self.cap, 2.0 * self.hold[link]) if link in self.hold else self.base
        self.dead_at[link] = now

    def due(self, now: float) -> set[Edge]:
        """The links whose hold-down is over (and forgets them as dead)."""
        out = set()
        for link, t in self.dead_at.items():
            h = self.hold[link]
            if now - t >= h and all(now - self.fresh_since.get((link, e), now) >= h
                                    for e in link):
                out.add(link)
        for link in out:
            del self.dead_at[link]
        return out


@dataclass(frozen=True)
class Epoch:
    number: int
    design: StressDesign
    agents: tuple[int, ...]
    dead_links: tuple[Edge, ...]
    reason: str


class SwarmDesigner:
    """The swarm's design state: which agents are in, which links are dead, the current epoch.

    `update` re-designs when the set of agents or dead links changed; a refusal (no valid design
    for what is left) keeps the current epoch and returns the reason in ``self.refusal``.
    """

    def __init__(self, formation: Formation, params: DesignParams, redesign: bool = True,
                 max_range: float | None = None, mode: str = "minimal") -> None:
        self.formation = formation
        self.params = params
        self.redesign = redesign
        self.max_range = max_range  # radio range: re-designs use no link longer, where it is now
        self.reported: dict[int, Any] = {}  # latest position each agent reported in health
        self.destination: np.ndarray | None = None  # where the maneuver ends: A_K P + b_K
        self.mode = mode  # `designer.problem.REDESIGN_MODES`
        self.leaders: list[int] = list(formation.leaders)  # the original ones, then promotions
        self.agents: set[int] = set(range(formation.n))
        self.dead_links: set[Edge] = set()
        self.epoch: Epoch | None = None
        self.first: Epoch | None = None  # the epoch `start` made: the design to return to
        self.refusal: str = ""
        self._pending: list[str] = []

    def start(self, design: StressDesign | None = None, number: int = 0,
              dead_links: Sequence[Edge] = (), gone: Sequence[int] = ()) -> Epoch:
        """The first epoch (0 unless continuing a count, e.g. a restarted designer): the given
        design, or a fresh one of the formation without ``dead_links`` (links cut meanwhile)
        and without the agents ``gone`` meanwhile (back when their token is; all of them
        when no design holds the others, as the designer before kept its epoch then)."""
        self.dead_links = {normalise_edge(i, j) for i, j in dead_links}
        if design is None and gone:
            self.agents -= set(gone)
            try:
                design = self._design_afresh()
            except (DesignError, FormationError):
                self.agents = set(range(self.formation.n))
        design = design or self._design_afresh()
        self.epoch = Epoch(number, design, tuple(sorted(self.agents)),
                           tuple(sorted(self.dead_links)), "initial design")
        self.first = self.epoch
        return self.epoch

    @property
    def clustered(self) -> bool:
        """Cluster design (`designer.cluster`, also within a radio range and with γ = "auto"):
        asked for, or P1 asked for a large swarm."""
        return self.params.method == "cluster" or (
            self.params.method == "p1" and self.formation.n > AUTO_CLUSTER_N)

    def _design_afresh(self, formation: Formation | None = None) -> StressDesign:
        formation = formation or self.formation
        if not self.clustered:
            return design_over(formation, sorted(self.agents), self.dead_links, self.params,
                               self.max_range, self._frames())
        from rigidswarm.designer.cluster import design_multicluster

        # one process: forking beside the service's open Zenoh session would hang
        return design_multicluster(formation, agents=sorted(self.agents),
                                   excluded=self.dead_links, workers=1, alpha=self.params.alpha,
                                   beta=self.params.beta, gamma=self.params.gamma,
                                   gamma_fraction=self.params.gamma_fraction,
                                   max_range=self.max_range, frames=self._frames())

    def _frames(self) -> list[np.ndarray]:
        """`range_frames` once there is an epoch (before: P), for designs within a range."""
        return self.range_frames() if self.epoch is not None and self.max_range is not None \
            else []

    def _stress(self, formation: Formation) -> StressDesign:
        """Cluster designs heal locally (only the clusters a change touches); a cover that no
        longer holds, and P1, design afresh (on ``formation``)."""
        assert self.epoch is not None
        if self.clustered and "clusters" in self.epoch.design.extra:
            from rigidswarm.designer.cluster import heal

            try:
                return heal(formation, self.epoch.design, sorted(self.agents), self.dead_links,
                            self._frames())
            except DesignError:
                pass
        return self._design_afresh(formation)

    def link_dead(self, link: Edge, why: str) -> None:
        link = (min(link), max(link))
        if link not in self.dead_links:
            self.dead_links.add(link)
            self._pending.append(f"link {link[0]}-{link[1]} dead ({why})")

    def link_restored(self, link: Edge, why: str = "restored") -> None:
        """A restored link becomes a candidate again: re-design with it."""
        link = (min(link), max(link))
        if link in self.dead_links:
            self.dead_links.discard(link)
            self._pending.append(f"link {link[0]}-{link[1]} back ({why})")

    def agent_left(self, i: int) -> None:
        if i in self.agents:
            self.agents.discard(i)
            self._pending.append(f"agent {i} gone")

    def agent_joined(self, i: int) -> None:
        if 0 <= i < self.formation.n and i not in self.agents:
            self.agents.add(i)
            self._pending.append(f"agent {i} back")

    def configuration_now(self) -> np.ndarray | None:
        """`current_configuration` of the present agents' reports (None: not enough yet)."""
        return current_configuration(self.formation.positions, {
            i: z for i, z in self.reported.items() if i in self.agents})

    def range_frames(self) -> list[np.ndarray]:
        """Where link lengths count for the range: the configuration the swarm is in now
        (else P) and where the maneuver ends."""
        now = self.configuration_now()
        frames = [self.formation.positions if now is None else now]
        return frames + ([] if self.destination is None else [self.destination])

    def check_range(self) -> None:
        """Mark dead the designed links longer than the range where the swarm is now: the
        radios are about to drop them (they flicker near R before both ends go stale)."""
        if self.max_range is None or self.epoch is None:
            return
        for link, length in self.beyond_range(self.epoch.design.edges).items():
            if link not in self.dead_links:
                self.link_dead(link, f"{length:.3g} long where the swarm is, beyond the range "
                               f"R = {self.max_range:g}")

    def beyond_range(self, links: Sequence[Edge]) -> dict[Edge, float]:
        """Those of ``links`` longer than the range where the swarm is now, with their length
        (none without a range or before the reports span ℝ^D)."""
        now = None if self.max_range is None else self.configuration_now()
        if now is None:
            return {}
        lengths = {(i, j): float(np.linalg.norm(now[i] - now[j])) for i, j in links}
        return {link: d for link, d in lengths.items() if not d <= self.max_range}

    def _uses(self, epoch: Epoch) -> bool:
        """Does the current epoch depend on something that changed (a link it uses died, an
        agent came or went, a link it had to avoid is back)?"""
        edges = set(epoch.design.edges)
        return bool(edges & self.dead_links) or set(epoch.agents) != self.agents \
            or bool(set(epoch.dead_links) - self.dead_links)

    def update(self) -> Epoch | None:
        """Re-design if needed; the new epoch, or None (nothing to do, disabled, or refused)."""
        if not self._pending or self.epoch is None:
            return None
        reason = "; ".join(self._pending)
        self._pending = []
        if not self._uses(self.epoch):
            return None
        if not self.redesign:
            self.refusal = f"{reason}: re-design disabled, keeping epoch {self.epoch.number}"
            return None
        try:
            design, promoted = self._redesign()
        except (DesignError, FormationError) as exc:
            self.refusal = f"{reason}: cannot re-design ({exc}); keeping epoch {self.epoch.number}"
            return None
        self.refusal = ""
        healing = design.extra.get("healing")
        if healing:
            reason += (f" [healed {len(healing['clusters'])} cluster(s), "
                       f"{healing['agents_redesigned']} agents, {healing['redesign_s']:.2f} s; "
                       f"links +{healing['links_added']} -{healing['links_removed']} "
                       f"~{healing['links_reweighted']}]")
        if promoted:
            reason += f"; promoted {', '.join(map(str, promoted))} to leader"
        self.epoch = Epoch(self.epoch.number + 1, design, tuple(sorted(self.agents)),
                           tuple(sorted(self.dead_links)), reason)
        return self.epoch

    def _redesign(self) -> tuple[StressDesign, list[int]]:
        """The stress over the present agents (minimal change or from scratch, as ``mode``
        says) and the followers promoted to leader so that the leaders span ℝ^D again."""
        agents = sorted(self.agents)
        dim = self.formation.dim
        if len(agents) < dim + 2:
            raise DesignError(
                f"only {len(agents)} agents remain: a stress for affine formation control in "
                f"R^{dim} needs at least {dim + 2} agents ({dim + 1} of them leaders to carry a "
                "maneuver)")
        # Designed with the leaders that remain when they still span ℝ^D (so the objective
        # "auto" stays leader-aware, as in epoch 0); without leaders when they need a promotion.
        present = self.formation.with_leaders(tuple(g for g in self.leaders if g in self.agents))
        base = present if present.leaders and sub_formation(present, agents).leaders_span() \
            else self.formation.with_leaders(())
        # Everything is back as it was at the start (a cut-off site re-joined): its design,
        # without a solve (P1 over the whole swarm takes a minute at N = 60 on a busy machine).
        first = self.first
        design = first.design if first is not None and self.max_range is None and \
            self.agents == set(first.agents) and self.dead_links == set(first.dead_links) \
            else None
        # From scratch when only dead links came back (return to the best design), within a
        # radio range or with γ = "auto" (the heal's new links and its floor γ/β are those of
        # the plain P1), and for cluster designs (they heal by cluster).
        assert self.epoch is not None
        changed = bool(set(self.epoch.design.edges) & self.dead_links) \
            or set(self.epoch.agents) != self.agents
        if design is None and self.mode == "minimal" and changed and self.max_range is None \
                and self.params.gamma != GAMMA_AUTO and not self.clustered:
            try:
                previous = self.epoch.design
                design = heal_design(base, agents, self.dead_links, previous.edges, self.params,
                                     previous.extra.get("sub_metrics", previous.metrics.to_dict())
                                     ["convergence_ratio"], follower_floor_of(previous))
            except DesignError as exc:
                _log(f"minimal-change re-design failed ({exc}); re-designing from scratch")
        if design is None:
            design = self._stress(base)
        promoted = []
        if self.formation.leaders:
            index = {g: k for k, g in enumerate(agents)}
            omega = design.omega[np.ix_(agents, agents)]
            local_leaders = [index[g] for g in self.leaders if g in index]
            while (f := promote_leader(omega, base.positions[agents], local_leaders)) is not None:
                local_leaders.append(f)
                promoted.append(agents[f])
            self.leaders += promoted
        final = self.formation.with_leaders(tuple(g for g in self.leaders if g in set(agents)))
        if final.leaders and not final.leaders_span():
            raise DesignError(f"the remaining agents {agents} cannot hold leaders that affinely "
                              f"span R^{dim}")
        # Re-package with the leaders, so that the metrics hold λ_min(Ω_ff).
        index = {g: k for k, g in enumerate(agents)}
        local = design_from_weights(
            sub_formation(final, agents), [(index[i], index[j]) for i, j in design.edges],
            design.weights, method=design.method, params=design.params,
            solve_time_s=design.solve_time_s, solver=design.solver, normalise=False,
            extra=design.extra)
        return lift_design(final, agents, local, {"promoted": promoted}), promoted


# --- the Zenoh shell ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ServiceConfig:
    swarm: str
    formation: Formation
    params: DesignParams = field(default_factory=DesignParams)
    redesign: bool = True
    redesign_mode: str = "minimal"  # `designer.problem.REDESIGN_MODES`
    stale_after: float = 0.5
    max_range: float | None = None  # every design uses links no longer (where the swarm is)
    maneuver: dict[str, Any] | None = None
    gain: float | None = None
    dt: float | None = None
    sync_margin_steps: int | None = None  # sync mode: switch this many steps after the latest
    initial: StressDesign | None = None
    first_epoch: int = 0
    dead_links: tuple[Edge, ...] = ()  # links known to be cut at start (a restarted designer)
    gone_agents: tuple[int, ...] = ()  # agents known gone at start (a restarted designer)
    parent_pid: int | None = None  # stop when this process is gone (no orphan designer)
    poll_s: float = 0.005
    announce_s: float = 1.0  # re-publish the current epoch this often (late or flooded agents)
    hold_down: float = 3.0  # a stale-dead link is a candidate again after this (doubling)


LIVELINESS_S = 1.0  # after this long the liveliness history (every token up) has come
TOKEN_GRACE_S = 0.5  # a client's own router link is known lost this long after its tokens go


@dataclass
class TokensGone:
    """Agents whose liveliness token went, for a designer that is a Zenoh client: a DELETE is
    weighed TOKEN_GRACE_S later. If by then the designer has no router (a router restart), the
    token went with its own link, not with the agent: the agents not back LIVELINESS_S after
    it reconnects have left; the others never did."""

    pending: dict[int, float] = field(default_factory=dict)  # agent -> when its token went
    offline: set[int] = field(default_factory=set)  # tokens that went with the router link
    reconnected_at: float | None = None

    def vanished(self, agent: int, now: float) -> None:
        self.pending[agent] = now

    def left(self, now: float, online: Callable[[], bool], live: set[int]) -> list[int]:
        """The agents known to have left by ``now`` (``online()``: has the designer a router;
        ``live``: the agents whose token is up); logs a router lost and found."""
        gone: list[int] = []
        if self.pending and now - min(self.pending.values()) >= TOKEN_GRACE_S:
            up = online()
            if not up and not self.offline:
                _log("lost the router: the agents' tokens went with it; not re-designing "
                     "until it is back")
            for i in [i for i, t in self.pending.items() if now - t >= TOKEN_GRACE_S]:
                del self.pending[i]
                if i in live:  # back already
                    continue
                if up:
                    gone.append(i)
                else:
                    self.offline.add(i)
        if self.offline and online():
            self.reconnected_at = now if self.reconnected_at is None else self.reconnected_at
            if now - self.reconnected_at >= LIVELINESS_S:
                if missing := sorted(self.offline - live):
                    _log(f"router back; agents {missing} did not come back with it")
                gone += missing
                self.offline.clear()
                self.reconnected_at = None
        return gone


def _log(text: str) -> None:
    from rigidswarm.wire.session import log

    log("designer", text)


def weights_message(cfg: ServiceConfig, epoch: Epoch, switch_step: int | None,
                    t_start: float | None = None) -> Any:
    from rigidswarm.wire.messages import Weights

    d = epoch.design
    return Weights(
        epoch=epoch.number, n=cfg.formation.n, dim=cfg.formation.dim,
        edges=tuple((i, j, float(w)) for (i, j), w in zip(d.edges, d.weights, strict=True)),
        leaders=tuple(i for i in d.formation.leaders if i in epoch.agents),
        positions=tuple(tuple(float(x) for x in p) for p in cfg.formation.positions),
        maneuver=cfg.maneuver, gain=cfg.gain, dt=cfg.dt, switch_step=switch_step,
        t_start=t_start, name=cfg.formation.name, method=d.method,
    )


def publishable(design: StressDesign, formation: Formation) -> StressDesign:
    """``design`` as the next epoch of a swarm flying ``formation``, or a DesignError: it must be
    a valid stress of that formation with its leaders (one of an affine image of it is). A design
    for another configuration of the same N, or an invalid one (the printed ``xiao-published``),
    would steer the agents off their target."""
    if design.formation.n != formation.n:
        raise DesignError(f"cannot publish a design for N = {design.formation.n} to a swarm of "
                          f"N = {formation.n}")
    verdict = check_stress(design.omega, formation.positions, design.edges, formation.leaders)
    if not verdict.valid:
        raise DesignError(f"cannot publish this design: for the swarm's formation it is no valid "
                          f"stress ({verdict.explain()}); design for the swarm's own configuration")
    return replace(design, formation=formation)


def run_service(cfg: ServiceConfig, zopts: Any, stop: Any) -> int:
    """Serve until ``stop`` (a threading.Event) is set. Returns 0."""
    import zenoh

    from rigidswarm.designer.queries import DesignQueries, design_reply
    from rigidswarm.wire import keys
    from rigidswarm.wire.codec import WireError
    from rigidswarm.wire.messages import DesignReply, Fault, Health, Weights
    from rigidswarm.wire.ordering import epoch_plausible
    from rigidswarm.wire.session import open_session

    state = SwarmDesigner(cfg.formation, cfg.params, cfg.redesign, cfg.max_range,
                          cfg.redesign_mode)
    if cfg.maneuver and cfg.max_range is not None:
        from rigidswarm.model.maneuver import Maneuver

        state.destination = Maneuver.from_dict(cfg.maneuver).target(cfg.formation.positions,
                                                                    float("inf"))
    epoch = state.start(cfg.initial, cfg.first_epoch, cfg.dead_links, cfg.gone_agents)
    if set(epoch.agents) & set(cfg.gone_agents):
        _log(f"agents {list(cfg.gone_agents)} are gone, but no design holds the others: "
             "designing over every agent")
    if cfg.redesign and cfg.redesign_mode == "minimal":
        # Run the heal's rate SDP once now (its imports take seconds on a busy machine), not at
        # the first heal; before any queryable is declared, so that no query waits on it.
        support_rate(cfg.formation.positions, epoch.design.edges)
    m = epoch.design.metrics
    _log(f"epoch {epoch.number}: {m.n_edges} edges, rate {_rate(epoch.design, epoch.agents):.4f} "
         f"({cfg.formation.name}, N = {cfg.formation.n})")
    watch = LinkWatch(cfg.stale_after)
    hold = HoldDown(cfg.hold_down)
    steps: dict[int, int] = {}  # the latest step each agent reported in its health
    # Async: each agent's maneuver origin (health.t0); their median is announced as the weights'
    # t_start, so that an agent restarted mid-run resumes the maneuver where the swarm is.
    origins: dict[int, float] = {}
    seen_alive: set[int] = set()
    live: set[int] = set()  # agents whose token is up now
    tokens_gone = TokensGone()  # a router restart is not every agent leaving
    resume_above: int | None = None  # an agent's health showed this epoch, newer than ours
    bad = 0
    current = weights_message(cfg, epoch, None)
    last_edges, last_rate = epoch.design.edges, _rate(epoch.design, epoch.agents)

    with open_session(zopts, name="designer", stop=stop) as session:
        token = session.liveliness().declare_token(keys.alive(cfg.swarm, "designer"))
        pub = session.declare_publisher(keys.weights(cfg.swarm))
        wq = session.declare_queryable(keys.weights(cfg.swarm), zenoh.handlers.FifoChannel(256))
        dq = session.declare_queryable(keys.design(cfg.swarm), zenoh.handlers.FifoChannel(64))
        health = session.declare_subscriber(keys.health_all(cfg.swarm),
                                            zenoh.handlers.FifoChannel(4096))
        faults = session.declare_subscriber(keys.faults(cfg.swarm), zenoh.handlers.FifoChannel(256))
        alive = session.liveliness().declare_subscriber(
            keys.alive_all(cfg.swarm), zenoh.handlers.FifoChannel(1024), history=True)
        others = session.declare_subscriber(keys.weights(cfg.swarm), zenoh.handlers.RingChannel(16))
        pub.put(current.encode())
        announced = time.monotonic()
        _log("ready")
        t_ready = time.monotonic()

        def publish(new: Epoch) -> None:
            nonlocal current, announced, last_edges, last_rate
            switch = None
            if cfg.sync_margin_steps is not None and steps:
                # The median: one forged health report must not move the switch step.
                switch = int(np.median(list(steps.values()))) + 1 + cfg.sync_margin_steps
            current = weights_message(cfg, new, switch, current.t_start)
            pub.put(current.encode())
            announced = time.monotonic()
            d = new.design
            rate = _rate(d, new.agents)
            added = sorted(set(d.edges) - set(last_edges))
            removed = sorted(set(last_edges) - set(d.edges))
            _log(f"epoch {new.number}: {d.n_edges} edges (removed {removed}, added {added}), rate "
                 f"{last_rate:.4f} -> {rate:.4f}, agents {list(new.agents)}, leaders "
                 f"{list(d.formation.leaders)}, dead links {list(new.dead_links)} ({new.reason})")
            last_edges, last_rate = d.edges, rate

        def continue_above(foreign: int, why: str) -> None:
            """Agents may fly ``foreign``, an epoch this designer did not make: re-publish the
            current design above it, or they would ignore every epoch of ours up to it."""
            assert state.epoch is not None
            _log(f"{why}: re-publishing epoch {state.epoch.number} as {foreign + 1}")
            state.epoch = replace(state.epoch, number=foreign + 1,
                                  reason=f"continuing above foreign epoch {foreign}")
            publish(state.epoch)

        def adopt(design: StressDesign) -> int:
            """A published design query for this swarm's full configuration."""
            assert state.epoch is not None
            new = Epoch(state.epoch.number + 1, publishable(design, cfg.formation),
                        tuple(range(cfg.formation.n)), (), "published by a design query")
            state.epoch = new
            publish(new)
            return new.number

        def answer(q: Any, reply: DesignReply) -> None:
            nonlocal bad
            if not reply.ok:
                bad += 1
                _log(f"design query refused ({bad} so far): {reply.error}")
            q.reply(keys.design(cfg.swarm), reply.encode())
            q.drop()  # the query ends here, not when the last reference to it goes

        # Solved off this loop (designer.queries): heals, weights queries and SIGTERM go on.
        queries = DesignQueries(lambda r: design_request(r.positions, r.leaders, r.method, r.params,
                                                         r.excluded, r.candidates, r.name))
        while not stop.is_set():
            busy = False
            while (q := wq.try_recv()) is not None:
                busy = True
                q.reply(keys.weights(cfg.swarm), current.encode())
            while (q := dq.try_recv()) is not None:
                busy = True
                reply = queries.submit(q, None if q.payload is None else q.payload.to_bytes())
                if reply is not None:  # bad, or too many queued: refused at once
                    answer(q, reply)
            for q, req, out in queries.finished():
                busy = True
                answer(q, out if isinstance(out, DesignReply) else design_reply(req, out, adopt))
            now = time.monotonic()
            while (s := health.try_recv()) is not None:
                busy = True
                try:
                    h = Health.decode(s.payload.to_bytes(), cfg.formation.n,
                                      keys.last_id(str(s.key_expr)), cfg.formation.dim)
                except WireError:
                    bad += 1
                    continue
                steps[h.id] = h.step
                if epoch_plausible(h.epoch, max(current.epoch, resume_above or 0)):
                    resume_above = h.epoch  # the swarm flew under a designer before this one
                if h.t_start is not None and h.id not in origins:
                    origins[h.id] = h.t_start
                    current = replace(current, t_start=float(np.median(list(origins.values()))))
                state.reported[h.id] = h.position
                stale = {lk.neighbour: lk.stale for lk in h.links}
                watch.report(h.id, stale, now)
                hold.report(h.id, stale, now)
            while (s := others.try_recv()) is not None:
                try:
                    w = Weights.decode(s.payload.to_bytes(), cfg.formation.n)
                except WireError:
                    bad += 1
                    continue
                if epoch_plausible(w.epoch, current.epoch) and state.epoch is not None:
                    continue_above(w.epoch, f"foreign epoch {w.epoch} on weights")
            while (s := faults.try_recv()) is not None:
                busy = True
                try:
                    f = Fault.decode(s.payload.to_bytes(), cfg.formation.n)
                except WireError:
                    bad += 1
                    continue
                if f.action == "cut":
                    for link in f.links:
                        state.link_dead(link, "cut reported")
                elif f.action == "restore":
                    for link in f.links:
                        state.link_restored(link)
                        watch.forget({link})
            while (s := alive.try_recv()) is not None:
                busy = True
                i = keys.last_id(str(s.key_expr))
                if i is None or i >= cfg.formation.n:
                    continue
                if s.kind == zenoh.SampleKind.DELETE:
                    live.discard(i)
                    if i in seen_alive and zopts.mode == "client":
                        tokens_gone.vanished(i, now)
                    elif i in seen_alive:
                        state.agent_left(i)
                else:
                    live.add(i)
                    if i not in seen_alive:
                        seen_alive.add(i)
                    state.agent_joined(i)
            for i in tokens_gone.left(now, lambda: bool(session.info.routers_zid()), live):
                state.agent_left(i)
            if resume_above is not None and now - t_ready >= LIVELINESS_S and state.epoch is not None:
                # Restarted by hand (no --first-epoch): the agents fly an epoch of a designer
                # before us, and those without a token (the history has come by now) died
                # before we came: we would never see their tokens go.
                gone = sorted(state.agents - live)
                _log(f"the agents fly epoch {resume_above}, newer than ours: resuming above it"
                     f"{f' without agents {gone} (no token)' if gone else ''}")
                for i in gone:
                    state.agent_left(i)
                state.epoch = replace(state.epoch, number=resume_above)  # re-designs go above it
                new = state.update() if gone else None
                if new is not None:
                    publish(new)
                else:
                    continue_above(resume_above, f"the agents fly epoch {resume_above}")
                resume_above = None
            for link in watch.dead(now):
                if link[0] in state.agents and link[1] in state.agents \
                        and link not in state.dead_links:
                    state.link_dead(link, f"stale on both ends for {cfg.stale_after:g} s")
                    hold.died(link, now)
            before = set(state.dead_links)
            state.check_range()
            # A link dead by the range comes back as a stale-dead one does (one report of a
            # far-off position used to kill links for good), once within the range again.
            for link in state.dead_links - before:
                hold.died(link, now)
            watch.forget(state.dead_links)
            for link in hold.due(now):
                if state.beyond_range([link]):
                    hold.died(link, now)
                else:
                    state.link_restored(link, f"both ends fresh for {hold.hold[link]:g} s")
            new = state.update()
            if new is not None:
                publish(new)
            elif state.refusal:
                _log(state.refusal)
                state.refusal = ""
            if now - announced >= cfg.announce_s:
                pub.put(current.encode())
                announced = now
            if cfg.parent_pid is not None and os.getppid() != cfg.parent_pid:
                _log(f"parent {cfg.parent_pid} is gone: stopping")
                stop.set()
            if not busy:
                stop.wait(cfg.poll_s)
        for ent in (others, alive, faults, health, dq, wq, pub, token):
            ent.undeclare()
    _log(f"stopped at epoch {current.epoch}; {bad} bad messages dropped")
    if queries.open:
        # A query is still being solved in native code (Clarabel, BLAS): finalising the
        # interpreter under that thread crashed the process (SIGSEGV at exit). Everything of
        # ours is closed by now, so leave without finalising.
        _log(f"{queries.open} design query(ies) left unanswered")  # flushed, as every log line
        os._exit(0)
    return 0


def _rate(design: StressDesign, agents: Sequence[int]) -> float:
    """The convergence rate of a design over ``agents``: λ_min(Ω_ff) with leaders, λ_{D+2}
    without."""
    agents = sorted(agents)
    omega = design.omega[np.ix_(agents, agents)]
    followers = [k for k, g in enumerate(agents) if g not in set(design.formation.leaders)]
    if len(followers) < len(agents):
        return float(np.linalg.eigvalsh(omega[np.ix_(followers, followers)])[0])
    return float(np.linalg.eigvalsh(omega)[design.formation.dim + 1])
