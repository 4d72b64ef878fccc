"""``rigidswarm designer``: the designer service process of one swarm."""

from __future__ import annotations

import argparse
import threading
from pathlib import Path
from typing import Any

NAME = "designer"
HELP = "run the designer service of a swarm (design queries, weights epochs, self-healing)"
DESCRIPTION = """\
Run the designer service of swarm NAME: it designs the stress (P1) for the formation, publishes it
as weights epoch 0 on rs/NAME/weights (and answers queries there for late joiners), answers
design queries on rs/NAME/design, and heals the swarm: a link both of whose ends report it stale
for longer than --stale-after seconds (or a reported cut) is removed from the candidate set and
the stress re-designed; an agent whose liveliness token disappears is designed out (if the
remaining leaders still span R^D). Each new design is published as the next epoch.

The formation and parameters come from --scenario FILE (its [formation], [design], [maneuver],
[run] gain/dt) or from --formation SPEC and the options below (which override the scenario).
Stops cleanly on SIGINT/SIGTERM, and with the swarm on a stop on rs/NAME/ctl (the agents
leaving then are no deaths). A restarted designer given --resume goes on with the epoch the
swarm flies instead of publishing a copy of it.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from rigidswarm.orchestrator.restrictions import gamma_value
    from rigidswarm.wire.session import add_arguments as zenoh_arguments

    p.add_argument("--swarm", default=None, help="swarm name (default: the scenario's)")
    p.add_argument("--scenario", type=Path, default=None, help="a scenario TOML file")
    p.add_argument("--formation", default=None, help="formation (built-in, or a JSON, TOML or CSV file)")
    p.add_argument("--leaders", default=None, help="comma-separated leader ids (override)")
    p.add_argument("--alpha", type=float, default=None)
    p.add_argument("--beta", type=float, default=None)
    p.add_argument("--gamma", type=gamma_value, default=None, help="a number or auto")
    p.add_argument("--max-range", type=float, default=None, metavar="R",
                   help="no designed link longer than R where the swarm is (default: the "
                   "scenario's [design].max_range, else its [run].comm_range)")
    p.add_argument("--objective", choices=("formation", "followers", "auto"), default=None,
                   help="what the designs optimise (default: the scenario's, else auto: the "
                   "followers' rate lambda_min(Omega_ff) when the leaders span)")
    p.add_argument("--stale-after", type=float, default=None,
                   help="seconds both ends must report a link stale before it counts as dead "
                   "(default 0.5)")
    p.add_argument("--no-redesign", action="store_true",
                   help="never re-design (keep epoch 0 whatever fails): for comparisons")
    p.add_argument("--switch-margin", type=int, default=None, metavar="STEPS",
                   help="sync mode: agents switch to a new epoch at the latest step reported "
                   "in health plus STEPS (all at the same step); default: at their next step")
    p.add_argument("--parent-pid", type=int, default=None,
                   help="stop when the process PID (the orchestrator) is gone")
    p.add_argument("--last-step", type=int, default=None, metavar="K",
                   help="the run's last step: once the live agents' median step reaches it, "
                   "no more re-designs (agents leaving then are finishing; `rigidswarm run` "
                   "gives it)")
    p.add_argument("--first-epoch", type=int, default=0,
                   help="number of the first epoch (a restarted designer continues the count)")
    p.add_argument("--dead-links", default="", metavar="I-J,...",
                   help="links cut at start, kept out of the design until restored (a "
                   "restarted designer)")
    p.add_argument("--gone-agents", default="", metavar="I,...",
                   help="agents gone at start, designed out until their liveliness token comes "
                   "back (a restarted designer)")
    p.add_argument("--weights", type=Path, default=None,
                   help="start from this design JSON (`rigidswarm design --out`) instead of P1")
    p.add_argument("--resume", type=Path, default=None, metavar="FILE",
                   help="a restarted designer: FILE holds the weights frame the swarm flies (its "
                   "bytes as received on rs/NAME/weights); its epoch goes on as it is, and the "
                   "next one comes only when --dead-links or --gone-agents touch it")
    p.add_argument("--verify", action="store_true",
                   help="re-check the lies agents report (agents run with --verify) and design "
                   "a confirmed liar out (needs a --scenario: its [run] gain, dt and mode; "
                   "[run] verify = true turns it on too)")
    zenoh_arguments(p)


def _links(text: str, n: int) -> tuple[tuple[int, int], ...]:
    from rigidswarm.orchestrator.errors import UserError

    out = []
    for part in filter(None, text.split(",")):
        a, _, b = part.partition("-")
        if not (a.isdigit() and b.isdigit() and a != b and int(a) < n and int(b) < n):
            raise UserError(f"--dead-links {text!r}: write links as I-J,... with agent ids "
                            f"0..{n - 1}, e.g. 3-5,0-2")
        out.append((min(int(a), int(b)), max(int(a), int(b))))
    return tuple(out)


def _agents(text: str, n: int) -> tuple[int, ...]:
    from rigidswarm.orchestrator.errors import UserError

    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not all(p.isdigit() and int(p) < n for p in parts):
        raise UserError(f"--gone-agents {text!r}: write agent ids 0..{n - 1} as I,J,..., e.g. 3,7")
    return tuple(sorted({int(p) for p in parts}))


def _resumed(path: Path, formation: Any) -> Any:
    """``--resume FILE``: the weights frame in FILE, decoded as a receiver does, for this
    swarm's formation."""
    import numpy as np

    from rigidswarm.orchestrator.errors import UserError
    from rigidswarm.wire.codec import WireError
    from rigidswarm.wire.messages import Weights

    try:
        frame = Weights.decode(path.read_bytes(), formation.n)
    except OSError as exc:
        raise UserError(f"--resume {path}: cannot read it ({exc.strerror})") from None
    except WireError as exc:
        raise UserError(f"--resume {path}: not a weights frame of this swarm ({exc}); give the "
                        "bytes of the last rs/NAME/weights sample") from None
    if frame.dim != formation.dim or not np.allclose(frame.positions, formation.positions):
        raise UserError(f"--resume {path}: the frame's target P is not this swarm's formation "
                        f"({formation.name}); give the frame this swarm flies")
    return frame


