"""Agent processes forked from a preloaded server instead of started by fork+exec.

A `python -m rigidswarm.agent` process spends ~0.3 s of CPU importing Zenoh and the agent
before its first tick; two hundred of them started at once held a 2-core machine at load 400
for minutes (issue 29, point 6). Here the agents are still one OS process each, but each is
forked by a server (``multiprocessing``'s forkserver context) that imported those modules
once, so a child starts at its session's open. The server is itself exec'ed fresh by the
orchestrator (never a fork of its Zenoh-threaded process) and holds one thread when it forks:
no Zenoh session, no runtime, and no numpy unless the swarm has bodies (`BODY_PRELOAD`: a
point agent never imports it; a body agent spends ~0.2 s of CPU on it). numpy's OpenBLAS pool
is then a second, idle thread of the server; a forked child starts with the forking thread
only, and OpenBLAS starts its pool again in the child on first use (a child's matrix product
runs on 2 threads).

A forked agent runs what `python -m rigidswarm.agent ARGS` runs, with the environment, log
file and own session (``setsid``) a `ProcessGroup` child gets; `ForkedProcess` is the handle
the group keeps for it, with `subprocess.Popen`'s ``pid``/``poll``/``wait``/``returncode``.
Its parent is the server, which exits when the orchestrator does (or when the group closes,
`stop_server`); the agent's `die_with_parent` then ends it. Its command line reads as the agent
command it runs (`show_command_line`), so ``ps`` and ``pgrep -f`` find it as they find an
exec'ed agent.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import subprocess
import sys
from collections.abc import Mapping, Sequence
from multiprocessing.process import BaseProcess
from pathlib import Path

AGENT_MODULE = "rigidswarm.agent"
# imported once by the server: what a point agent's process imports before its first tick
PRELOAD = ("rigidswarm.orchestrator.forkserver", "rigidswarm.agent.__main__", "zenoh", "msgpack")
# and what a body agent's adds (`agent.body`: the safety filter and `model.bodies`, on numpy)
BODY_PRELOAD = ("numpy", "rigidswarm.agent.body")


FORK_FROM = 3  # "auto" forks swarms this large (the server's own start, 0.1-0.3 s of CPU, costs
# about one exec'ed agent's imports; a 10-agent run spent 2.4 of its 6.4 CPU s in agents)
_started_tracker = False  # multiprocessing's resource tracker came up with our server


def spawn_method(spawn: str, n: int, placed: bool) -> str:
    """``[run] spawn`` ("auto", "fork" or "exec") for ``n`` agents resolved to "fork" or "exec".
    ``placed``: each process is wrapped into its place (``ip netns exec``), which a fork from
    one server cannot do: "auto" then execs and "fork" is a ValueError naming the fix."""
    if spawn == "fork" and placed:
        raise ValueError('[run].spawn = "fork": agents placed in network namespaces are started '
                         'through `ip netns exec`, which a fork cannot do; use spawn = "exec" '
                         'or "auto"')
    if spawn == "auto":
        return "fork" if n >= FORK_FROM and not placed else "exec"
    return spawn


def forkable(argv: Sequence[str]) -> bool:
    """True for the command of an agent this interpreter can fork instead:
    ``[sys.executable, "-m", "rigidswarm.agent", ...]``."""
    return len(argv) >= 3 and argv[0] == sys.executable and list(argv[1:3]) == ["-m",
                                                                               AGENT_MODULE]


def _context(preload: Sequence[str]) -> multiprocessing.context.BaseContext:
    from multiprocessing import resource_tracker

    global _started_tracker
    tracker = getattr(resource_tracker, "_resource_tracker", None)
    if tracker is not None and getattr(tracker, "_pid", None) is None:
        _started_tracker = True  # the server's start will start it
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload([*PRELOAD, *preload])  # takes effect when the server first starts
    return ctx


def _run_agent(args: list[str], env: dict[str, str], log: str) -> None:
    """In the forked child: become what ``python -m rigidswarm.agent ARGS`` would be."""
    _drop_server_liveness()
    os.setsid()  # its own process group, like start_new_session: a terminal's ^C is not its
    fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    os.close(null)
    sys.stdout.reconfigure(line_buffering=True)  # PYTHONUNBUFFERED is read at start-up only
    sys.stderr.reconfigure(line_buffering=True)
    os.environ.clear()
    os.environ.update(env)
    sys.argv = [AGENT_MODULE, *args]
    show_command_line([sys.executable, "-m", AGENT_MODULE, *args])
    from rigidswarm.agent.__main__ import exit_with_cli

    exit_with_cli(args)


def show_command_line(argv: Sequence[str]) -> None:
    """Rewrite this process's command line in place (the bytes /proc/PID/cmdline, ps and
    ``pgrep -f`` read, between the kernel's arg_start and arg_end), cut to the room there: a
    forked agent shows the ``python -m rigidswarm.agent ...`` it runs, as an exec'ed one does,
    not the server's. Python keeps its own copies of argv, so nothing reads these bytes back."""
    try:  # fields 48 and 49 of /proc/self/stat (Linux >= 3.5), counted after the name's ")"
        fields = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        start, end = int(fields[45]), int(fields[46])
    except (OSError, IndexError, ValueError):
        return
    if end <= start:
        return
    room = end - start
    text = "\0".join(argv).encode(errors="replace")[:room - 1]
    ctypes.memmove(start, text.ljust(room, b"\0"), room)


