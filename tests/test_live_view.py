"""Watching swarms: `rigidswarm watch` joins a swarm another process started, `rigidswarm run
--serve` shows a run live in Rerun's web viewer, opened here by a real headless Chromium
(Debian's package, driven by Playwright; no browser is downloaded), and the progress of a run
without a terminal is one plain line per tenth."""

from __future__ import annotations

import io
import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.request
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rigidswarm.orchestrator.progress import Progress
from rigidswarm.orchestrator.recorder import POSITIVE, rrd_contents, verify_rrd
from tests.conftest import listening_addresses

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
ARTIFACTS = Path(os.environ.get("RIGIDSWARM_ARTIFACTS", ROOT / "runs" / "test-artifacts"))


def test_progress_off_a_terminal_is_one_line_per_tenth() -> None:
    out = io.StringIO()  # not a TTY, like a CI log or `docker compose logs`
    p = Progress(100.0, True, stream=out)
    for k in range(0, 1001):
        p.show(0.1 * k, 1.0 / (k + 1), 0, 6, 6)
    p.show(100.0, 1e-6, 0, 6, 6, force=True)  # the final call of a run adds nothing
    p.end()
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert [line.split("%")[0].strip() for line in lines] == [f"{10.0 * k:.1f}" for k in range(11)]
    cut = io.StringIO()
    q = Progress(100.0, True, stream=cut)
    q.show(0.0, 1.0, 0, 6, 6)
    q.show(43.0, 1.0, 0, 6, 6)
    q.show(43.5, 1.0, 0, 5, 6, force=True)  # interrupted at 43.5 %: a last line says so
    assert [line.split("%")[0].strip() for line in cut.getvalue().splitlines()] == \
        ["0.0", "43.0", "43.5"]  # the first status past 40 %, then the last one


def _scenario(tmp: Path, body: str) -> tuple[Path, str]:
    name = f"t{uuid.uuid4().hex[:10]}"
    path = tmp / f"{name}.toml"
    path.write_text(f'name = "{name}"\n' + body)
    return path, name


POLYGON = """
[formation]
shape = "polygon-10"
[design]
redesign = true
stale_after = 0.3
[run]
mode = "async"
rate = 25
dt = 0.25
gain = 1.0
duration = 80
seed = 4
spread = 0.5
[[faults]]
t = 20
cut = [0, 1]
"""


def _wait_line(path: Path, pattern: str, timeout: float, proc: subprocess.Popen) -> re.Match:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = re.search(pattern, path.read_text(errors="replace")) if path.exists() else None
        if m:
            return m
        if proc.poll() is not None:
            break
        time.sleep(0.2)
    raise AssertionError(f"no {pattern!r} in {path}: {path.read_text(errors='replace')[-2000:]}")


