"""Weights epochs on an agent: which ones it takes, when it switches, and the law of each (pure).

Weights arrive from a file (epoch 0, `weights_from_file`), from the designer's queryable or by
subscription. `judge_weights` decides each (a `Verdict`: the weights, or the reason to drop
them and what to log); a usable newer epoch becomes pending (`Epochs.offer`) and is switched
to at a step boundary (`Epochs.due`): in sync mode at ``Weights.switch_step`` when it is given
(all agents then switch at the same step, as the simulator would), otherwise at the next
boundary; in async mode once every new neighbour has been heard, at most ``stale_after``
seconds after it arrived (a new neighbour without a value would leave its term out of the
sum). `law_of` turns the current epoch into the `model.control.AfcLaw` of this agent.

Stability: one epoch whose Euler step diverges (g·dt·λ_max(Ω) ≥ 2, `unstable_step`) sends z to
±inf, then NaN, which no later epoch can undo, so it is dropped (``unstable``); an agent with a
body checks the body's bound instead (`agent.body.body_problem`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rigidswarm.agent.config import AgentConfig
from rigidswarm.model.control import AfcLaw, LeaderMotion, euler_stability_problem
from rigidswarm.wire.codec import WireError
from rigidswarm.wire.messages import Weights
from rigidswarm.wire.ordering import epoch_plausible

if TYPE_CHECKING:  # numpy (~14 MiB) loads only for a maneuver or the default seeded start
    from rigidswarm.model.maneuver import Maneuver


def epoch_gain(config: AgentConfig, w: Weights | None) -> float:
    """g: ``--gain``, else the weights' gain, else 1."""
    if config.gain is not None:
        return config.gain
    return w.gain if w is not None and w.gain else 1.0


def epoch_dt(config: AgentConfig, w: Weights | None) -> float:
    """The Euler step: ``--dt``, else the weights' dt, else 1/rate (`AgentConfig` makes sure
    one of them is there)."""
    if config.dt is not None:
        return config.dt
    return w.dt if w is not None and w.dt else 1.0 / config.rate


def body_dt(config: AgentConfig, w: Weights | None) -> float:
    """The tick (s) a body is checked for: in async mode the period 1/rate (its control runs in
    wall-clock time, `agent.body`), in sync mode the epoch's dt (`epoch_dt`)."""
    if config.body is not None and config.mode == "async":
        return 1.0 / config.rate
    return epoch_dt(config, w)


def law_of(w: Weights, i: int, gain: float, maneuver: Maneuver | None) -> AfcLaw:
    """Agent i's law in epoch ``w``: its row of Ω in ascending j, and its motion if it leads."""
    leader = LeaderMotion(tuple(w.positions[i]), maneuver) if i in w.leaders else None
    return AfcLaw(gain, tuple(sorted(w.neighbours(i).items())), leader)


def check_maneuver(data: dict[str, Any], dim: int) -> Maneuver:
    """A maneuver dict that `Maneuver.from_dict` accepts, of the swarm's dimension."""
    from rigidswarm.model.maneuver import Maneuver

    man = Maneuver.from_dict(data)
    if man.dim != dim:
        raise ValueError(f"the maneuver is {man.dim}-D but the swarm is {dim}-D")
    return man


def gershgorin_bound(w: Weights) -> float:
    """max_i Σ_j |Ω_ij| ≥ max |λ(Ω)| (Gershgorin's discs), in plain floats from the links."""
    diag = [0.0] * w.n
    off = [0.0] * w.n
    for i, j, x in w.edges:
        diag[i] += x
        diag[j] += x
        off[i] += abs(x)
        off[j] += abs(x)
    return max(abs(d) + o for d, o in zip(diag, off, strict=True))


def unstable_step(config: AgentConfig, w: Weights) -> str | None:
    """Why this agent's Euler step would diverge on design ``w`` (`euler_stability_problem`
    with the design's own λ_max), or None. Gershgorin's bound decides the usual case without
    numpy (14 MiB an agent does not load). With a body, the body's own bound
    (`agent.body.body_problem`) at its tick (`body_dt`)."""
    gain, dt = epoch_gain(config, w), epoch_dt(config, w)
    if config.body is not None:
        from rigidswarm.agent.body import body_problem

        return body_problem(config.body, w, gain, body_dt(config, w))
    if not w.edges or euler_stability_problem(gain, dt, gershgorin_bound(w)) is None:
        return None
    import numpy as np

    return euler_stability_problem(gain, dt, float(np.linalg.eigvalsh(dense_stress(w))[-1]))


def dense_stress(w: Weights) -> Any:
    """Ω = Σ ω_ij (e_i − e_j)(e_i − e_j)ᵀ of epoch ``w`` as a dense numpy array. Not
    `model.stress.stress_matrix`: agents stay free of scipy (pyproject's contracts), and its
    module costs an agent ≈ 82 ms of imports."""
    import numpy as np

    omega = np.zeros((w.n, w.n))
    for i, j, x in w.edges:
        omega[[i, j, i, j], [j, i, i, j]] += (-x, -x, x, x)
    return omega


