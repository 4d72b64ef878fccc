"""The Rerun recorder: what it writes reads back (also while serving it live); an interrupted
writer leaves a readable file; the summary's convergence arithmetic; the figures' layout."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rigidswarm.orchestrator.errors import UserError
from rigidswarm.orchestrator.live import LiveView
from rigidswarm.orchestrator.recorder import RunRecorder, rrd_contents, verify_rrd
from rigidswarm.orchestrator.summary import (
    EpochRecord,
    Event,
    RunHistory,
    epochs_figure,
    error_figure,
    event_label,
    summarise,
    time_to_converge,
)
from tests.conftest import listening_addresses

ROOT = Path(__file__).resolve().parents[1]


def _record(path: Path, frames: int, dim: int = 2, live: LiveView | None = None) -> np.ndarray:
    rng = np.random.default_rng(0)
    z = rng.standard_normal((frames, 4, dim))
    with RunRecorder(path, dim, leaders=[0], live=live) as rec:
        rec.log_epoch(0, 0.0, 0, 3, 0.25, "[epoch] epoch 0")
        for k in range(frames):
            rec.log_frame(k, 0.5 * k, z[k], [0, 1, 2, 3],
                          active=[(0, 1, 0.4), (1, 2, -0.2), (2, 3, 0.3)], failed=[(0, 3)],
                          target=z[k] + 0.1, error=1.0 / (k + 1))
        rec.log_event(frames, 0.5 * frames, "[fault] cut 0-3", "WARN")
    return z


@pytest.mark.parametrize("dim", [2, 3])
def test_recording_reads_back(tmp_path: Path, dim: int) -> None:
    path = tmp_path / "run.rrd"
    z = _record(path, 12, dim)
    ok, text = verify_rrd(path)
    assert ok, text
    c = rrd_contents(path)
    kind = "Points2D" if dim == 2 else "Points3D"
    strips = "LineStrips2D" if dim == 2 else "LineStrips3D"
    assert c.rows["/swarm/agents"] == 12 and c.rows["/swarm/target"] == 12
    positions = c.column("/swarm/agents", f"{kind}:positions")
    np.testing.assert_allclose(np.array(positions[-1]), z[-1], rtol=1e-6)  # float32 on disk
    assert c.column("/swarm/agents", f"{kind}:labels")[0] == ["L0", "1", "2", "3"]
    assert c.column("/swarm/agents", f"{kind}:show_labels")[0] == [True]
    assert len(c.column("/swarm/edges/positive", f"{strips}:strips")[0]) == 2
    assert len(c.column("/swarm/edges/negative", f"{strips}:strips")[0]) == 1
    assert c.column("/swarm/edges/failed", f"{strips}:labels")[0] == ["0-3 down"]
    errors = [row[0] for row in c.column("/metrics/tracking_error", "Scalars:scalars") if row]
    assert errors == pytest.approx([1.0 / (k + 1) for k in range(12)])
    assert c.column("/swarm/agents", "step") == list(range(12))
    assert c.column("/swarm/agents", "sim_time")[3] == 1_500_000_000  # ns
    assert c.events == ["[epoch] epoch 0", "[fault] cut 0-3"]
    rates = [row[0] for row in c.column("/epoch/rate", "Scalars:scalars") if row]
    assert rates == pytest.approx([0.25] * 13)  # at the epoch, then with every frame (a step plot)


def test_links_gone_are_cleared_once_then_not_logged_again(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    failed = [[], [(0, 3)], [], [], []]  # the cut comes and goes
    with RunRecorder(path, 2) as rec:
        for k, down in enumerate(failed):
            rec.log_frame(k, 0.5 * k, np.eye(4, 2), [0, 1, 2, 3], active=[(0, 1, 0.4)],
                          failed=down)
    c = rrd_contents(path)
    assert c.rows["/swarm/edges/positive"] == len(failed)
    assert c.column("/swarm/edges/failed", "step") == [0, 1, 2]  # none, the cut, none (a clear)
    assert [len(row or []) for row in c.column("/swarm/edges/failed", "LineStrips2D:labels")] \
        == [0, 1, 0]
    assert c.column("/swarm/edges/negative", "step") == [0]


@pytest.mark.parametrize("bind", ["127.0.0.1", "0.0.0.0"])
def test_served_recording_is_also_written_to_its_file(tmp_path: Path, bind: str) -> None:
    """--serve tees the stream: the web viewer and gRPC ports accept connections, on the
    interface of --bind only, while the .rrd gets every row, as without serving."""
    path = tmp_path / "live.rrd"
    live = LiveView(serve=True, bind=bind)
    with RunRecorder(path, 2, live=live) as rec:
        url = rec.url
        assert url is not None and url.startswith("http://127.0.0.1:")
        web = int(url.split(":")[2].split("/")[0])
        grpc = int(url.rsplit(":", 1)[1].split("/")[0])
        for port in (web, grpc):
            with socket.create_connection(("127.0.0.1", port), timeout=10):
                pass
            assert listening_addresses(port) == {bind}
        assert ("this machine only" in rec.reach) == (bind == "127.0.0.1"), rec.reach
        for k in range(5):
            rec.log_frame(k, 0.5 * k, np.ones((3, 2)) * k, [0, 1, 2], error=1.0)
    ok, text = verify_rrd(path)
    assert ok, text
    assert rrd_contents(path).rows["/swarm/agents"] == 5


@pytest.mark.parametrize("kwargs", [
    {"serve": True, "connect": "rerun+http://127.0.0.1:9876/proxy"},
    {"connect": "http://127.0.0.1:9876"},
    {"serve": True, "web_port": 70000},
    {"grpc_port": 9876},
    {"serve": True, "bind": "everywhere"},
    {"serve": True, "bind": "0.0.0.0", "guarded": True},
    {"serve": True, "host": "viewer.example.org"},
])
def test_bad_live_view_options_say_what_to_do(kwargs: dict) -> None:
    with pytest.raises(UserError, match=r"--serve|rerun\+http|port|--bind"):
        LiveView(**kwargs)


def test_a_guarded_live_view_is_served_on_loopback_and_says_so() -> None:
    """Rerun's servers have no logins: behind --trust the view stays on this machine (issue
    28, point 4), and the line printed with the URL says how to reach it from another."""
    live = LiveView(serve=True, guarded=True)
    assert live.bind == "127.0.0.1" and live.public_host == "127.0.0.1"
    reach = live.reach(9090, 9876)
    assert "guarded" in reach and "ssh -L 9090:127.0.0.1:9090 -L 9876:127.0.0.1:9876" in reach
    assert LiveView(serve=True, bind="0.0.0.0", host="viewer.example.org").public_host == \
        "viewer.example.org"


def _crowded_history() -> RunHistory:
    """A run whose epoch removes nine links right after a fault and a death (the labels of the
    old error.png ran out of the figure and over each other)."""
    h = RunHistory(dt=0.5, duration=40.0, maneuver=(10.0, 20.0))
    for k in range(80):
        h.add_error(k, 0.5 * k, 10.0 * 2.0 ** (-k / 5))
    removed = tuple((i, i + 5) for i in range(9))
    h.epochs += [EpochRecord(0, 0.0, 0, tuple(range(14)), 30, 20, 10, 0.03, 0.1, True, (), ()),
                 EpochRecord(1, 25.6, 51, tuple(range(14)), 21, 14, 7, 0.008, 0.1, True,
                             removed, ())]
    h.events += [
        Event(0.0, 0, "epoch", "epoch 0: 30 edges (20+/10-), rate 0.0300, 14 agents"),
        Event(25.0, 50, "fault", "t = 25: cut link 0-5"),
        Event(25.3, 51, "death", "agent 3 liveliness token gone"),
        Event(25.6, 51, "epoch", "epoch 1: 21 edges (14+/7-), rate 0.0080, 14 agents, removed "
              + " ".join(f"{i}-{j}" for i, j in removed)),
    ]
    return h


def test_error_figure_labels_are_short_inside_the_axes_and_tabled() -> None:
    h = _crowded_history()
    fig = error_figure(h, "crowded")
    fig.canvas.draw()
    ax, table_ax = fig.axes
    box = ax.get_window_extent()
    labels = [t for t in ax.texts if t.get_text()]
    assert len(labels) == len(h.events)  # every event numbered
    for t in labels:
        ext = t.get_window_extent()
        assert box.x0 - 1 <= ext.x0 and ext.x1 <= box.x1 + 1, t.get_text()
        assert box.y0 - 1 <= ext.y0 and ext.y1 <= box.y1 + 1, t.get_text()
        assert len(t.get_text()) <= 40, t.get_text()
    texts = [t.get_text() for t in labels]
    assert event_label(h.events[3], h.epochs) == "epoch 1: −9 links, rate 0.008"
    assert "4" in texts  # 0.3 s after the death: its number only, clear of the death's label
    assert "1  epoch 0: 30 links, rate 0.03" in texts
    cells = table_ax.tables[0].get_celld()
    assert max(r for r, _ in cells) == len(h.events)  # a header and one row per event
    assert cells[(4, 3)].get_text().get_text().startswith("epoch 1: 21 edges")


@pytest.mark.parametrize("shape, projection", [("cube", "3d"), ("xiao-6", "rectilinear")])
def test_epochs_figure_draws_3d_formations_in_3d(shape: str, projection: str) -> None:
    from rigidswarm import design

    d = design(shape)
    h = RunHistory(dt=0.5, duration=10.0)
    h.designs = [d, d]
    h.epochs = [EpochRecord(k, 5.0 * k, 10 * k, tuple(range(d.formation.n)), d.metrics.n_edges,
                            d.metrics.n_positive, d.metrics.n_negative, 0.1, 0.1, True,
                            tuple(d.edges[:k]), ()) for k in range(2)]
    fig = epochs_figure(h)
    assert [ax.name for ax in fig.axes] == [projection] * 2
    assert "−1 links" in fig.axes[1].get_title()
    lines = fig.axes[1].get_lines()
    assert len(lines) == d.metrics.n_edges + 1  # the links and the one this epoch dropped


def test_killed_writer_leaves_a_readable_stream(tmp_path: Path) -> None:
    """A recorder SIGKILLed mid-run never writes the footer, but what it flushed reads back."""
    path = tmp_path / "killed.rrd"
    code = (
        "import sys, time, numpy as np\n"
        "from orchestrator.recorder import RunRecorder\n"
        "rec = RunRecorder(sys.argv[1], 2, flush_every=0.05)\n"
        "k = 0\n"
        "while True:\n"
        "    rec.log_frame(k, k * 0.1, np.ones((3, 2)) * k, [0, 1, 2], error=1.0)\n"
        "    k += 1\n"
        "    time.sleep(0.005)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], cwd=ROOT)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (not path.exists() or path.stat().st_size < 80000):
            time.sleep(0.1)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    c = rrd_contents(path)
    assert c.rows.get("/swarm/agents", 0) > 5
    ok, _ = verify_rrd(path)
    assert not ok  # no footer: `rerun rrd verify` wants a closed file (cmd_run closes on signals)


def test_time_to_converge_and_summary() -> None:
    t = np.arange(0, 10.0, 0.5)
    e = np.exp(-t)
    e[12:] = 0.5 * np.exp(-(t[12:] - 6))  # a jump at t = 6
    assert time_to_converge(t, e, 0.0, 6.0, 0.05) == pytest.approx(3.0)  # e^-3 < 0.05
    assert time_to_converge(t, e, 6.0, np.inf, 0.05) == pytest.approx(2.5)  # 0.5 e^-2.5
    assert time_to_converge(t, e, 6.0, 7.0, 0.05) is None
    h = RunHistory(dt=0.5, duration=10.0, tol=0.05)
    for k, (tk, ek) in enumerate(zip(t, e, strict=True)):
        h.add_error(k, tk, ek)
    h.events.append(Event(6.0, 12, "fault", "cut 0-1"))
    s = summarise(h)
    assert s["converged"] is True
    assert s["final_tracking_error"] == pytest.approx(e[-1])
    assert s["max_tracking_error"] == pytest.approx(1.0)
    assert s["after_events"][0]["time_to_converge"] == pytest.approx(2.5)
    assert s["time_to_converge_from_start"] == pytest.approx(3.0)


def test_maneuver_start_ends_a_window_and_its_end_is_an_event() -> None:
    t = np.arange(0, 10.0, 0.5)
    e = np.exp(-t)
    h = RunHistory(dt=0.5, duration=10.0, tol=0.05, maneuver=(2.0, 5.0))
    for k, (tk, ek) in enumerate(zip(t, e, strict=True)):
        h.add_error(k, tk, ek)
    s = summarise(h)
    assert s["time_to_converge_from_start"] is None  # e^-1.5 > 0.05 when the leaders start
    ends = [a for a in s["after_events"] if a["kind"] == "maneuver"]
    assert len(ends) == 1 and ends[0]["t"] == 5.0
    assert ends[0]["time_to_converge"] == pytest.approx(0.0)
