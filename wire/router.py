"""A Zenoh router as a Python process: ``python -m rigidswarm.wire.router --listen tcp/127.0.0.1:PORT``.

Prints ``router ready <endpoints>`` on stdout once listening (launchers wait for that line),
runs until SIGINT/SIGTERM, then closes the session and exits 0. ``--trust DIR`` (or
``$RIGIDSWARM_TRUST_DIR``): require member logins and apply the swarm's access control from a
trust folder made by `wire.trust.write_swarm_trust`.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from rigidswarm.wire import trust
from rigidswarm.wire.session import (
    SessionError,
    ZenohOptions,
    add_arguments,
    log,
    open_session,
    stop_on_signals,
)
from rigidswarm.wire.session import options_from_args as zenoh_options
from rigidswarm.wire.supervise import die_with_parent


def main(opts: ZenohOptions) -> int:
    with stop_on_signals() as stop:
        die_with_parent()
        try:
            session = open_session(opts, wait_s=0.0, name="router")
        except SessionError as exc:
            log("router", f"error: {exc}")
            return 2
        with session:
            print(f"router ready {' '.join(opts.endpoints()[1])}", flush=True)
            while not stop.wait(0.5):
                pass
    return 0


def parse_args(argv: Sequence[str] | None = None) -> ZenohOptions:
    p = argparse.ArgumentParser(prog="python -m rigidswarm.wire.router", description=__doc__)
    add_arguments(p, mode="router")
    p.add_argument("--trust", type=Path, default=os.environ.get(trust.ENV_TRUST_DIR) or None,
                   metavar="DIR", help="trust folder: member logins and access control")
    p.add_argument("--no-acl", action="store_true", help="with --trust: logins only, no ACL")
    args = p.parse_args(argv)
    fragments = () if args.trust is None else (
        trust.read_swarm_trust(args.trust).router_config(acl=not args.no_acl),)
    return zenoh_options(args, fragments)


if __name__ == "__main__":
    sys.exit(main(parse_args()))
