"""Process management for a run: the router, the designer and N agents as real OS processes.

Children are started with `subprocess.Popen` (fork+exec in C, no Python code runs between them,
so starting them after ``zenoh.open`` is safe; the ``multiprocessing`` fork start method is
not), each in its own session (``start_new_session``) so that a Ctrl-C in the terminal reaches
only the orchestrator, which then stops them in order. `ProcessGroup` is a context manager:
leaving it — normally, by an exception or by KeyboardInterrupt — sends SIGTERM to every child
still running, waits ``grace`` seconds, then SIGABRTs the rest (an agent writes where it hangs),
waits `STACK_DUMP_S` and SIGKILLs them, and reaps them. No orphan is ever
left: the group also kills a child's own descendants (its process group). With ``fork``,
agent commands are forked from a preloaded server instead (`orchestrator.forkserver`): the same
process, environment and log, without each agent's ~0.3 s of imports.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from rigidswarm.orchestrator.forkserver import ForkedProcess, forkable, stop_server
from rigidswarm.wire.supervise import ENV_PARENT_PID

STACK_DUMP_S = 1.0  # s a stuck child has, after SIGABRT, to write its stacks before SIGKILL


def free_port() -> int:
    """A TCP port on 127.0.0.1 that the OS just reported free."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen | ForkedProcess
    logs: tuple[IO[bytes], ...] = ()
    exits: list[int] = field(default_factory=list)  # return codes of earlier incarnations

    @property
    def pid(self) -> int:
        return self.proc.pid

    def running(self) -> bool:
        return self.proc.poll() is None


class ProcessGroup:
    """Spawn and stop named child processes; logs go to ``logdir/<name>.log``."""

    def __init__(self, logdir: Path, grace: float = 3.0, env: dict[str, str] | None = None,
                 wrap: Callable[[str, list[str]], Sequence[str]] | None = None,
                 env_of: Callable[[str], dict[str, str]] | None = None,
                 fork: bool = False, preload: Sequence[str] = ()) -> None:
        """``wrap`` (name, argv) -> argv, if given, rewrites each command before it starts
        (e.g. ``ip netns exec NS ...`` to place it in a network namespace); ``env_of`` (name)
        -> dict adds to a child's environment (e.g. its own credentials); ``fork``: agent
        commands are forked from the preloaded server (never with ``wrap``: a fork cannot
        enter another namespace), from a server that imported ``preload`` too (e.g.
        `forkserver.BODY_PRELOAD`)."""
        if fork and wrap is not None:
            raise ValueError("fork=True cannot place children with wrap")
        self.wrap = wrap
        self.fork = fork
        self.preload = tuple(preload)
        self.env_of = env_of
        self.logdir = Path(logdir)
        self.logdir.mkdir(parents=True, exist_ok=True)
        self.grace = grace
        # Children ask the kernel to end them when we die (`wire.supervise.die_with_parent`).
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", ENV_PARENT_PID: str(os.getpid()),
                    **(env or {})}
        self.children: dict[str, Child] = {}

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def spawn(self, name: str, argv: Sequence[str]) -> Child:
        """Start ``argv`` as child ``name`` (restarting a stopped child of that name)."""
        old = self.children.get(name)
        if old is not None and old.running():
            raise RuntimeError(f"{name} is already running (pid {old.pid})")
        argv = list(argv) if self.wrap is None else list(self.wrap(name, list(argv)))
        env = {**self.env, **(self.env_of(name) if self.env_of else {})}
        if self.fork and forkable(argv):
            # the child opens its log itself
            child = Child(name, argv, ForkedProcess(argv, env, self.logdir / f"{name}.log",
                                                   self.preload))
        else:
            child = Child(name, argv, *self._popen(argv, env, self.logdir / f"{name}.log"))
        if old is not None:
            child.exits = [*old.exits, old.proc.returncode]
            self._close_logs(old)
        self.children[name] = child
        return child

    @staticmethod
    def _popen(argv: list[str], env: dict[str, str],
               path: Path) -> tuple[subprocess.Popen, tuple[IO[bytes], ...]]:
        log = open(path, "ab")  # noqa: SIM115 - closed in close()
        try:
            proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log,
                                    stderr=subprocess.STDOUT, env=env, start_new_session=True,
                                    close_fds=True)
        except BaseException:  # no child to own the log: close it here (e.g. no such program)
            log.close()
            raise
        return proc, (log,)

    def signal(self, name: str, sig: int) -> bool:
        """Send ``sig`` to child ``name`` (its process group); False if it is not running."""
        child = self.children.get(name)
        if child is None or not child.running():
            return False
        _signal_group(child.pid, sig)
        return True

    def stop(self, name: str, grace: float | None = None) -> int | None:
        """SIGTERM, then SIGKILL after ``grace`` s; returns the exit code."""
        child = self.children.get(name)
        if child is None:
            return None
        self._stop([child], self.grace if grace is None else grace)
        return child.proc.returncode

    def kill(self, name: str) -> int | None:
        """SIGKILL child ``name`` now and reap it (a crash, as a fault)."""
        if self.signal(name, signal.SIGKILL):
            return self.children[name].proc.wait()
        return None

    def history(self) -> dict[str, list[int | None]]:
        """Exit codes of every incarnation of every child (None: still running)."""
        return {name: [*c.exits, c.proc.poll()] for name, c in self.children.items()}

    def _stop(self, children: Sequence[Child], grace: float) -> None:
        for c in children:
            if c.running():
                _signal_group(c.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace
        for c in children:
            try:
                c.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                # stuck: SIGABRT first, so that a child with faulthandler on (an agent) writes
                # where it hangs into its log (an agent under 30 % netns loss hung, unexplained)
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.kill(c.pid, signal.SIGABRT)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    c.proc.wait(STACK_DUMP_S)
                _signal_group(c.pid, signal.SIGKILL)
                c.proc.wait()
            # A descendant that outlived its parent would be an orphan: take the group down.
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(c.pid, signal.SIGKILL)

    def close(self, grace: float | None = None) -> None:
        """Stop every child (SIGTERM, grace, SIGKILL) and close the logs; idempotent. Signals
        arriving meanwhile (a second Ctrl-C) do not interrupt the cleanup."""
        with _deferred_signals():
            self._stop(list(self.children.values()), self.grace if grace is None else grace)
            for c in self.children.values():
                self._close_logs(c)
            if any(isinstance(c.proc, ForkedProcess) for c in self.children.values()):
                stop_server()  # its children are all reaped: it would outlive the run

    @staticmethod
    def _close_logs(c: Child) -> None:
        for f in c.logs:
            with contextlib.suppress(OSError):
                f.close()


def _signal_group(pid: int, sig: int) -> None:
    """``sig`` to the process group ``pid`` leads, or to ``pid`` alone while it has none yet (a
    forked agent before its ``setsid``); nothing if it is gone."""
    try:
        os.killpg(pid, sig)
    except ProcessLookupError:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, sig)


