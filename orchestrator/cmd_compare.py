"""``rigidswarm compare``: every applicable stress-design method on one formation."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from rigidswarm.designer.problem import DEFAULT_GAMMA, GAMMA_AUTO
from rigidswarm.orchestrator.restrictions import (
    add_restriction_arguments,
    gamma_from_args,
    parse_links,
    restrictions_from_args,
)

NAME = "compare"
HELP = "compare P1 with the baselines (Lin, Zhao, Yang, Xiao) on a formation"
DESCRIPTION = """\
Run every applicable stress-design method on FORMATION and print one table: method, edges,
lambda_{D+2}/lambda_max, lambda_min(Omega_ff) with the formation's leaders, max degree, null
residual, solve time, valid. Every design goes through the same check (PSD, rank N-D-1,
Omega [P' 1] = 0, Omega_ff > 0); an invalid one is shown as such with its reasons.
Writes DIR/compare.json, graphs.png, eigenvalues.png and tracking.png (delta(t), log scale,
from the reference simulator with the agents' Euler scheme).

Methods: p1 | p1:ALPHA | reweighted | restricted | lin[:STRUCTURE] | zhao[:STRUCTURE] | yang |
         xiao | xiao-published     (STRUCTURE: wheel chords connelly-xiao6 zhao-7 henneberg;
         without one, lin and zhao use --graph, else the paper's structure for the formation)
Default: yang lin zhao [xiao if N <= 7] [xiao-published on xiao-6] p1 (each --alpha) reweighted
         [restricted if --max-range/--forbid/--require/--candidates].
--gamma applies to the P1 rows and the restricted row; the restricted row defaults to auto
(--gamma-fraction of gamma_max of its allowed links).
Exit status 0 if every row is valid, 1 otherwise.
"""


def parse_floats(text: str | None, flag: str) -> tuple[float, ...]:
    from rigidswarm.orchestrator.errors import UserError

    if not text:
        return ()
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise UserError(f"{flag} {text!r}: give comma-separated numbers, e.g. 0.5,1.5,5") from None
    bad = [v for v in values if not (math.isfinite(v) and v > 0)]  # alphas and bounds alike
    if bad:
        raise UserError(f"{flag} {text!r}: {bad[0]:g} is not a positive finite number; every value "
                        "must be > 0, e.g. 0.5,1.5,5")
    return values


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("formation", metavar="FORMATION", help="formation file (JSON, TOML, CSV) or built-in name")
    p.add_argument("--methods", default=None,
                   help="comma-separated methods (see above); default: every applicable one")
    p.add_argument("--alpha", default=None,
                   help="comma-separated alpha values for P1 rows (default: 1/||psi||_inf)")
    p.add_argument("--leaders", default=None, help="comma-separated leader indices (override)")
    p.add_argument("--graph", default=None,
                   help="your graph for lin and zhao (unless they name a STRUCTURE), e.g. "
                   "0-1,1-2,2-0,...")
    p.add_argument("--xiao-time-limit", type=float, default=30.0,
                   help="seconds for the exact Xiao branch and bound (default 30)")
    p.add_argument("--steps", type=int, default=4000, help="simulation steps (default 4000)")
    p.add_argument("--dt", type=float, default=0.05, help="simulation step in s (default 0.05)")
    p.add_argument("--gain", type=float, default=1.0, help="control gain (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial positions")
    p.add_argument("--out", type=Path, default=Path("runs/compare"),
                   help="output directory (default runs/compare/FORMATION)")
    add_restriction_arguments(p)


def run(args: argparse.Namespace) -> int:
    from rigidswarm.designer.compare import (
        Restrictions,
        SimulationSettings,
        compare,
        format_table,
        write_outputs,
    )
    from rigidswarm.model.control import euler_stability_problem
    from rigidswarm.model.formations import load_formation, parse_leaders
    from rigidswarm.orchestrator.errors import UserError, check_output_path

    formation = load_formation(args.formation, parse_leaders(args.leaders))
    out = args.out / formation.name if args.out == Path("runs/compare") else args.out
    check_output_path(out, "--out", folder=True)
    if args.steps < 0 or not args.dt > 0 or not args.gain > 0:
        raise UserError("--steps must be >= 0, --dt and --gain > 0")
    unstable = euler_stability_problem(args.gain, args.dt)
    if unstable:
        raise UserError(f"{unstable}; lower --dt or --gain")
    restrictions = Restrictions(**restrictions_from_args(args), gamma=args.gamma or GAMMA_AUTO,
                                gamma_fraction=args.gamma_fraction)
    # the P1 rows run on the complete graph: a given number, else P1's default
    p1_gamma = gamma_from_args(args, restricted=False)
    p1_gamma = DEFAULT_GAMMA if p1_gamma == GAMMA_AUTO else p1_gamma
    methods = [m for m in args.methods.split(",") if m.strip()] if args.methods else None
    sim = SimulationSettings(steps=args.steps, dt=args.dt, gain=args.gain, seed=args.seed,
                             record_every=max(1, args.steps // 1000))
    comp = compare(formation, methods, parse_floats(args.alpha, "--alpha"), restrictions,
                   args.xiao_time_limit, sim if args.steps > 0 else None,
                   graph=parse_links(args.graph, "--graph") or None, gamma=p1_gamma)
    print(f"formation {formation.name}: N = {formation.n}, D = {formation.dim}"
          + (f", leaders {list(formation.leaders)}" if formation.leaders else ", leaderless"))
    print(format_table(comp))
    for path in write_outputs(comp, out):
        print(f"wrote {path}")
    return 0 if all(r.valid for r in comp.rows) else 1