@pytest.mark.slow
def test_watch_records_a_swarm_that_another_process_runs(tmp_path: Path, procs) -> None:
    """`rigidswarm run` hosts the router and flies polygon-10 with a cut; `rigidswarm watch`
    joins it knowing only the swarm's name and endpoint, and stops at the run's `stop`."""
    from conftest import free_port

    scenario, swarm = _scenario(tmp_path, POLYGON)
    port = free_port()
    run = procs.spawn("rigidswarm.orchestrator.cli", "run", str(scenario), "--port", str(port),
                      "--out", str(tmp_path / "run"), "--no-progress", name="run")
    watch = procs.spawn("rigidswarm.orchestrator.cli", "watch", "--swarm", swarm, "--connect",
                        f"tcp/127.0.0.1:{port}", "--out", str(tmp_path / "watch"), "--timeout",
                        "90", name="watch")
    codes = procs.wait_all([run, watch], timeout=240)
    assert codes == [0, 0], procs.log("run")[-2000:] + procs.log("watch")[-2000:]
    ran = json.loads((tmp_path / "run" / "summary.json").read_text())
    seen = json.loads((tmp_path / "watch" / "summary.json").read_text())
    assert seen["watched"] and seen["n_agents"] == 10 and seen["converged"] and ran["converged"]
    assert len(seen["epochs"]) == len(ran["epochs"]) >= 2  # the cut was healed by a new epoch
    assert [e["n_edges"] for e in seen["epochs"]] == [e["n_edges"] for e in ran["epochs"]]
    kinds = [e["kind"] for e in seen["events"]]
    assert "fault" in kinds and "stop" in kinds
    # no death in flight; an agent ending its own run a moment before the stop reached the
    # watcher is logged as a death at the stop's instant (a known race, docs/live-view.md)
    t_stop = next(e["t"] for e in seen["events"] if e["kind"] == "stop")
    assert not [e for e in seen["events"] if e["kind"] == "death" and e["t"] < t_stop - 1.0], kinds
    log = procs.log("watch")
    assert "[fault] cut on 0-1" in log and "converged" in log
    assert "wrote run.rrd, summary.json, error.png, epochs.png in" in log  # what it wrote
    rrd = tmp_path / "watch" / "run.rrd"
    ok, text = verify_rrd(rrd)
    assert ok, text
    c = rrd_contents(rrd)
    rows = c.column("/swarm/agents", "Points2D:positions")
    assert max(len(r) for r in rows) == 10 and np.isfinite(np.array(rows[-1])).all()
    assert any("[fault] cut on 0-1" in e for e in c.events)
    assert (tmp_path / "watch" / "error.png").stat().st_size > 0


def test_run_streams_to_a_viewer_that_is_already_running(tmp_path: Path, procs) -> None:
    """`run --connect URL` sends the stream to a running Rerun (here `rerun --port P --save F`,
    which keeps what it receives) and still writes its own .rrd: both hold the same frames."""
    from conftest import free_port

    grpc = free_port()
    viewer = procs.spawn("rerun_cli", "--port", str(grpc), "--save", str(tmp_path / "got.rrd"),
                         name="viewer")
    scenario, _ = _scenario(tmp_path, POLYGON.replace("duration = 80", "duration = 40")
                            .replace("t = 20\ncut = [0, 1]", "t = 5\nloss = {p = 0.1}"))
    _wait_line(tmp_path / "viewer.err", "Listening for gRPC", 60, viewer)
    run = procs.spawn("rigidswarm.orchestrator.cli", "run", str(scenario), "--connect",
                      f"rerun+http://127.0.0.1:{grpc}/proxy", "--out", str(tmp_path / "run"),
                      "--no-progress", name="run")
    assert procs.wait_all([run], timeout=180) != [None], procs.log("run")[-2000:]
    assert f"live view: rerun+http://127.0.0.1:{grpc}/proxy" in procs.log("run")
    viewer.send_signal(signal.SIGINT)
    procs.wait_all([viewer], timeout=30)
    own, got = rrd_contents(tmp_path / "run" / "run.rrd"), rrd_contents(tmp_path / "got.rrd")
    assert own.rows["/swarm/agents"] > 20
    assert got.rows.get("/swarm/agents") == own.rows["/swarm/agents"]
    assert got.events == own.events


