"""Live view options shared by ``rigidswarm run`` and ``rigidswarm watch`` (light: no numpy or
rerun import, so that ``--help`` stays fast); the recorder (`orchestrator.recorder`) opens them.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from urllib.parse import quote

from rigidswarm.orchestrator.errors import UserError

VIEWER_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")


@dataclass(frozen=True)
class LiveView:
    """Where a recording is shown while it is written (besides its .rrd).

    ``serve``: host a gRPC server on ``grpc_port`` and Rerun's web viewer on ``web_port``
    (None: free ports), both on every interface; ``host`` is the name put in the printed URL.
    ``connect``: the gRPC URL of a viewer already running (``rerun+http://HOST:9876/proxy``,
    what a plain ``rerun`` listens on).

    Examples
    --------
    >>> LiveView(serve=True, web_port=9090, grpc_port=9876).enabled
    True
    >>> viewer_url("127.0.0.1", 9090, 9876)
    'http://127.0.0.1:9090/?url=rerun%2Bhttp://127.0.0.1:9876/proxy'
    """

    serve: bool = False
    connect: str | None = None
    web_port: int | None = None
    grpc_port: int | None = None
    host: str = "127.0.0.1"

    def __post_init__(self) -> None:
        if self.serve and self.connect:
            raise UserError("--serve hosts a viewer, the viewer URL streams to a running one: "
                            "give one of them")
        if self.connect is not None and not (self.connect.startswith(VIEWER_SCHEMES)
                                             and self.connect.rstrip("/").endswith("/proxy")):
            raise UserError(f"viewer URL {self.connect!r}: write rerun+http://HOST:PORT/proxy "
                            "(rerun+http://127.0.0.1:9876/proxy for `rerun` on this machine)")
        for name, port in (("--web-port", self.web_port), ("--grpc-port", self.grpc_port)):
            if port is not None and not 0 < port < 65536:
                raise UserError(f"{name} {port}: use a TCP port between 1 and 65535")
        if not self.serve and (self.web_port or self.grpc_port):
            raise UserError("--web-port/--grpc-port choose the ports of --serve: add --serve")

    @property
    def enabled(self) -> bool:
        return self.serve or self.connect is not None


def viewer_url(host: str, web_port: int, grpc_port: int) -> str:
    """The web viewer's address with the gRPC stream it opens (``?url=rerun+http://…/proxy``)."""
    grpc = f"rerun+http://{host}:{grpc_port}/proxy"
    return f"http://{host}:{web_port}/?url={quote(grpc, safe=':/')}"


def add_arguments(p: argparse.ArgumentParser, connect_flag: str = "--connect") -> None:
    """--serve, --web-port, --grpc-port, --public-host and ``connect_flag`` URL."""
    g = p.add_argument_group("live view (Rerun)")
    g.add_argument("--serve", action="store_true",
                   help="host Rerun's gRPC server and web viewer while running and print the "
                   "URL to open (the .rrd is written as well)")
    g.add_argument("--web-port", type=int, default=None, help="web viewer port (default: free)")
    g.add_argument("--grpc-port", type=int, default=None, help="gRPC port (default: free)")
    g.add_argument("--public-host", default="127.0.0.1", metavar="HOST",
                   help="host name in the printed URL, as another machine reaches this one "
                   "(both ports listen on every interface; default 127.0.0.1)")
    g.add_argument(connect_flag, dest="viewer", default=None, metavar="URL",
                   help="stream to a Rerun viewer that is already running, e.g. "
                   "rerun+http://127.0.0.1:9876/proxy (start one with `rerun`)")


def from_args(args: argparse.Namespace) -> LiveView:
    return LiveView(serve=args.serve, connect=args.viewer, web_port=args.web_port,
                    grpc_port=args.grpc_port, host=args.public_host)
