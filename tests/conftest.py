"""Process fixtures shared by the multi-process tests: a free loopback port, a real Zenoh router
process, spawning/cleaning up real child processes, and a check that no test leaves a process
behind (autouse: any child of the test runner still alive after a test fails it, and is killed).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import pytest
from hypothesis import settings

from rigidswarm.orchestrator.launch import free_port  # re-exported for the tests
from rigidswarm.testing import Swarm

# Property tests draw the same examples on every run (a landing does not hang on a new one):
# HYPOTHESIS_PROFILE=explore draws fresh ones, as the hunts that found the projection's and the
# cells' edge cases did. No deadline: a busy machine is not a failing example.
settings.register_profile("rigidswarm", deadline=None, derandomize=True, print_blob=True)
settings.register_profile("explore", deadline=None, derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "rigidswarm"))

ROOT = Path(__file__).resolve().parents[1]


# A TCP echo server and a client that prints the reply or the error's type, run inside network
# namespaces by the netns and sites tests (argv: address; the client also its timeout in s).
ECHO_SERVER = """
import socket, sys
s = socket.create_server((sys.argv[1], 9000))
print("listening", flush=True)
s.settimeout(20)
while True:
    try:
        c, _ = s.accept()
    except TimeoutError:
        break
    with c:
        c.sendall(c.recv(64))
"""
ECHO_CLIENT = """
import socket, sys
try:
    with socket.create_connection((sys.argv[1], 9000), timeout=float(sys.argv[2])) as c:
        c.sendall(b"ping")
        print(c.recv(64).decode())
except OSError as exc:
    print(type(exc).__name__)