def test_watch_joins_a_guarded_swarm_as_the_recorder(tmp_path: Path, procs) -> None:
    """A swarm started by hand behind a router with logins and access control (xiao-6 with
    leaders): `watch --serve` logs in as `recorder`, records it to convergence and serves it
    on loopback only, and Ctrl-C ends it with a complete recording."""
    from conftest import start_router

    from rigidswarm.wire.trust import DESIGNER, ENV_CREDENTIALS, RECORDER, agent_user, write_swarm_trust

    swarm, n = "guarded", 6
    trust = write_swarm_trust(tmp_path / "trust", swarm, n)
    endpoint = start_router(procs, None, "--trust", str(trust.root))
    watch = procs.spawn("rigidswarm.orchestrator.cli", "watch", "--swarm", swarm, "--connect",
                        endpoint, "--out", str(tmp_path / "watch"), "--no-figures", "--serve",
                        name="watch", env={ENV_CREDENTIALS: str(trust.member_file(RECORDER))})
    procs.spawn("rigidswarm.orchestrator.cli", "designer", "--swarm", swarm, "--formation",
                "xiao-6", "--leaders", "0,1,2", "--connect", endpoint, name="designer",
                env={ENV_CREDENTIALS: str(trust.member_file(DESIGNER))})
    agents = [procs.spawn("rigidswarm.agent", "--swarm", swarm, "--id", str(i), "--connect",
                          endpoint, "--mode", "async", "--rate", "50", "--dt", "1.0", "--gain",
                          "1.5", "--steps", "400", name=f"agent-{i}",
                          env={ENV_CREDENTIALS: str(trust.member_file(agent_user(i)))})
              for i in range(n)]
    assert procs.wait_all(agents, timeout=120) == [0] * n, procs.log("agent-0")[-2000:]
    _wait_line(tmp_path / "watch.err", r"\[exit\]|\[death\] agent 5", 30, watch)
    # served behind the swarm's logins: on loopback only, and the line says so (issue 28.4)
    url = _wait_line(tmp_path / "watch.err", r"live view: (http://\S+) \(this machine only, "
                     r"the swarm is guarded", 5, watch).group(1)
    _served_on_loopback(url)
    # the web viewer answers (that it renders a stream served by the same recorder is the
    # browser test below, of `run --serve`)
    with urllib.request.urlopen(url, timeout=30) as page:
        assert page.status == 200 and b"rerun" in page.read().lower()
    watch.send_signal(signal.SIGINT)
    assert procs.wait_all([watch], timeout=60) == [130], procs.log("watch")[-2000:]
    seen = json.loads((tmp_path / "watch" / "summary.json").read_text())
    assert seen["interrupted"] and seen["n_agents"] == n and seen["bad_messages"] == 0
    assert seen["final_tracking_error"] < 1e-3  # the leaders hold still: the target is P itself
    last = (tmp_path / "watch.err").read_text().strip().splitlines()[-1]
    assert f"watch {swarm}: stopped (signal) at t = " in last and "under the tolerance" in last, last
    ok, text = verify_rrd(tmp_path / "watch" / "run.rrd")
    assert ok, text
    rows = rrd_contents(tmp_path / "watch" / "run.rrd").column("/swarm/agents",
                                                               "Points2D:labels")
    # the leaders' labels while all six fly (as the agents end their steps one by one the
    # designer reads deaths and promotes others: the last rows may name other leaders)
    full = [r for r in rows if len(r) == n]
    assert full and full[0][:3] == ["L0", "L1", "L2"] and full[0][3:] == ["3", "4", "5"]


def test_watch_refuses_credentials_of_another_member(tmp_path: Path) -> None:
    env = {**os.environ, "RIGIDSWARM_USER": "agent-0", "RIGIDSWARM_PASSWORD": "x"}
    proc = subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", "watch", "--swarm",
                           "s1", "--out", str(tmp_path / "w")], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "'recorder'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "w").exists()


CUBE = """
[formation]
shape = "cube"
[run]
mode = "async"
rate = 20
dt = 0.05
gain = 1.0
duration = 3000
seed = 2
spread = 0.5
"""


def _link_pixels(png: Path) -> int:
    """Pixels of the view region (left 60 % below the top bar) in the colour of ω > 0 links."""
    from PIL import Image

    a = np.asarray(Image.open(png).convert("RGB")).astype(int)
    view = a[40:-40, : int(0.6 * a.shape[1])]
    return int((np.abs(view - np.array(POSITIVE)).sum(axis=2) < 60).sum())


