"""Zenoh sessions for rigidswarm processes: one config builder, one bounded-wait opener, one
signal helper.

Every process uses explicit TCP endpoints (``tcp/127.0.0.1:7447`` by default) with multicast
scouting off: agents and services are clients of one router (``python -m rigidswarm.wire.router``), which
enforces authentication and access control when configured (see ``wire/trust.py``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from rigidswarm.wire import trust

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
ENV_CONNECT = "RIGIDSWARM_CONNECT"  # comma-separated endpoints when no --connect is given
ENV_LISTEN = "RIGIDSWARM_LISTEN"  # comma-separated endpoints when no --listen is given
MODES = ("client", "peer", "router")


class SessionError(RuntimeError):
    """A Zenoh session that could not be configured or opened; the message names the fix."""


class Interrupted(SessionError):
    """SIGINT/SIGTERM (``stop``) came while `open_session` still waited for a router."""


@dataclass(frozen=True)
class ZenohOptions:
    """What a process needs to join the swarm's Zenoh network.

    ``config_file``: a Zenoh JSON5 config loaded first (TLS, …); the other fields override it.
    ``credentials``: password login (`wire.trust.Credentials`). ``fragments``: nested config
    maps (e.g. `wire.trust.SwarmTrust.router_config()`), inserted leaf by leaf, applied last.
    ``lease_ms``: transport lease (how fast a silently cut link is noticed).
    """

    mode: str = "client"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    credentials: trust.Credentials | None = None
    config_file: Path | None = None
    lease_ms: int | None = None
    fragments: tuple[Mapping[str, Any], ...] = field(default_factory=tuple)

    def endpoints(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """(connect, listen) with the defaults filled in: a client connects to, a router
        listens on, ``DEFAULT_ENDPOINT``."""
        connect, listen = self.connect, self.listen
        if self.mode == "client" and not connect:
            connect = (DEFAULT_ENDPOINT,)
        if self.mode == "router" and not listen:
            listen = (DEFAULT_ENDPOINT,)
        return connect, listen


def make_config(opts: ZenohOptions) -> zenoh.Config:
    if opts.mode not in MODES:
        raise SessionError(f"zenoh mode {opts.mode!r}: use one of {', '.join(MODES)}")
    if opts.config_file is not None:
        try:
            conf = zenoh.Config.from_file(str(opts.config_file))
        except Exception as exc:
            raise SessionError(f"zenoh config {opts.config_file}: {exc}") from None
    else:
        conf = zenoh.Config()
    connect, listen = opts.endpoints()
    for ep in (*connect, *listen):
        if "/" not in ep:
            raise SessionError(f"endpoint {ep!r}: write PROTO/ADDRESS, e.g. {DEFAULT_ENDPOINT}")
    settings: list[tuple[str, Any]] = [
        ("mode", opts.mode),
        ("scouting/multicast/enabled", False),
        ("connect/endpoints", list(connect)),
        ("listen/endpoints", list(listen)),
    ]
    if opts.lease_ms is not None:
        settings.append(("transport/link/tx/lease", int(opts.lease_ms)))
    fragments = list(opts.fragments)
    if opts.credentials is not None:
        fragments.insert(0, trust.client_auth_config(opts.credentials))
    for frag in fragments:
        settings += _leaves(frag)
    for key, value in settings:
        try:
            conf.insert_json5(key, json.dumps(value))
        except Exception as exc:
            raise SessionError(f"zenoh config {key} = {value!r}: {exc}") from None
    return conf


def _leaves(tree: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """{"a": {"b": 1}} -> [("a/b", 1)]: nested maps as slash paths (lists are leaves)."""
    out: list[tuple[str, Any]] = []
    for k, v in tree.items():
        path = f"{prefix}/{k}" if prefix else str(k)
        out += _leaves(v, path) if isinstance(v, Mapping) else [(path, v)]
    return out


def log(prefix: str, text: str) -> None:
    print(f"[{prefix}] {text}", file=sys.stderr, flush=True)


def open_session(
    opts: ZenohOptions, wait_s: float = 10.0, name: str = "rigidswarm",
    stop: threading.Event | None = None,
) -> zenoh.Session:
    """``zenoh.open`` that waits (bounded) for the router instead of failing: retries every
    0.2 s for up to ``wait_s`` seconds (logging one line), then raises SessionError. Use the
    returned session as a context manager (``with open_session(...) as s``)."""
    conf = make_config(opts)
    deadline = time.monotonic() + wait_s
    logged = False
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            if stop is not None and stop.is_set():
                raise Interrupted(f"interrupted while waiting for a zenoh router at "
                                  f"{', '.join(opts.endpoints()[0])}") from None
            if time.monotonic() >= deadline:
                why = trust.diagnose_open_failure(opts.endpoints()[0], opts.credentials)
                raise SessionError(f"zenoh session not opened after {wait_s:g} s: {why} "
                                   f"(zenoh: {str(exc).split(' at ')[0]})") from None
            if not logged:
                log(name, f"waiting up to {wait_s:g} s for a zenoh router at "
                          f"{', '.join(opts.endpoints()[0])} ...")
                logged = True
            time.sleep(0.2)


@contextlib.contextmanager
def stop_on_signals(
    signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM),
) -> Iterator[threading.Event]:
    """An Event set by SIGINT/SIGTERM while the block runs (previous handlers restored after):
    loops poll it and leave cleanly, so ``with`` blocks close sessions and tokens vanish."""
    stop = threading.Event()
    previous: dict[int, Callable[..., Any] | int | None] = {}

    def handler(_signum: int, _frame: object) -> None:
        stop.set()

    for sig in signals:
        previous[sig] = signal.signal(sig, handler)
    try:
        yield stop
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)


def add_arguments(p: argparse.ArgumentParser, mode: str = "client",
                  mode_flag: str = "--mode") -> None:
    """--mode/--connect/--listen/--zenoh-config/--credentials/--lease-ms."""
    g = p.add_argument_group("zenoh")
    g.add_argument(mode_flag, dest="zenoh_mode", choices=MODES, default=mode,
                   help=f"zenoh mode (default {mode})")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help=f"endpoint to connect to, repeatable (default ${ENV_CONNECT}, else "
                   f"{DEFAULT_ENDPOINT} for a client)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"endpoint to listen on, repeatable (default ${ENV_LISTEN}, else "
                   f"{DEFAULT_ENDPOINT} for a router)")
    g.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                   help="a Zenoh JSON5 config loaded first (TLS, access control, ...)")
    g.add_argument("--credentials", type=Path, default=None, metavar="FILE",
                   help="file with a 'user:password' line for zenoh login (default: "
                   f"${trust.ENV_CREDENTIALS} or ${trust.ENV_USER}/${trust.ENV_PASSWORD})")
    g.add_argument("--lease-ms", type=int, default=None,
                   help="transport lease in ms (zenoh default 10000)")


def _env_endpoints(name: str) -> tuple[str, ...]:
    return tuple(e.strip() for e in os.environ.get(name, "").split(",") if e.strip())


def options_from_args(
    args: argparse.Namespace, fragments: Sequence[Mapping[str, Any]] = ()
) -> ZenohOptions:
    """Options from `add_arguments`' flags; credentials from --credentials or the environment
    (`wire.trust.load_credentials`; a router takes none)."""
    creds = None if args.zenoh_mode == "router" else trust.load_credentials(args.credentials)
    return ZenohOptions(
        mode=args.zenoh_mode, connect=tuple(args.connect) or _env_endpoints(ENV_CONNECT),
        listen=tuple(args.listen) or _env_endpoints(ENV_LISTEN),
        credentials=creds, config_file=args.zenoh_config, lease_ms=args.lease_ms,
        fragments=tuple(fragments),
    )
