"""``python -m rigidswarm.agent --swarm NAME --id I [--connect ENDPOINT] ...``: one agent process."""

from __future__ import annotations

import argparse
import os
import sys
from typing import NoReturn

from rigidswarm.agent.cli import add_arguments, config_from_args
from rigidswarm.agent.process import main
from rigidswarm.wire.arguments import join_negative_values
from rigidswarm.wire.session import log


def cli(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rigidswarm.agent", description=__doc__)
    add_arguments(p)
    args = p.parse_args(join_negative_values(sys.argv[1:] if argv is None else argv))
    try:
        config = config_from_args(args)
    except ValueError as exc:
        log("agent", f"error: {exc}")
        return 2
    return main(config)


def exit_with_cli(argv: list[str] | None = None) -> NoReturn:
    """`cli`, then end the process with its code at once, not in the interpreter's teardown:
    the agent has written its report and last line, and under heavy loss Zenoh's teardown
    outlasted a launcher's grace, so its SIGTERM (after Python's handlers were gone) made a
    finished agent exit -15 (30 % loss on every link, in network namespaces)."""
    code = cli(argv)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    exit_with_cli()