"""


def listening_addresses(port: int) -> set[str]:
    """The IPv4 addresses a TCP socket of this machine listens on at ``port`` ("0.0.0.0": every
    interface), read from /proc/net/tcp (state 0A is LISTEN; addresses are little-endian hex)."""
    found = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        addr, hex_port = local.split(":")
        if state == "0A" and int(hex_port, 16) == port:
            found.add(".".join(str(int(addr[k:k + 2], 16)) for k in (6, 4, 2, 0)))
    return found


def next_sample(sub: Any, timeout: float, why: str = "") -> Any:
    """The next sample of a Zenoh channel subscriber ``sub`` within ``timeout`` s (a bare
    ``recv()`` blocks for ever when nothing comes); AssertionError naming ``why`` otherwise."""
    deadline = time.monotonic() + timeout
    while (s := sub.try_recv()) is None:
        assert time.monotonic() < deadline, f"nothing received within {timeout} s {why}"
        time.sleep(0.01)
    return s


def child_pids(parent: int | None = None) -> set[int]:
    """Live (non-zombie) children of ``parent`` (default: this process), read from /proc."""
    parent = os.getpid() if parent is None else parent
    out = set()
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == parent and fields[0] != "Z":
            out.add(int(entry))
    return out


class Processes:
    """Spawns real child processes (``sys.executable -m module ...``, never fork after zenoh)
    with stdout/stderr in files under ``logdir``, each in its own process group; `close` stops
    them all: SIGTERM, then SIGKILL after ``grace`` seconds, then SIGKILL to each group, so a
    grandchild (the viewer binary `rerun_cli` execs) does not outlive the test."""

    def __init__(self, logdir: Path) -> None:
        self.logdir = logdir
        self.procs: list[tuple[subprocess.Popen, str]] = []

    def spawn(self, module: str, *args: str, name: str | None = None,
              env: dict[str, str] | None = None, python: str = sys.executable,
              cwd: Path = ROOT) -> subprocess.Popen:
        name = name or f"{module}-{len(self.procs)}"
        out = open(self.logdir / f"{name}.out", "wb")  # noqa: SIM115 - closed in close()
        err = open(self.logdir / f"{name}.err", "wb")  # noqa: SIM115
        proc = subprocess.Popen(
            [python, "-m", module, *args], cwd=cwd, stdout=out, stderr=err,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
            start_new_session=True,
        )
        proc._log_files = (out, err)  # type: ignore[attr-defined]
        self.procs.append((proc, name))
        return proc

    def log(self, name: str, stream: str = "err") -> str:
        return (self.logdir / f"{name}.{stream}").read_text(errors="replace")

    def wait_all(self, procs: Sequence[subprocess.Popen], timeout: float) -> list[int | None]:
        """Wait for ``procs`` to exit by themselves; None for those still running at the end."""
        deadline = time.monotonic() + timeout
        codes: list[int | None] = []
        for p in procs:
            try:
                codes.append(p.wait(max(0.0, deadline - time.monotonic())))
            except subprocess.TimeoutExpired:
                codes.append(None)
        return codes

    def close(self, grace: float = 3.0) -> None:
        for p, _ in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for p, _ in self.procs:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for p, _ in self.procs:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.pid, signal.SIGKILL)
            for f in p._log_files:  # type: ignore[attr-defined]
                f.close()


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Processes]:
    group = Processes(tmp_path)
    try:
        yield group
    finally:
        group.close()


def start_router(group: Processes, port: int | None = None, *extra: str,
                 timeout: float = 15.0) -> str:
    """Start ``python -m rigidswarm.wire.router`` on a free port; returns its endpoint once it printed
    ``router ready``."""
    endpoint = f"tcp/127.0.0.1:{port or free_port()}"
    proc = group.spawn("rigidswarm.wire.router", "--listen", endpoint, *extra, name="router")
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if "router ready" in group.log("router", "out"):
            return endpoint
        if proc.poll() is not None:
            raise RuntimeError(f"router exited {proc.returncode}: {group.log('router')}")
        time.sleep(0.05)
    raise RuntimeError(f"router not ready after {timeout} s: {group.log('router')}")


@pytest.fixture
def router(procs: Processes) -> str:
    """The endpoint (``tcp/127.0.0.1:PORT``) of a fresh router process for this test."""
    return start_router(procs)


def run_netns(argv: Sequence[str], timeout: float) -> tuple[subprocess.CompletedProcess[str],
                                                            list[str]]:
    """``argv`` (a ``rigidswarm netns`` command) run to its end within ``timeout`` s, from the
    repository root, output captured; with the namespaces of *its* lab still present after it
    (``rsnet<its pid>-*``: another test's lab may come and go meanwhile, on another worker)."""
    from rigidswarm.orchestrator.netns import NETNS_DIR

    with subprocess.Popen(list(argv), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True) as proc:
        try:
            out, err = proc.communicate(timeout=timeout)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    left = sorted(p.name for p in NETNS_DIR.glob(f"rsnet{proc.pid}-*")) \
        if NETNS_DIR.is_dir() else []
    return subprocess.CompletedProcess(list(argv), proc.returncode, out, err), left

class FigurelessSwarm(Swarm):
    """The plugin's ``swarm`` (rigidswarm.testing), but a scenario without a ``[record]``
    ``figures`` of its own writes no PNGs: matplotlib's figures cost a run ~1 CPU s and no test
    of this fixture reads them (test_operator_sweep and test_live_view check them)."""

    def scenario_dict(self, scenario: Mapping[str, Any] | str | Path,
                      faults: Sequence[Mapping[str, Any]] = ()) -> dict[str, Any]:
        data = super().scenario_dict(scenario, faults)
        data["record"] = {"figures": False, **data.get("record", {})}
        return data


@pytest.fixture
def swarm(tmp_path: Path) -> Iterator[Swarm]:
    """Fly a real swarm, figures off unless asked: ``swarm.run(scenario, faults=[...])``."""
    yield FigurelessSwarm(tmp_path)

@pytest.fixture(autouse=True)
def no_leftover_processes() -> Iterator[None]:
    """Fail a test that leaves a child process running (and kill the leftovers)."""
    before = child_pids()
    yield
    deadline = time.monotonic() + 2.0
    left = child_pids() - before
    while left and time.monotonic() < deadline:
        time.sleep(0.05)
        left = child_pids() - before
    for pid in left:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    assert not left, f"test left processes behind: {sorted(left)}"