def stop_server() -> None:
    """Stop the fork server of this process, and multiprocessing's resource tracker if the
    server started it (both are this process's children: an orchestrator hosted in a longer-
    lived process, e.g. a test runner, must not leave them behind); the next fork starts a
    fresh server with its own preload. Only after every forked child has been reaped."""
    from multiprocessing import forkserver, resource_tracker

    global _started_tracker
    server = getattr(forkserver, "_forkserver", None)
    if getattr(server, "_forkserver_pid", None) is None:
        return
    with contextlib.suppress(OSError, ChildProcessError):
        server._stop()  # type: ignore[union-attr]
    tracker = getattr(resource_tracker, "_resource_tracker", None)
    if _started_tracker and tracker is not None and getattr(tracker, "_pid", None) is not None:
        with contextlib.suppress(OSError, ChildProcessError):
            tracker._stop()
    _started_tracker = False


def _drop_server_liveness() -> None:
    """Close the orchestrator's end of the server's liveness pipe, which the server hands every
    child (for children that start servers of their own): held by an agent, it would keep the
    server, and through its parent-death signal the agent itself, alive after the orchestrator
    died (found SIGKILLing one)."""
    from multiprocessing import forkserver

    server = getattr(forkserver, "_forkserver", None)
    fd = getattr(server, "_forkserver_alive_fd", None)
    if isinstance(fd, int):
        os.close(fd)
        server._forkserver_alive_fd = None  # type: ignore[union-attr]


class ForkedProcess:
    """A `subprocess.Popen`-like handle of an agent forked by the server (see the module)."""

    def __init__(self, argv: Sequence[str], env: Mapping[str, str], log: Path,
                 preload: Sequence[str] = ()) -> None:
        """``preload``: modules the server imports besides `PRELOAD` (e.g. `BODY_PRELOAD`),
        if this is the first agent it forks."""
        if not forkable(argv):
            raise ValueError(f"not an agent command this interpreter can fork: {list(argv)}")
        self.args = list(argv)
        # daemon: if the orchestrator exits without stopping it, multiprocessing's exit hook
        # terminates it rather than waiting for it
        self._process: BaseProcess = _context(preload).Process(
            target=_run_agent, args=(list(argv[3:]), dict(env), str(log)), daemon=True,
            name=f"agent:{log.stem}")
        self._process.start()

    @property
    def pid(self) -> int:
        pid = self._process.pid
        assert pid is not None  # started in __init__
        return pid

    @property
    def returncode(self) -> int | None:
        return self._process.exitcode

    def poll(self) -> int | None:
        return self._process.exitcode

    def wait(self, timeout: float | None = None) -> int:
        self._process.join(timeout)
        code = self._process.exitcode
        if code is None:
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return code
