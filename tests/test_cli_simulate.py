"""`rigidswarm simulate` as a user runs it: a real process, a real P1 solve, files on disk."""

import json
import subprocess
import sys

import numpy as np
import pytest

CLI = [sys.executable, "-m", "rigidswarm.orchestrator.cli"]


def run_cli(*args, cwd=None):
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=120, cwd=cwd)


def test_simulate_maneuver_writes_json_and_plot(tmp_path):
    out, png = tmp_path / "sim.json", tmp_path / "sim.png"
    res = run_cli("simulate", "polygon-10", "--leaders", "0,3,7", "--maneuver", "tour",
                  "--gain", "2", "--out", str(out), "--plot", str(png))
    assert res.returncode == 0, res.stderr
    assert "delta euler" in res.stdout and "lag bound" in res.stdout
    data = json.loads(out.read_text())
    errors, times = np.array(data["errors"]), np.array(data["times"])
    assert len(errors) == data["steps"] + 1 == len(times)
    # the error rises while the leaders move, stays under the lag bound, then decays again
    start, end = data["maneuver"]["via_points"][0]["t"], data["maneuver"]["via_points"][-1]["t"]
    moving = (times >= start) & (times <= end)
    assert errors[moving].max() <= data["lag_bound"]
    assert errors[-1] < 1e-2 * errors[moving].max()
    assert data["rate_fitted"] == pytest.approx(data["rate_theory_euler"], rel=0.03)
    assert np.allclose(np.interp(data["exact_times"], times, errors), data["exact_errors"],
                       rtol=0.1, atol=1e-3)
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_cut_in_a_leader_aware_design_heals_at_its_own_floors(tmp_path):
    """`simulate --cut` heals as the designer service does (`heal_or_scratch`): at the design's
    own rate and its followers' floor. At γ/β = 0.1, far above the leader-aware design's
    λ_4/λ_max, one cut link of random:50:2:seed=1 brought 11 new ones (and a 70-agent one
    gained 68 for 6 cut); at its floors the heal adds at most the one it lost."""
    out = tmp_path / "sim.json"
    res = run_cli("simulate", "random:50:2:seed=1", "--leaders", "0,1,2", "--steps", "200",
                  "--cut", "1", "--out", str(out))
    assert res.returncode == 0, res.stderr
    # strict JSON (NaN is not JSON: jq and browsers refuse it): the cut epoch's rate is null
    data = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in the JSON"))
    design, cut, healed = data["epochs"]
    assert data["healed_valid"] and cut["links"] == design["links"] - 1 and cut["rate"] is None
    assert healed["links"] <= design["links"]
    # the followers' rate kept: here above a third of the design's (its floor, γ_ff / 3, is less)
    assert healed["rate"] >= design["rate"] / 3
    # the slowest epoch's rate, and the run too short for it to settle (200 steps of
    # simulated time, 10 s)
    line = next(x for x in res.stdout.splitlines() if x.startswith("rate"))
    rate = float(line.split("= ")[1].split("/s")[0])
    assert rate == pytest.approx(min(design["rate"], healed["rate"]), rel=1e-3)
    assert f"e-fold in {1 / rate:.4g} s" in line and "raise --steps" in line


def test_simulate_design_file_leaderless(tmp_path):
    design = tmp_path / "d.json"
    assert run_cli("design", "xiao-6", "--out", str(design)).returncode == 0
    res = run_cli("simulate", str(design), "--leaders", "none", "--steps", "800")
    assert res.returncode == 0, res.stderr
    assert "leaders none" in res.stdout and "lambda_4" in res.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["polygon-10", "--maneuver", "rotate"], "needs leaders"),
        (["polygon-10", "--leaders", "0,1", "--maneuver", "rotate"], "affinely span"),
        (["zhao-7", "--maneuver", "spin"], "neither a preset"),
        (["zhao-7", "--dt", "0"], "--dt"),
        (["zhao-7", "--leaders", "a,b"], "comma-separated"),
        (["cube", "--maneuver", "rotate"], "4 agents that affinely span R^3"),
        (["zhao-7", "--noise", "nan"], "--noise nan"),
        (["zhao-7", "--steps", "100000000"], "GiB (limit 2); lower --steps"),
    ],
)
def test_simulate_bad_input_is_one_line(args, message):
    res = run_cli("simulate", *args)
    assert res.returncode == 2
    assert message in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_simulate_bad_maneuver_file(tmp_path):
    bad = tmp_path / "m.json"
    bad.write_text(json.dumps({"via_points": [{"t": 0, "A": [[1, 0], [0, 1]], "b": [0]}]}))
    res = run_cli("simulate", "zhao-7", "--maneuver", str(bad))
    assert res.returncode == 2 and "length D = 2" in res.stderr


def test_simulate_out_is_a_folder(tmp_path):
    res = run_cli("simulate", "zhao-7", "--steps", "10", "--out", str(tmp_path))
    assert res.returncode == 2 and "that is a folder; give a file name" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d["edges"].append([0, 99, 0.1]), "edge 12 is [0, 99, 0.1]: write [i, j, w]"),
    (lambda d: d["edges"][0].__setitem__(2, "a"), "edge 0 is [0, 1, 'a']"),
    (lambda d: d.pop("formation"), "needs 'formation' and 'edges'"),
    (lambda d: d["edges"].pop(0), "the design is no valid stress for its formation"),
])
def test_a_hand_edited_design_file_is_one_line(tmp_path, edit, message):
    """An agent id out of range, a text weight, no formation (tracebacks before) or a link taken
    out (simulated silently, tracking nothing): exit 2 with what is wrong."""
    path = tmp_path / "d.json"
    assert run_cli("design", "xiao-6", "--out", str(path)).returncode == 0
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))
    res = run_cli("simulate", str(path), "--steps", "50")
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert message in res.stderr
