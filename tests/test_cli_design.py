"""`rigidswarm design` as a user runs it: a real process, real solve, files on disk."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from rigidswarm.model.formations import augmented_configuration

CLI = [sys.executable, "-m", "rigidswarm.orchestrator.cli"]


def run_cli(*args, cwd=None):
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=120, cwd=cwd)


def test_design_writes_json_and_plot(tmp_path):
    out, png = tmp_path / "d.json", tmp_path / "d.png"
    res = run_cli("design", "polygon:10:2", "--alpha", "0.5", "--out", str(out), "--plot", str(png))
    assert res.returncode == 0, res.stderr
    assert "edges" in res.stdout and "alpha" in res.stdout and "valid stress" in res.stdout
    data = json.loads(out.read_text())
    for key in (
        "formation",
        "method",
        "params",
        "edges",
        "stress_matrix",
        "metrics",
        "solve_time_s",
        "solver",
        "normalisation",
    ):
        assert key in data
    assert data["params"]["alpha"] == 0.5 and data["params"]["beta"] == 1.0
    omega = np.array(data["stress_matrix"])
    pbar = augmented_configuration(np.array(data["formation"]["positions"]))
    assert np.abs(omega @ pbar.T).max() < 1e-9
    assert np.linalg.eigvalsh(omega)[-1] == pytest.approx(1.0)
    assert all(0 <= i < j < 10 for i, j, _ in data["edges"])
    assert data["metrics"]["n_edges"] == len(data["edges"]) == 15
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_small_rates_are_printed_to_four_significant_digits(tmp_path):
    """random:50:3 with leaders 0..3: P1's λ_5/λ_max and λ_min(Ω_ff) are ~1e-3 and 4e-4; four
    decimals printed them as 0.0012 and 0.0004 (a rate of 1e-5 as 0.0000)."""
    out = tmp_path / "d.json"
    res = run_cli("design", "random:50:3:seed=1", "--leaders", "0,1,2,3", "--objective",
                  "formation", "--out", str(out))
    assert res.returncode == 0, res.stderr
    metrics = json.loads(out.read_text())["metrics"]
    printed = dict(re.findall(r"(lambda_5/lambda_max|lambda_min\(Omega_ff\)) = ([-+.e\d]+)",
                              res.stdout))
    assert float(printed["lambda_5/lambda_max"]) == pytest.approx(
        metrics["convergence_ratio"], rel=1e-3)
    assert float(printed["lambda_min(Omega_ff)"]) == pytest.approx(
        metrics["follower_lambda_min"], rel=1e-3)


def test_default_alpha_is_printed():
    res = run_cli("design", "xiao-6")
    assert res.returncode == 0
    assert "default 1/||psi||_inf" in res.stdout
    # the defaults are DesignParams': the leader-aware design, as rigidswarm.design gives it
    assert "objective   followers" in res.stdout and "method      p1 (auto" in res.stdout


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["nope"], "unknown formation"),
        (["polygon:10", "--alpha", "-2"], "alpha"),
        (["polygon:10", "--beta", "0.05"], "beta"),
        (["polygon:10", "--leaders", "0,a"], "leaders"),
        (["polygon:10", "--leaders", "0,99"], "out of range"),
        (["xiao-6", "--leaders", "0,1"], "do not affinely span R^2"),
        (["cube", "--leaders", "0,1,2"], "choose at least 4 leaders"),
        (["my-swarm.csv"], "cannot read formation file 'my-swarm.csv'"),
        (["xiao-6", "--leaders", ""], "or 'none'"),
        (["random:2000:2", "--method", "p1"], "GiB for its data (limit 4); use the cluster"),
        (["random:20000:2", "--method", "p1"], "design at most 16384 agents"),
        # a P1-only option with the cluster design: refused by name, before any solve
        (["random:200:2", "--method", "cluster", "--require", "0-1"],
         "method 'cluster' takes no required (P1 only): use method 'p1'"),
        (["polygon:10", "--prune-tol", "-1"], "--prune-tol -1.0: use a fraction >= 0"),
    ],
)
def test_bad_input_one_line_error(args, fragment):
    res = run_cli("design", *args)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0]


def test_malformed_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"positions": [[0, 0], [1, 0]\n, [0, 1],, [1, 1]]}')
    res = run_cli("design", str(bad))
    assert res.returncode == 2 and "line 2" in res.stderr


def test_help_explains_every_option():
    res = run_cli("design", "--help")
    for opt in (
        "--alpha",
        "--beta",
        "--gamma",
        "--leaders",
        "--polish",
        "--prune-tol",
        "--solver-path",
        "--out",
        "--plot",
        "polygon:N",
    ):
        assert opt in res.stdout


def test_output_paths_a_user_might_give(tmp_path):
    """A folder for --out, a suffix matplotlib cannot write: one line, exit 2, before the solve;
    --plot without a suffix writes NAME.png and says so."""
    for args, fragment in ((["--out", str(tmp_path)], "that is a folder; give a file name"),
                           (["--plot", str(tmp_path / "d.jpgg")], "cannot write .jpgg files")):
        res = run_cli("design", "xiao-6", *args)
        assert res.returncode == 2 and res.stdout == "", res.stdout
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and fragment in lines[0], lines
    res = run_cli("design", "xiao-6", "--plot", str(tmp_path / "graph"))
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "graph.png").read_bytes()[:4] == b"\x89PNG"
    assert f"wrote       {tmp_path / 'graph.png'}" in res.stdout


def test_output_piped_into_a_reader_that_stops_early():
    """`rigidswarm design xiao-6 | head -1`: the reader goes away; no BrokenPipeError traceback,
    the exit code of a process ended by SIGPIPE."""
    proc = subprocess.Popen([*CLI, "design", "xiao-6"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    proc.stdout.close()  # before it writes anything: every write meets a closed pipe
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 141 and "Traceback" not in err, err