def _browser() -> Any:
    """Playwright's sync API driving Debian's Chromium, or skip saying what is missing."""
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: Debian's chromium is not installed (`make sysdeps` "
                    "as root installs it)")
    return pytest.importorskip("playwright.sync_api",
                               reason="playwright is not installed (pip install -e '.[dev]')")


def _viewer_shows_swarm(url: str, alive: Callable[[], bool], name: str) -> int:
    """Open the live view ``url`` in headless Chromium and screenshot it until the swarm's
    ω > 0 links show (or 150 s pass, or ``alive()`` turns false); the last screenshot goes to
    ARTIFACTS/``name``. Returns its link pixels (the welcome page has < 100)."""
    playwright = _browser()
    shot = ARTIFACTS / name
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    pixels = 0
    with playwright.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS,
                                     headless=True)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 720})
            t_open = time.monotonic()
            page.goto(url, timeout=90_000)
            deadline = time.monotonic() + 150
            while time.monotonic() < deadline and alive():
                page.wait_for_timeout(3000)
                page.screenshot(path=str(shot))
                pixels = _link_pixels(shot)
                if pixels > 2000:
                    print(f"live stream shown {time.monotonic() - t_open:.0f} s after opening "
                          f"the page ({pixels} link pixels)")
                    page.wait_for_timeout(3000)  # a few more frames for the artifact
                    page.screenshot(path=str(shot))
                    break
        finally:
            browser.close()
    return pixels


def _served_on_loopback(url: str) -> None:
    """Both ports of the live view ``url`` listen on 127.0.0.1 only."""
    ports = [int(p) for p in re.findall(r":(\d+)/", url.replace("%2B", "+"))]
    assert len(ports) == 2, url
    for port in ports:
        assert listening_addresses(port) == {"127.0.0.1"}, (port, listening_addresses(port))


@pytest.mark.slow
def test_served_guarded_run_shows_live_in_headless_chromium(tmp_path: Path, procs) -> None:
    """The web viewer printed by `run --serve --trust` renders the swarm (3-D, 9 agents) while
    it flies; guarded, it listens on loopback only and the line says so (issue 28, point 4).
    Ctrl-C then stops the run, and its .rrd is complete."""
    _browser()
    scenario, _ = _scenario(tmp_path, CUBE)
    trust = tmp_path / "trust"
    subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", "trust", "--scenario",
                    str(scenario), "--out", str(trust)], cwd=ROOT, check=True,
                   capture_output=True, timeout=60)
    out = tmp_path / "run"
    run = procs.spawn("rigidswarm.orchestrator.cli", "run", str(scenario), "--serve", "--trust",
                      str(trust), "--out", str(out), "--no-progress", name="run")
    line = _wait_line(tmp_path / "run.err", r"live view: (http://\S+) \(this machine only, the "
                      r"swarm is guarded", 120, run)
    _served_on_loopback(line.group(1))
    pixels = _viewer_shows_swarm(line.group(1), lambda: run.poll() is None, "live-view.png")
    assert run.poll() is None, procs.log("run")[-2000:]
    assert pixels > 2000, f"the viewer shows no swarm (see {ARTIFACTS / 'live-view.png'})"
    run.send_signal(signal.SIGINT)
    assert procs.wait_all([run], timeout=60) == [130], procs.log("run")[-2000:]
    ok, text = verify_rrd(out / "run.rrd")
    assert ok, text
    assert rrd_contents(out / "run.rrd").rows["/swarm/agents"] > 10


@pytest.mark.parametrize("command", [["watch", "--swarm", "x", "--connect", "nonsense"],
                                     ["run", "examples/demo.toml", "--attach", "nonsense"]])
def test_a_malformed_endpoint_is_one_line(command: list[str]) -> None:
    """A Zenoh endpoint that is not PROTO/ADDRESS: exit 2 and one line (was a SessionError
    traceback)."""
    res = subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", *command],
                         cwd=Path(__file__).resolve().parents[1], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "write PROTO/ADDRESS" in lines[0], lines
