"""``rigidswarm paper``: regenerate the paper's comparison and write a markdown report."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "paper"
HELP = "regenerate the paper's comparison (polygon-10, xiao-6) as a markdown report"
DESCRIPTION = """\
Run the methods of the paper's Section IV on polygon-10 and xiao-6 (Yang, Lin, P1 at the
paper's alphas, plus Zhao, the exact Xiao branch and bound, Xiao's printed stress, reweighted
L1), write DIR/report.md with the tables, the figures (graphs, normalised eigenvalues,
tracking error) and each of the paper's claims checked against the measured numbers.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("runs/paper"),
                   help="output directory (default runs/paper)")
    p.add_argument("--xiao-time-limit", type=float, default=20.0,
                   help="seconds for each exact Xiao branch and bound (default 20)")


def run(args: argparse.Namespace) -> int:
    from rigidswarm.designer.compare import format_table
    from rigidswarm.designer.paper import claims, run_paper, write_report
    from rigidswarm.orchestrator.errors import check_output_path

    check_output_path(args.out, "--out", folder=True)
    result = run_paper(args.xiao_time_limit, progress=lambda line: print(f"  {line}"))
    for comp in (result.polygon, result.xiao):
        print(f"\n{comp.formation.name}")
        print(format_table(comp))
    print()
    for line in claims(result):
        print(f"- {line}")
    print(f"\nwrote {write_report(result, args.out)}")
    return 0