def same_flight(a: Weights, b: Weights) -> bool:
    """Whether epochs ``a`` and ``b`` fly the same: the same links, leaders, gain, dt and
    maneuver (what `unstable_step` and `check_maneuver` judge)."""
    return (a.n, a.dim, a.edges, a.leaders, a.gain, a.dt, a.maneuver) == \
        (b.n, b.dim, b.edges, b.leaders, b.gain, b.dt, b.maneuver)


@dataclass(frozen=True)
class Verdict:
    """What to do with weights received: fly ``weights`` (``reason`` ""), or drop them, counted
    under ``reason`` (`agent.drops`), logging ``note`` when it is not empty. ``fatal``: this
    agent cannot fly in the swarm at all (its id is outside the design it would start with)."""

    weights: Weights | None
    reason: str = ""
    note: str = ""
    fatal: bool = False


def judge_weights(data: bytes, config: AgentConfig, current: Weights | None,
                  pending: Weights | None = None) -> Verdict:
    """Decode and check weights received by agent ``config.id`` flying ``current`` (None: not
    yet flying): N (`Weights.decode`) and D of the swarm kept, the id inside the design, a
    stable Euler step, a maneuver that parses and has the swarm's dimension. The step and the
    maneuver are not checked again for the links, gain, dt and maneuver of an epoch already
    taken (``current`` or ``pending``): an eigenvalue problem of size N per re-announcement."""
    try:
        w = Weights.decode(data, n_agents=current.n if current else None)
    except WireError as exc:
        return Verdict(None, exc.reason)
    if config.id >= w.n:  # not flying yet (flying, the decoder holds N): waiting cannot help
        return Verdict(None, "id_range", fatal=True, note=(
            f"--id {config.id}: swarm {config.swarm}'s design (weights epoch {w.epoch}) has "
            f"agents 0..{w.n - 1}; start this agent with one of those ids"))
    if current is not None and w.dim != current.dim:
        return Verdict(None, "dimension")
    if any(same_flight(w, x) for x in (current, pending) if x is not None):
        return Verdict(w)
    try:
        unstable = unstable_step(config, w)
    except (ArithmeticError, ValueError) as exc:  # a design the checks cannot judge: no epoch
        unstable = f"its stability could not be checked ({exc})"
    if unstable is not None:
        return Verdict(None, "unstable", f"weights epoch {w.epoch}: {unstable}; ignored")
    if w.maneuver is not None:
        try:
            check_maneuver(w.maneuver, w.dim)
        except ValueError as exc:
            return Verdict(None, "schema", f"weights epoch {w.epoch}: bad maneuver ({exc}); "
                                           "ignored")
    return Verdict(w)


@dataclass
class Epochs:
    """The epoch an agent flies (``current``) and the newer one it will switch to
    (``pending``, arrived at monotonic time ``pending_since``)."""

    current: Weights | None = None
    pending: Weights | None = None
    pending_since: float = -math.inf

    @property
    def newest(self) -> int | None:
        return max((x.epoch for x in (self.current, self.pending) if x is not None), default=None)

    def offer(self, w: Weights, now: float) -> str:
        """Make a plausible newer epoch pending; "" then, and for a re-announced epoch (which
        changes nothing), else the reason to drop ``w`` (``implausible``, ``old_epoch``: a
        replay, or one in flight as a newer came)."""
        newest = self.newest
        if epoch_plausible(w.epoch, newest):
            self.pending, self.pending_since = w, now
            return ""
        if newest is not None and w.epoch > newest:
            return "implausible"
        if newest is not None and w.epoch < newest:
            return "old_epoch"
        return ""

    def due(self, mode: str, step: int, now: float, stale_after: float,
            heard_all: Callable[[Weights], bool]) -> Weights | None:
        """The pending epoch when it is due at this step boundary (see the module docstring;
        ``heard_all(w)``: every neighbour of ``w`` has a value), else None."""
        w = self.pending
        if w is None:
            return None
        if mode == "sync" and w.switch_step is not None and step < w.switch_step:
            return None
        if (mode == "async" and self.current is not None and now - self.pending_since < stale_after
                and not heard_all(w)):
            return None
        return w

    def switch(self) -> Weights:
        """The pending epoch becomes the current one."""
        assert self.pending is not None
        self.current, self.pending = self.pending, None
        return self.current


def weights_from_file(path: Path, maneuver_file: Path | None = None) -> Weights:
    """Epoch 0 from a StressDesign JSON (``rigidswarm design --out``), optionally with a
    Maneuver JSON for the leaders; validated as if it had arrived on the wire."""
    try:
        w = Weights.from_design_dict(json.loads(Path(path).read_text()), epoch=0)
        w = Weights.decode(w.encode())
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise ValueError(f"weights file {path}: not a usable stress design JSON ({exc}); write "
                         "one with `rigidswarm design FORMATION --out FILE`") from None
    if maneuver_file is None:
        return w
    try:
        man = json.loads(Path(maneuver_file).read_text())
        check_maneuver(man, w.dim)
    except (OSError, ValueError) as exc:
        raise ValueError(f"maneuver file {maneuver_file}: {exc}; write Maneuver.to_dict() as "
                         "JSON") from None
    return replace(w, maneuver=man)
