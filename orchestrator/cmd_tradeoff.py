"""``rigidswarm tradeoff``: sweep P1's alpha (and gamma) and plot links against convergence."""

from __future__ import annotations

import argparse
from pathlib import Path

from rigidswarm.designer.problem import DEFAULT_BETA
from rigidswarm.orchestrator.restrictions import (
    add_restriction_arguments,
    gamma_from_args,
    restrictions_from_args,
)

NAME = "tradeoff"
HELP = "sweep alpha and gamma of P1: Pareto front of links vs lambda_{D+2}/lambda_max"
DESCRIPTION = """\
Solve P1 on FORMATION for a sweep of alpha (default: 13 log-spaced values from alpha*/10 to
10 alpha*, alpha* = 1/||psi||_inf the recommended value) at fixed beta, gamma, and for a sweep
of gamma (which caps lambda_max/lambda_{D+2} at beta/gamma) at alpha*. Prints one line per
design, marks the Pareto front (no other design has fewer links and a higher
lambda_{D+2}/lambda_max) and the recommended alpha*, and writes DIR/tradeoff.json and
DIR/tradeoff.png. The edge count is not monotone in alpha: the sweep is what tells you which
alpha to use.

With --max-range/--forbid/--require/--candidates every design runs on the allowed links: gamma_max
of them is solved first, gamma defaults to auto (--gamma-fraction of gamma_max) and the gamma
sweep defaults to 0.1, 0.25, 0.5, 0.75 and 0.9 of gamma_max: the trade-off behind the default
fraction (docs/radio-range.md).
With leaders that span R^D (the file's or --leaders), a third sweep runs the leader-aware
design (--objective followers of `rigidswarm design`) over gamma_ff, and every line shows the
followers' rate lambda_min(Omega_ff)/lambda_max ("follow").
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("formation", metavar="FORMATION", help="formation file (JSON, TOML, CSV) or built-in name")
    p.add_argument("--alphas", default=None, help="comma-separated alpha values")
    p.add_argument("--gammas", default=None,
                   help="comma-separated gamma values swept at alpha* ('' for none; default "
                   "0.02,0.05,0.1,0.2,0.4, or fractions of gamma_max with restrictions)")
    p.add_argument("--gamma-ffs", default=None,
                   help="comma-separated gamma_ff values of the followers sweep (default 1, 2, 3, "
                   "4, 6 x the followers' rate of P1 at alpha*; '' for none)")
    p.add_argument("--leaders", default=None,
                   help="comma-separated leader indices (overrides the file's), or 'none'")
    p.add_argument("--beta", type=float, default=DEFAULT_BETA,
                   help="bound on ||Omega||_2 (default %(default)g)")
    add_restriction_arguments(p)
    p.add_argument("--out", type=Path, default=Path("runs/tradeoff"),
                   help="output directory (default runs/tradeoff/FORMATION)")


def run(args: argparse.Namespace) -> int:
    from rigidswarm.designer.tradeoff import DEFAULT_GAMMAS, format_tradeoff, sweep, write_tradeoff
    from rigidswarm.model.formations import load_formation, parse_leaders
    from rigidswarm.orchestrator.cmd_compare import parse_floats
    from rigidswarm.orchestrator.errors import UserError, check_output_path

    formation = load_formation(args.formation, parse_leaders(args.leaders))
    if formation.leaders_problem():  # as `rigidswarm design`: every row would be invalid
        raise UserError(f"{formation.leaders_problem()}, or --leaders none")
    out = args.out / formation.name if args.out == Path("runs/tradeoff") else args.out
    check_output_path(out, "--out", folder=True)
    alphas = parse_floats(args.alphas, "--alphas") or None
    restrictions = restrictions_from_args(args)
    gammas = (parse_floats(args.gammas, "--gammas") if args.gammas is not None
              else None if restrictions else DEFAULT_GAMMAS)
    gamma_ffs = None if args.gamma_ffs is None else parse_floats(args.gamma_ffs, "--gamma-ffs")
    t = sweep(formation, alphas, gammas, args.beta, gamma_from_args(args, bool(restrictions)),
              restrictions, args.gamma_fraction, gamma_ffs)
    print(f"formation {formation.name}: N = {formation.n}, D = {formation.dim}, "
          f"recommended alpha* = 1/||psi||_inf = {t.alpha_recommended:.4g}")
    print(format_tradeoff(t))
    for path in write_tradeoff(t, out):
        print(f"wrote {path}")
    return 0 if any(p.valid for p in t.points) else 1
