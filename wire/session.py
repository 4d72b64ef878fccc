"""Zenoh sessions for rigidswarm processes: one config builder, one bounded-wait opener, one
signal helper.

Every process uses explicit TCP endpoints (``tcp/127.0.0.1:7447`` by default) with multicast
scouting off: agents and services are clients of one router (``python -m rigidswarm.wire.router``), which
enforces authentication and access control when configured (see ``wire/trust.py``).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import os
import re
import signal
import socket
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
IP_PROTOCOLS = ("tcp", "tls", "udp", "quic")  # endpoints PROTO/HOST:PORT
# HOST:PORT with an optional ?config / #metadata tail; an IPv6 host in brackets or bare (Zenoh
# reads tcp/::1:7447 as [::1]:7447: the port is after the last colon)
_HOST_PORT = re.compile(r"^(\[[0-9A-Fa-f:.%]+\]|[^\[\]/?#]+):(\d{1,5})(?:[?#].*)?$")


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
        """(connect, listen) with the defaults filled in: those given here, else those the
        config file sets for this mode, else a client connects to, a router listens on,
        ``DEFAULT_ENDPOINT``."""
        connect, listen = self.connect, self.listen
        if self.config_file is not None and not (connect and listen):
            in_file = file_endpoints(self.config_file, self.mode)
            connect, listen = connect or in_file[0], listen or in_file[1]
        if self.mode == "client" and not connect:
            connect = (DEFAULT_ENDPOINT,)
        if self.mode == "router" and not listen:
            listen = (DEFAULT_ENDPOINT,)
        return connect, listen


def file_endpoints(path: Path, mode: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(connect, listen) endpoints that the Zenoh config file ``path`` sets for ``mode``; () for
    each it leaves at Zenoh's default (and for a file that does not load: `make_config` says
    why). A value may be a list or a map mode -> list."""
    try:
        conf = zenoh.Config.from_file(str(path))
    except Exception:
        return (), ()
    found: list[tuple[str, ...]] = []
    for key in ("connect/endpoints", "listen/endpoints"):
        value = json.loads(conf.get_json(key))
        if value == json.loads(zenoh.Config().get_json(key)):
            value = []
        found.append(tuple(value.get(mode, []) if isinstance(value, dict) else value))
    return found[0], found[1]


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
        if why := endpoint_syntax_error(ep):
            raise SessionError(f"endpoint {ep!r}: {why}")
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


def endpoint_syntax_error(endpoint: str) -> str | None:
    """What is wrong with the form of ``endpoint`` (None when nothing is): ``PROTO/ADDRESS``,
    and for an IP protocol ADDRESS = ``HOST:PORT`` with the port in 1..65535 (Zenoh accepts
    ``tcp/127.0.0.1`` into a config and fails only when the session opens, "invalid socket
    address").

    >>> endpoint_syntax_error("tcp/[::1]:7447") is None
    True
    >>> endpoint_syntax_error("tcp/127.0.0.1")
    'write tcp/HOST:PORT with a port in 1..65535, e.g. tcp/127.0.0.1:7447 or tcp/[::1]:7447'
    """
    proto, sep, address = endpoint.partition("/")
    if not sep or not proto or not address:
        return f"write PROTO/ADDRESS, e.g. {DEFAULT_ENDPOINT}"
    if proto not in IP_PROTOCOLS:
        return None  # unixsock-stream//PATH, serial/..., ...: Zenoh's own syntax
    m = _HOST_PORT.match(address)
    if m is None or not 0 < int(m.group(2)) < 65536:
        return (f"write {proto}/HOST:PORT with a port in 1..65535, e.g. {proto}/127.0.0.1:7447 "
                f"or {proto}/[::1]:7447")
    return None


def listen_failure(endpoints: Sequence[str]) -> str | None:
    """Why a session could not listen on one of ``endpoints`` (None if each can be bound now).

    Zenoh's error for a failed listener is long and, through `trust.diagnose_open_failure`,
    read as "no router listens": this binds each IP endpoint the way the listener would and
    names the cause and the fix (a port in use, an address not of this machine, a host name
    that does not resolve, a folder missing or a socket held for a Unix socket)."""
    for ep in endpoints:
        if why := _listen_problem(ep):
            return f"cannot listen on {ep}: {why}"
    return None


