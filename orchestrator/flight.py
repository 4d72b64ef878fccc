"""``rigidswarm simulate --cut K --record run.rrd``: a flight through design epochs with the
reference simulator, at any swarm size.

At ``cut_at`` (default: the middle of the run) K links of the design die (chosen at random with
the seed); the agents fly on without them until the healed weights arrive, which the designer
computes by its local re-design (`designer.cluster.heal` for a multicluster design: only the
clusters that used a dead link; `designer.healing.heal_design` for a P1 design) and which take
effect the re-design's wall time later, rounded up to whole steps. The flight runs on the
sparse Ω of a large design (`model.flight.fly`), keeps every ``record_every``-th state, and the
recording (Rerun .rrd, `orchestrator.recorder.RunRecorder`) holds those frames: the agents, the
target A(t) P + b(t), the links of the epoch (on every `LINK_FRAMES`-th frame: 30,000 links a
frame would dominate the file), the dead links, δ(t) and the epochs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rigidswarm.orchestrator.errors import UserError
from rigidswarm.wire.edges import Edge

MAX_FRAMES = 120  # recorded states by default (decimation: every ⌈steps / MAX_FRAMES⌉-th step)
LINK_FRAMES = 10  # links are logged on every this-many-th frame


@dataclass(frozen=True)
class FlightPlan:
    """What the flight does besides flying: cut ``cut`` links at ``cut_at`` seconds (None: the
    middle of the run), record to ``record`` with ``frames`` frames."""

    cut: int
    cut_at: float | None
    record: Path | None
    frames: int = MAX_FRAMES
    seed: int = 0


def choose_cut(design: Any, k: int, seed: int) -> list[Edge]:
    """``k`` of the design's links at random (seeded), none of them between two leaders."""
    leaders = set(design.formation.leaders)
    pool = [e for e in design.edges if not set(e) <= leaders]
    if not 0 < k <= len(pool):
        raise UserError(f"--cut {k}: the design has {len(pool)} links to cut; give 1..{len(pool)}")
    rng = np.random.default_rng(seed)
    return [pool[i] for i in sorted(rng.choice(len(pool), size=k, replace=False))]


def heal(design: Any, dead: list[Edge]) -> tuple[Any, float]:
    """The design re-made without ``dead`` by the designer's local re-design, and its wall
    time in seconds."""
    from rigidswarm.designer.problem import DesignError

    t0 = time.perf_counter()
    form = design.formation
    try:
        if design.method == "cluster":
            from rigidswarm.designer.cluster import heal as heal_clusters

            healed = heal_clusters(form, design, range(form.n), dead)
        else:
            from rigidswarm.designer.healing import follower_floor_of, heal_design, rate_reference
            from rigidswarm.designer.problem import DesignParams

            # the floors the designer service holds (`heal_or_scratch`): the design's own rate
            # and, leader-aware, its followers'
            healed = heal_design(form, range(form.n), set(dead), design.edges, DesignParams(),
                                 rate_reference(design), follower_floor_of(design))
    except DesignError as exc:
        raise UserError(f"the re-design after cutting {len(dead)} link(s) failed: {exc}; cut "
                        "fewer links") from None
    return healed, time.perf_counter() - t0


def without(design: Any, dead: list[Edge]) -> Any:
    """Ω of ``design`` with the ``dead`` links' weights gone (what the agents fly on until the
    healed weights arrive)."""
    from rigidswarm.model.sparse_stress import sparse_stress_matrix

    gone = set(dead)
    keep = [k for k, e in enumerate(design.edges) if e not in gone]
    omega = sparse_stress_matrix(design.formation.n, [design.edges[k] for k in keep],
                                 design.weights[keep])
    return omega if design.is_large else omega.toarray()


def _rate(design: Any) -> float:
    """The epoch's rate as the recorder plots it: λ_min(Ω_ff) with leaders, else λ_{D+2}."""
    m = design.metrics
    return float(m.follower_lambda_min if m.follower_lambda_min is not None else m.lambda_d2)


