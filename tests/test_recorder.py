"""The Rerun recorder: what it writes reads back; an interrupted writer leaves a readable file;
the summary's convergence arithmetic."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rigidswarm.orchestrator.recorder import RunRecorder, rrd_contents, verify_rrd
from rigidswarm.orchestrator.summary import Event, RunHistory, summarise, time_to_converge

ROOT = Path(__file__).resolve().parents[1]


def _record(path: Path, frames: int, dim: int = 2) -> np.ndarray:
    rng = np.random.default_rng(0)
    z = rng.standard_normal((frames, 4, dim))
    with RunRecorder(path, dim, leaders=[0]) as rec:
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