@contextlib.contextmanager
def _deferred_signals() -> Iterator[None]:
    """Ignore SIGINT/SIGTERM for the duration (main thread only), then restore the handlers."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous: dict[int, Any] = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, signal.SIG_IGN)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def router_session(endpoint: str, swarm_trust: Any = None,
                   lease_ms: int | None = None) -> Iterator[Any]:
    """Host the Zenoh router in this process (mode "router" listening on ``endpoint``); the
    session is also the orchestrator's own, for the recorder and the fault publisher. With a
    `wire.trust.SwarmTrust` the router admits only members and applies the swarm's access
    control. ``lease_ms``: the lease it announces (how soon the routers and clients linked
    to it notice it is cut off; Zenoh's default 10 s when None)."""
    import re

    from rigidswarm.orchestrator.errors import UserError
    from rigidswarm.wire.session import SessionError, ZenohOptions, close_quietly, open_session

    fragments = () if swarm_trust is None else (swarm_trust.router_config(),)
    try:
        session = open_session(ZenohOptions(mode="router", listen=(endpoint,),
                                            fragments=fragments, lease_ms=lease_ms),
                               wait_s=0.0, name="router")
    except SessionError as exc:  # it says "no router listens": true of clients, not of us
        why = re.search(r":\d+: ([^:()\[\]]+?) \(os error", str(exc))  # the OS's reason
        raise UserError(f"cannot host the Zenoh router on {endpoint}: "
                        f"{why.group(1) if why else exc}; free that port or choose another "
                        "(rigidswarm run --port; without it a free one is chosen)") from None
    try:
        yield session
    finally:
        close_quietly(session, "router")


def scenario_trust(scenario: Any, trust_dir: Any, source: Any) -> Any:
    """The trust folder ``trust_dir`` (`wire.trust.read_swarm_trust`) checked against the
    scenario's swarm name and size; UserError naming the fix otherwise."""
    from rigidswarm.orchestrator.errors import UserError
    from rigidswarm.wire.trust import WORLD, TrustError, read_swarm_trust

    try:
        t = read_swarm_trust(trust_dir)
    except TrustError as exc:
        raise UserError(str(exc)) from None
    n = scenario.formation.positions.shape[0]
    if (t.swarm, t.n_agents) != (scenario.swarm, n):
        raise UserError(f"trust folder {trust_dir} is for swarm {t.swarm!r} with "
                        f"{t.n_agents} agents, the scenario has {scenario.swarm!r} with {n}; "
                        f"make one with 'rigidswarm trust --scenario {source} "
                        f"--out {trust_dir}'")
    if scenario.run.robots is not None and not t.member_file(WORLD).is_file():
        raise UserError(f"trust folder {trust_dir} has no credentials for `rigidswarm world` "
                        f"([run] robots): make it again with 'rigidswarm trust --scenario "
                        f"{source} --out {trust_dir}'")
    return t


def member_env(swarm_trust: Any, name: str) -> dict[str, str]:
    """The environment that gives process ``name`` (``designer``, ``world``, ``agent-<i>``) its own
    credentials file of ``swarm_trust``."""
    from rigidswarm.wire import trust

    user = name if name in (trust.DESIGNER, trust.WORLD) else \
        trust.agent_user(int(name.split("-")[1]))
    return {trust.ENV_CREDENTIALS: str(swarm_trust.member_file(user))}


@contextlib.contextmanager
def client_session(endpoint: str, wait_s: float = 30.0) -> Iterator[Any]:
    """A client session to a router run elsewhere (``rigidswarm run --attach``); credentials
    from the environment (`wire.trust.load_credentials`)."""
    from rigidswarm.wire.session import ZenohOptions, open_session
    from rigidswarm.wire.trust import load_credentials

    opts = ZenohOptions(mode="client", connect=(endpoint,), credentials=load_credentials())
    with open_session(opts, wait_s=wait_s, name="orchestrator") as session:
        yield session