def run_flight(design: Any, plan: FlightPlan, z0: np.ndarray, steps: int, dt: float,
               gain: float, maneuver: Any) -> dict[str, Any]:
    """Fly ``design`` (module doc) and return the figures; prints as it goes."""
    from rigidswarm.model.flight import fly
    from rigidswarm.model.simulator import SimulationError, tracking_errors

    form = design.formation
    pos, lead = form.positions, list(form.leaders)
    epochs: list[tuple[int, Any]] = [(0, design.working_omega())]
    info: dict[str, Any] = {"epochs": [{"step": 0, "links": design.n_edges, "what": "design",
                                        "rate": _rate(design)}]}
    healed, dead = design, []
    if plan.cut:
        cut_at = 0.5 * steps * dt if plan.cut_at is None else plan.cut_at
        k_cut = min(steps, max(0, round(cut_at / dt)))
        dead = choose_cut(design, plan.cut, plan.seed)
        healed, heal_s = heal(design, dead)
        k_heal = min(steps, k_cut + max(1, math.ceil(heal_s / dt)))
        epochs += [(k_cut, without(design, dead)), (k_heal, healed.working_omega())]
        h = healed.extra.get("healing", {})
        info["epochs"] += [{"step": k_cut, "links": design.n_edges - len(dead),
                            "what": f"{len(dead)} link(s) cut", "rate": None},  # JSON null
                           {"step": k_heal, "links": healed.n_edges, "rate": _rate(healed),
                            "what": f"healed in {heal_s:.2f} s"
                            + (f" ({len(h['clusters'])} clusters re-designed)" if h else "")}]
        info.update(cut=[list(e) for e in dead], heal_s=heal_s, healed_valid=healed.check().valid)
        print(f"cut         {len(dead)} link(s) at t = {k_cut * dt:g} s; healed by the local "
              f"re-design in {heal_s:.2f} s (wall): {healed.n_edges} links"
              + (f", {len(h['clusters'])} clusters re-designed, +{h['links_added']} "
                 f"-{h['links_removed']} links" if h else "")
              + f"; the healed weights fly from t = {k_heal * dt:g} s")
    every = max(1, math.ceil(steps / max(plan.frames, 1)))
    try:
        flight = fly(epochs, z0, steps, dt, gain, lead, maneuver, pos, record_every=every)
    except SimulationError as exc:
        raise UserError(str(exc)) from None
    errors = tracking_errors(flight.trajectory, pos, lead, maneuver)
    info.update(step_s=flight.step_s, record_every=every, times=flight.trajectory.times.tolist(),
                errors=errors.tolist())
    print(f"flight      {steps} Euler steps of {form.n} agents in {flight.step_s * steps:.2f} s: "
          f"{flight.step_s * 1e3:.3f} ms per step ({len(errors)} states kept, every {every})")
    if plan.record is not None:
        record(plan.record, design, healed, dead, flight, errors, maneuver, info["epochs"], dt)
        print(f"wrote       {plan.record} (open with: rerun {plan.record})")
    return info


def record(path: Path, design: Any, healed: Any, dead: list[Edge], flight: Any,
           errors: np.ndarray, maneuver: Any, epochs: list[dict[str, Any]], dt: float) -> None:
    """The recording of the module doc."""
    from rigidswarm.model.maneuver import Maneuver
    from rigidswarm.orchestrator.recorder import RunRecorder, recording_frame

    form = design.formation
    man = maneuver if maneuver is not None else Maneuver.hold(form.dim)
    starts = [e["step"] for e in epochs]
    links = [[(i, j, float(w)) for (i, j), w in zip(d.edges, d.weights, strict=True)]
             for d in (design, design, healed)]
    gone = set(dead)
    links[1] = [link for link in links[0] if (link[0], link[1]) not in gone]
    traj = flight.trajectory
    agents = range(form.n)
    with RunRecorder(path, form.dim, form.leaders, frame=recording_frame(form.positions)) as rec:
        shown = -1
        for frame, (t, z, err) in enumerate(zip(traj.times, traj.z, errors, strict=True)):
            step = round(t / dt)
            epoch = max(k for k, s in enumerate(starts) if s <= step)
            while shown < epoch:
                shown += 1
                e = epochs[shown]
                rate = math.nan if e["rate"] is None else e["rate"]  # a gap in the plot
                rec.log_epoch(e["step"], e["step"] * dt, shown, e["links"], rate, e["what"])
            target = man.target(form.positions, float(t)) if form.leaders else None
            rec.log_frame(step, float(t), z, agents, links[epoch] if frame % LINK_FRAMES == 0
                          or step in starts else None, dead if epoch >= 1 else (),
                          target, float(err))
