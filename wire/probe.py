"""``python -m rigidswarm.wire.probe [ENDPOINT]``: a container healthcheck.

Exits 0 when the Zenoh TCP endpoint (default: the first of ``$RIGIDSWARM_CONNECT``, else
``tcp/127.0.0.1:7447``, a local router's port) accepts a connection within one second, 1 when it
does not, 2 when the endpoint is not ``tcp/HOST:PORT``. A client's container is healthy while it
can reach its router; a router's while it listens.
"""

from __future__ import annotations

import os
import socket
import sys

from rigidswarm.wire.session import DEFAULT_ENDPOINT, ENV_CONNECT


def tcp_address(endpoint: str) -> tuple[str, int]:
    """``tcp/HOST:PORT`` → (HOST, PORT); ValueError naming the expected form otherwise.

    >>> tcp_address("tcp/router:7447")
    ('router', 7447)
    """
    proto, _, rest = endpoint.strip().partition("/")
    host, _, port = rest.rpartition(":")
    if proto != "tcp" or not host or not port.isdigit():
        raise ValueError(f"{endpoint!r}: give a Zenoh TCP endpoint tcp/HOST:PORT")
    return host.strip("[]"), int(port)


def reachable(endpoint: str, timeout: float = 1.0) -> bool:
    """Whether ``endpoint`` accepts a TCP connection within ``timeout`` seconds."""
    try:
        with socket.create_connection(tcp_address(endpoint), timeout):
            return True
    except OSError:
        return False


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args[:1] in (["-h"], ["--help"]):
        print(__doc__.strip())
        return 0
    endpoint = args[0] if args else os.environ.get(ENV_CONNECT, DEFAULT_ENDPOINT).split(",")[0]
    try:
        tcp_address(endpoint)
    except ValueError as exc:
        print(f"probe: {exc}", file=sys.stderr)
        return 2
    return 0 if reachable(endpoint) else 1


if __name__ == "__main__":
    sys.exit(main())
