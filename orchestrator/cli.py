"""The ``rigidswarm`` command line: one subcommand per module listed in COMMANDS.

Each command module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``
and keeps heavy imports (cvxpy, zenoh, rerun) inside ``run`` so that ``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from rigidswarm.orchestrator.errors import UserError

COMMANDS = ("design", "designer", "trust", "agent", "simulate", "run", "compose", "netns",
            "compare", "tradeoff", "paper")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rigidswarm",
        description="Affine formation control of agent swarms: sparse stress design (P1), "
        "agents over Eclipse Zenoh, fault injection and Rerun recordings.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        module = importlib.import_module(f"rigidswarm.orchestrator.cmd_{name}")
        p = sub.add_parser(
            module.NAME,
            help=module.HELP,
            description=getattr(module, "DESCRIPTION", module.HELP),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def _user_error_types() -> tuple[type[BaseException], ...]:
    """Errors that mean "your input is wrong": imported only when something failed, so that a
    light command (``rigidswarm agent``) does not load scipy/cvxpy for its error handling."""
    from rigidswarm.designer.problem import DesignError
    from rigidswarm.model.formations import FormationError
    from rigidswarm.model.maneuver import ManeuverError
    from rigidswarm.wire.trust import TrustError

    return (UserError, FormationError, DesignError, ManeuverError, TrustError)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print(f"rigidswarm {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if not isinstance(exc, _user_error_types()):
            raise
        print(f"rigidswarm {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