def _swarm_law(run: Any, maneuver: dict[str, Any] | None) -> Any:
    """The `model.verify.SwarmLaw` every agent of a scenario's ``[run]`` steps by."""
    from rigidswarm.model.maneuver import Maneuver
    from rigidswarm.model.verify import SwarmLaw

    return SwarmLaw(run.gain, run.dt, run.mode == "sync",
                    None if maneuver is None else Maneuver.from_dict(maneuver))


def run(args: argparse.Namespace) -> int:
    from rigidswarm.wire.session import stop_on_signals

    # From the first line: a SIGTERM while the designer still imports cvxpy (its first 1–2 s)
    # is a clean stop too, not a death by the signal (exit -15).
    with stop_on_signals() as stop:
        return _serve(args, stop)


def _serve(args: argparse.Namespace, stop: threading.Event) -> int:
    from dataclasses import replace

    from rigidswarm.designer.api import read_design
    from rigidswarm.designer.queries import publishable
    from rigidswarm.designer.service import ServiceConfig, run_service
    from rigidswarm.model.formations import load_formation, parse_leaders
    from rigidswarm.orchestrator.errors import UserError
    from rigidswarm.orchestrator.scenario import DesignSpec, load_scenario
    from rigidswarm.wire.session import Interrupted, SessionError, log, options_from_args

    scenario = load_scenario(args.scenario) if args.scenario else None
    if scenario is None and args.formation is None:
        raise UserError("give --scenario FILE or --formation SPEC")
    if scenario is None and args.swarm is None:
        raise UserError("give --swarm NAME (or a --scenario that names it)")
    leaders = parse_leaders(args.leaders)
    if args.formation is not None:
        formation = load_formation(args.formation, leaders)
    else:
        formation = scenario.formation if leaders is None else \
            scenario.formation.with_leaders(tuple(leaders))
    spec = scenario.design if scenario else DesignSpec()
    # Command-line values override the scenario's.
    params = replace(spec.params, **{k: v for k, v in (
        ("alpha", args.alpha), ("beta", args.beta), ("gamma", args.gamma),
        ("objective", args.objective), ("max_range", args.max_range)) if v is not None})
    # epoch 0 from a file: a readable design that holds this swarm's formation
    initial = publishable(read_design(args.weights), formation) if args.weights else None
    resume = _resumed(args.resume, formation) if args.resume else None
    if resume is not None and (args.first_epoch or args.weights):
        raise UserError("--resume goes on with the epoch of its frame: leave out --first-epoch "
                        "and --weights")
    for flag, value in (("--first-epoch", args.first_epoch), ("--switch-margin", args.switch_margin),
                        ("--last-step", args.last_step)):
        if value is not None and value < 0:
            raise UserError(f"{flag} {value}: must be an integer >= 0")
    if args.stale_after is not None and not args.stale_after > 0:
        raise UserError(f"--stale-after {args.stale_after:g}: must be a number of seconds > 0, e.g. 0.5")
    run_spec = scenario.run if scenario else None
    verify = args.verify or (run_spec is not None and run_spec.verify)
    if verify and run_spec is None:
        raise UserError("--verify re-checks steps with the swarm's gain and dt: give --scenario")
    cfg = ServiceConfig(
        swarm=args.swarm or scenario.swarm, formation=formation, params=params,
        redesign=not args.no_redesign and spec.redesign, redesign_mode=spec.redesign_mode,
        stale_after=float(args.stale_after if args.stale_after is not None else spec.stale_after),
        maneuver=scenario.agent_maneuver() if scenario else None,
        gain=run_spec.gain if run_spec else None, dt=run_spec.dt if run_spec else None,
        sync_margin_steps=args.switch_margin, initial=initial, first_epoch=args.first_epoch,
        resume=resume,
        parent_pid=args.parent_pid, dead_links=_links(args.dead_links, formation.n),
        gone_agents=_agents(args.gone_agents, formation.n),
        verify=_swarm_law(run_spec, scenario.agent_maneuver()) if verify else None,
        last_step=args.last_step,
    )
    from rigidswarm.wire.supervise import die_with_parent

    die_with_parent()
    if stop.is_set():
        log("designer", "stopped (signal) before it started")
        return 0
    try:
        return run_service(cfg, options_from_args(args), stop)
    except Interrupted as exc:
        log("designer", f"stopped (signal): {exc}")
        return 0
    except SessionError as exc:
        log("designer", f"error: {exc}")
        return 2
