"""compare / tradeoff / paper: real solves, every row through `check`, files on disk, the CLI
as a user runs it (real processes)."""

import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from rigidswarm.designer.compare import SimulationSettings, compare, format_table, write_outputs
from rigidswarm.designer.paper import dihedral_symmetries, run_paper, write_report
from rigidswarm.designer.tradeoff import format_tradeoff, sweep, write_tradeoff
from rigidswarm.model.formations import load_formation
from rigidswarm.model.stress import check_stress

CLI = [sys.executable, "-m", "rigidswarm.orchestrator.cli"]
FAST_SIM = SimulationSettings(steps=400, dt=0.05, gain=10.0, record_every=4)


def run_cli(*args):
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=180)


@pytest.fixture(scope="module")
def xiao_comparison():
    methods = ["yang", "lin", "zhao", "xiao-published", "p1:0.8", "reweighted"]
    return compare(load_formation("xiao-6"), methods, simulation=FAST_SIM)


def test_compare_writes_json_and_figures_and_every_row_was_checked(xiao_comparison, tmp_path):
    comp = xiao_comparison
    files = write_outputs(comp, tmp_path)
    assert {f.name for f in files} == {"compare.json", "graphs.png", "eigenvalues.png",
                                       "tracking.png"}
    for f in files[1:]:
        with Image.open(f) as im:
            assert im.size[0] > 300 and im.size[1] > 200
    data = json.loads((tmp_path / "compare.json").read_text())
    assert [r["label"] for r in data["rows"]] == [r.label for r in comp.rows]
    form = comp.formation
    for row in data["rows"]:
        # recompute the verdict from what was written: the JSON says what check says
        omega = np.array(row["design"]["stress_matrix"])
        verdict = check_stress(omega, form.positions, leaders=form.leaders)
        assert row["valid"] == verdict.valid
        assert row["n_edges"] == len(row["design"]["edges"])
    by_label = {r["label"]: r for r in data["rows"]}
    assert not by_label["xiao-published"]["valid"]
    assert any("equilibrium" in r for r in by_label["xiao-published"]["reasons"])
    assert by_label["P1 α=0.8"]["valid"] and by_label["P1 α=0.8"]["n_edges"] == 10
    assert by_label["P1 α=0.8"]["follower_lambda_min"] > 0  # leaders 0, 1, 2 of xiao-6


def test_tracking_error_decays_for_valid_designs_at_their_rate(xiao_comparison):
    comp = xiao_comparison
    for row in comp.rows:
        if not row.valid:
            continue
        curve = comp.tracking[row.label]
        t, delta = np.array(curve["t"]), np.array(curve["delta"])
        assert t[-1] == pytest.approx(FAST_SIM.steps * FAST_SIM.dt)
        assert delta[-1] < 0.1 * delta[0]
        # leaders hold at P: the slowest mode decays at g·λmin(Ω_ff) (Euler, small step)
        rate = FAST_SIM.gain * row.design.metrics.follower_lambda_min
        half = len(t) // 2
        fitted = -np.log(delta[-1] / delta[half]) / (t[-1] - t[half])
        assert fitted == pytest.approx(rate, rel=0.25)


def test_failing_methods_are_rows_not_crashes():
    comp = compare(load_formation("cube"), ["yang", "lin", "p1"], simulation=None)
    rows = {r.label: r for r in comp.rows}
    assert rows["lin"].design is None and "general position" in rows["lin"].error
    assert not rows["yang"].valid and any("rank" in r for r in rows["yang"].reasons)
    assert rows["P1 α=default"].valid
    table = format_table(comp)
    assert "error:" in table and "NO: rank" in table


def test_swarms_too_large_are_refused_before_any_work():
    """Yang's baseline used to form a dense 20000 x 20000 Ω and crash the interpreter; the
    trade-off listed all 4.5 million links of N = 3000 before P1 refused them."""
    from rigidswarm.designer.problem import DesignError

    with pytest.raises(DesignError, match="design at most 16384 agents"):
        compare(load_formation("random:20000:2"), ["yang"], simulation=None)
    with pytest.raises(DesignError, match="P1 on 4498500 candidate links of N = 3000 agents"):
        sweep(load_formation("random:3000:2"))


def test_tradeoff_refuses_a_beta_every_row_would_fail_on():
    from rigidswarm.designer.problem import DesignError

    with pytest.raises(DesignError, match="beta = 0 must be larger than gamma"):
        sweep(load_formation("polygon-10"), beta=0.0)