def _listen_problem(endpoint: str) -> str | None:
    proto, _, address = endpoint.partition("/")
    address = re.split(r"[?#]", address, maxsplit=1)[0]
    if proto.startswith("unixsock"):
        path = Path(address)
        if not path.parent.is_dir():
            return f"folder {path.parent} does not exist: create it or choose another path"
        with socket.socket(socket.AF_UNIX) as s:
            try:
                s.connect(str(path))
            except OSError:
                return None
        return "another process listens on this socket: stop it or choose another path"
    m = _HOST_PORT.match(address)
    if proto not in IP_PROTOCOLS or m is None:
        return None
    host, port = m.group(1).strip("[]"), int(m.group(2))
    kind = socket.SOCK_DGRAM if proto in ("udp", "quic") else socket.SOCK_STREAM
    try:
        family, _, _, _, sockaddr = socket.getaddrinfo(host, port, type=kind)[0]
    except socket.gaierror:
        return (f"host name {host!r} does not resolve: give an address of this machine, e.g. "
                f"{proto}/0.0.0.0:{port}")
    with socket.socket(family, kind) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as Zenoh's listener does
        try:
            s.bind(sockaddr)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                return (f"port {port} is in use (another router?): stop what holds it "
                        "(`ss -ltnp`) or choose another port")
            if exc.errno == errno.EADDRNOTAVAIL:
                return (f"{host} is not an address of this machine: listen on one of its own, "
                        f"e.g. {proto}/0.0.0.0:{port}")
            if exc.errno == errno.EACCES:
                return f"port {port} needs privileges: choose one above 1023"
            return exc.strerror or str(exc)
    return None


def _leaves(tree: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """{"a": {"b": 1}} -> [("a/b", 1)]: nested maps as slash paths (lists are leaves)."""
    out: list[tuple[str, Any]] = []
    for k, v in tree.items():
        path = f"{prefix}/{k}" if prefix else str(k)
        out += _leaves(v, path) if isinstance(v, Mapping) else [(path, v)]
    return out


DRAIN_BUDGET = 4000  # samples taken from one channel per loop turn (`drained`)
# s a session close may take (`close_quietly`): within the launcher's 3 s grace, with room
# for the process to exit after it
CLOSE_WAIT_S = 2.0


def drained(channel: Any, budget: int = DRAIN_BUDGET) -> Iterator[Any]:
    """The samples waiting on a Zenoh channel (``try_recv``), at most ``budget`` of them: what
    arrives faster than a loop handles it waits for the next turn, so no flood keeps the loop
    from its stop check and its other channels."""
    for _ in range(budget):
        if (s := channel.try_recv()) is None:
            return
        yield s


def close_quietly(session: zenoh.Session, name: str, wait_s: float = CLOSE_WAIT_S) -> bool:
    """Close ``session`` within ``wait_s`` seconds; whether it closed. A close that fails or
    outlasts the wait is logged, not raised, and left to a daemon thread: the session has sent
    what it sent, and under 30 % netns loss a close (a hosted router's, an agent's) raised or
    hung past the launcher's grace before the run or the agent wrote what it had."""
    failure: list[str] = []

    def close() -> None:
        try:
            session.close()
        except zenoh.ZError as exc:
            failure.append(str(exc).split(" at ")[0])

    closing = threading.Thread(target=close, name=f"{name} close", daemon=True)
    closing.start()
    closing.join(wait_s)
    if closing.is_alive():
        log(name, f"closing the zenoh session: not done after {wait_s:g} s; going on")
        return False
    if failure:
        log(name, f"closing the zenoh session: {failure[0]}; going on")
    return True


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
            zenoh_says = f"(zenoh: {str(exc).split(' at ')[0]})"
            if unlistenable := listen_failure(opts.endpoints()[1]):  # waiting would not help
                raise SessionError(f"{unlistenable} {zenoh_says}") from None
            if time.monotonic() >= deadline:
                why = trust.diagnose_open_failure(opts.endpoints()[0], opts.credentials)
                raise SessionError(f"zenoh session not opened after {wait_s:g} s: {why} "
                                   f"{zenoh_says}") from None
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