def test_compare_cli(tmp_path):
    res = run_cli("compare", "xiao-6", "--methods", "yang,p1:0.8", "--steps", "200",
                  "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    assert "P1 α=0.8" in res.stdout and "λmin(Ω_ff)" in res.stdout
    assert (tmp_path / "compare.json").exists() and (tmp_path / "tracking.png").exists()
    bad = run_cli("compare", "xiao-6", "--methods", "yang,published")
    assert bad.returncode == 2 and "unknown method" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    bad = run_cli("compare", "xiao-6", "--forbid", "0:1")
    assert bad.returncode == 2 and "I-J pairs" in bad.stderr
    res = run_cli("compare", "xiao-6", "--methods", "xiao-published", "--steps", "0",
                  "--out", str(tmp_path / "pub"))
    assert res.returncode == 1 and "NO: P is not an equilibrium" in res.stdout


def test_restricted_row_in_compare():
    form = load_formation("polygon-10")
    from rigidswarm.designer.compare import Restrictions

    comp = compare(form, ["restricted"], restrictions=Restrictions(max_range=3.3),
                   simulation=None)
    d = comp.rows[0].design
    assert comp.rows[0].valid
    pos = form.positions
    assert max(np.linalg.norm(pos[i] - pos[j]) for i, j in d.edges) <= 3.3 + 1e-9


def test_tradeoff_pareto_front_and_recommended_alpha(tmp_path):
    form = load_formation("xiao-6")
    t = sweep(form, alphas=[0.3, 0.8, 2.0], gammas=[0.05])
    pts = t.points
    assert pts[t.recommended].alpha == pytest.approx(t.alpha_recommended)
    assert t.alpha_recommended == pytest.approx(0.548, abs=0.01)
    front = [pts[k] for k in t.pareto]
    for p in front:  # nothing valid beats a front point in both objectives
        assert not any(q.valid and q.n_edges < p.n_edges
                       and q.convergence_ratio > p.convergence_ratio + 1e-9 for q in pts)
    assert [p.n_edges for p in front] == sorted(p.n_edges for p in front)
    # every row tied with a front point says so: on polygon-10 these three designs are the same
    # point (15 links, 0.382) and only one of them was marked, not the recommended α*
    ties = sweep(load_formation("polygon-10"), alphas=[0.763], gammas=[0.02])
    rows = format_tradeoff(ties).splitlines()[1:]
    assert len({(p.n_edges, round(p.convergence_ratio, 6)) for p in ties.points}) == 1
    assert len(rows) == 3 and all("Pareto" in row for row in rows), rows
    # non-monotone in alpha: alpha = 0.8 is sparser than the recommended alpha here
    by_alpha = {round(p.alpha, 3): p for p in pts if p.sweep == "alpha"}
    assert by_alpha[0.8].n_edges < pts[t.recommended].n_edges
    files = write_tradeoff(t, tmp_path)
    assert json.loads(files[0].read_text())["recommended"] == t.recommended
    assert files[1].exists()


def test_tradeoff_designs_equal_to_solver_accuracy_are_one_front_point():
    """`rigidswarm tradeoff polygon-10` printed two 35-link rows at ratio 0.7639 (α = 1.12 and
    1.64, 0.76393201595 and 0.76393202249: the solver's accuracy) and marked only one Pareto."""
    from rigidswarm.designer.tradeoff import Tradeoff, TradeoffPoint, pareto_front

    pts = (TradeoffPoint("alpha", 0.52, 1.0, 0.1, 15, 0.38196601125, 3, True),
           TradeoffPoint("alpha", 1.12, 1.0, 0.1, 35, 0.76393201595, 7, True),
           TradeoffPoint("alpha", 1.64, 1.0, 0.1, 35, 0.76393202249, 7, True),
           TradeoffPoint("alpha", 0.05, 1.0, 0.1, 35, 0.7236, 7, True))
    front = pareto_front(pts)
    assert [pts[k].n_edges for k in front] == [15, 35]
    rows = format_tradeoff(Tradeoff("polygon-10", 0.52, pts, tuple(front), 0)).splitlines()[1:]
    assert ["Pareto" in row for row in rows] == [True, True, True, False], rows


def test_paper_report(tmp_path):
    run = run_paper(xiao_time_limit_s=20.0, simulation=SimulationSettings(steps=100))
    report = write_report(run, tmp_path).read_text()
    assert "## polygon-10" in report and "## xiao-6" in report
    assert report.count("→ agree") >= 4
    for name in ("polygon-10", "xiao-6"):
        for fig in ("graphs", "eigenvalues", "tracking"):
            assert (tmp_path / name / f"{fig}.png").exists()
    p05 = next(r for r in run.polygon.rows if r.label == "P1 α=0.5").design
    assert p05.n_edges == 15 and dihedral_symmetries(p05) == 20


def test_user_graph_for_lin_and_zhao():
    form = load_formation("polygon-10")
    cycle = tuple((i, (i + 1) % 10) for i in range(10))
    comp = compare(form, ["lin", "zhao", "lin:wheel"], graph=cycle, simulation=None)
    rows = {r.label: r for r in comp.rows}
    assert rows["lin"].design is None and "not universally rigid" in rows["lin"].error
    assert rows["zhao"].design is None
    assert rows["lin:wheel"].valid  # a named structure overrides the user graph


@pytest.mark.parametrize("command", [["compare", "xiao-6", "--methods", "p1"],
                                     ["tradeoff", "xiao-6", "--alphas", "0.5"], ["paper"]])
def test_out_naming_a_file_is_one_line_before_any_work(command, tmp_path, capsys):
    from rigidswarm.orchestrator.cli import main

    (tmp_path / "f.csv").write_text("x,y\n")
    assert main([*command, "--out", str(tmp_path / "f.csv")]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""  # nothing computed
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "is a file, not a folder" in err[0], err


@pytest.mark.parametrize(("command", "fragment"), [
    (["tradeoff", "grid:3x3", "--leaders", "0,1,2"], "do not affinely span R^2"),
    (["tradeoff", "xiao-6", "--alphas", "0,0.5"], "--alphas '0,0.5': 0 is not a positive"),
    (["tradeoff", "xiao-6", "--gamma-ffs", "nan"], "nan is not a positive"),
    (["compare", "xiao-6", "--alpha", "-1"], "-1 is not a positive")])
def test_values_no_row_could_design_are_one_line_before_any_work(command, fragment, tmp_path,
                                                                 capsys):
    """Leaders on a line (every row was INVALID, unexplained), alpha = 0 (an error row and exit
    0): refused as `rigidswarm design` refuses them, with nothing written."""
    from rigidswarm.orchestrator.cli import main

    assert main([*command, "--out", str(tmp_path / "out")]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert captured.out == "" and len(err) == 1 and fragment in err[0], err
    assert not (tmp_path / "out").exists()
