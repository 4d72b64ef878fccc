"""Leaders, first class: the leader-aware design (objective "followers") and leader selection."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from rigidswarm.designer.healing import promote_leader
from rigidswarm.designer.leaders import choose_leaders, select_leaders
from rigidswarm.designer.p1 import design_sparse_stress
from rigidswarm.designer.p1_fast import ROUND_TOL, solve_p1_fast
from rigidswarm.designer.problem import DesignError, FollowerBlock, p1_data, recommended_alpha
from rigidswarm.designer.tradeoff import sweep
from rigidswarm.model.formations import (
    FormationError,
    affine_rank,
    load_formation,
    parse_auto_leaders,
)
from rigidswarm.model.stress import follower_lambda_min, stress_matrix
from rigidswarm.orchestrator.scenario import ScenarioError, parse_scenario_text

CLI = [sys.executable, "-m", "rigidswarm.orchestrator.cli"]


@pytest.fixture(scope="module")
def ten():
    return load_formation("random:10:2:seed=3", [0, 1, 2])


@pytest.fixture(scope="module")
def p1_ten(ten):
    return design_sparse_stress(ten, objective="formation")


def assert_valid(design):
    m = design.metrics
    assert design.check().valid, design.check().explain()
    assert m.rank == m.n_agents - m.dimension - 1
    assert m.null_residual < 1e-9
    assert m.eigenvalues[0] > -1e-9


def test_fast_path_equals_reference_and_is_certified(ten):
    data = p1_data(ten.positions)
    alpha, block = recommended_alpha(data), FollowerBlock(ten.followers, 0.01)
    fast = design_sparse_stress(ten, objective="followers", gamma_ff=0.01)
    ref = design_sparse_stress(ten, objective="followers", gamma_ff=0.01, solver_path="lmi")
    assert fast.solver["status"] == "optimal"
    assert abs(fast.solver["objective"] - ref.solver["objective"]) < 1e-5 * (1 + abs(ref.solver["objective"]))
    assert_valid(fast)
    raw = solve_p1_fast(data, alpha, 1.0, 0.001, block=block)
    cert = raw.info["certificate"]
    assert cert["optimal"] and cert["follower_lambda_min_minus_gamma_ff"] >= -1e-7
    assert np.linalg.eigvalsh(raw.x_ff)[0] >= -1e-9  # the dual of Ω_ff ⪰ γ_ff I is PSD


def test_followers_design_is_faster_for_the_followers(ten, p1_ten):
    d = design_sparse_stress(ten, objective="followers")
    assert_valid(d)
    assert d.params["objective"] == "followers" and d.params["gamma_ff_is_default"]
    assert d.metrics.follower_lambda_min >= 2.0 * p1_ten.metrics.follower_lambda_min
    assert design_sparse_stress(ten, objective="auto").params["objective"] == "followers"


def test_more_leaders_than_d_plus_one_still_give_a_valid_stress():
    form = load_formation("random:10:2:seed=5", [0, 1, 2, 3, 4])
    d = design_sparse_stress(form, objective="followers", gamma_ff=0.02)
    assert_valid(d)  # Ω_ff ≻ 0 alone would not make Ω PSD of rank N-D-1: the floor does
    assert d.metrics.follower_lambda_min > 0


def test_followers_objective_needs_spanning_leaders():
    with pytest.raises(DesignError, match="affinely span"):
        design_sparse_stress(load_formation("polygon:8"), objective="followers")
    with pytest.raises(DesignError, match="gamma_ff"):
        design_sparse_stress(load_formation("xiao-6"), objective="followers", gamma_ff=2.0)
    assert design_sparse_stress(load_formation("polygon:8"), objective="auto",
                                alpha=0.5).params["objective"] == "formation"


def test_selection_beats_random_leader_sets(p1_ten, ten):
    omega, rng = p1_ten.omega, np.random.default_rng(7)
    for k in (3, 5):
        choice = select_leaders(omega, ten.positions, k)
        assert len(choice.leaders) == k
        assert ten.with_leaders(choice.leaders).leaders_span()
        assert choice.rate == pytest.approx(follower_lambda_min(omega, choice.leaders))
        best_random = max(follower_lambda_min(omega, rng.choice(ten.n, k, replace=False))
                          for _ in range(100))
        assert choice.rate >= best_random - 1e-12
    with pytest.raises(DesignError, match="D\\+1"):
        select_leaders(omega, ten.positions, 2)


def test_choose_leaders_jointly_with_the_design(ten, p1_ten):
    design, choice = choose_leaders(ten, 3, "followers")
    assert design.formation.leaders == choice.leaders
    assert_valid(design)
    file_rate = design_sparse_stress(ten, objective="followers").metrics.follower_lambda_min
    assert design.metrics.follower_lambda_min >= file_rate


def test_promote_leader_restores_a_spanning_leader_set(p1_ten, ten):
    alive = [i for i in range(ten.n) if i != 1]
    sub = p1_ten.omega[np.ix_(alive, alive)]
    local = {g: k for k, g in enumerate(alive)}
    new = alive[promote_leader(sub, ten.positions[alive], [local[0], local[2]])]
    assert new in alive and new not in (0, 2)
    assert ten.with_leaders((0, 2, new)).leaders_span()
    # the promoted one is the best single choice on the alive agents
    rates = {c: follower_lambda_min(sub, [local[0], local[2], local[c]])
             for c in alive if c not in (0, 2)
             if ten.with_leaders((0, 2, c)).leaders_span()}
    assert rates[new] == pytest.approx(max(rates.values()))


def test_auto_leaders_parse_and_scenario():
    assert parse_auto_leaders("auto:4") == 4 and parse_auto_leaders([0, 1, 2]) is None
    for bad in ("auto", "auto:x", "auto:0"):
        with pytest.raises(FormationError, match="auto:K"):
            parse_auto_leaders(bad)
    sc = parse_scenario_text('[formation]\nshape = "xiao-6"\nleaders = "auto:3"\n'
                             '[design]\nobjective = "followers"\ngamma_ff = 0.05\n')
    assert len(sc.formation.leaders) == 3 and sc.formation.leaders_span()
    assert sc.design.params.objective == "followers" and sc.design.params.gamma_ff == 0.05
    with pytest.raises(ScenarioError, match="objective"):
        parse_scenario_text('[formation]\nshape = "xiao-6"\n[design]\nobjective = "fast"\n')
    with pytest.raises(ScenarioError, match="D\\+1 = 3"):
        parse_scenario_text('[formation]\nshape = "xiao-6"\nleaders = "auto:1"\n')


def test_cli_auto_leaders_prints_the_choice_and_bad_k_exits_2():
    res = subprocess.run([*CLI, "design", "xiao-6", "--leaders", "auto:3"], capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "auto:3 ->" in res.stdout and "file's leaders [0, 1, 2]" in res.stdout
    assert "objective   followers" in res.stdout
    bad = subprocess.run([*CLI, "design", "xiao-6", "--leaders", "auto:2"], capture_output=True,
                         text=True, timeout=120)
    assert bad.returncode == 2 and "D+1 = 3" in bad.stderr and "Traceback" not in bad.stderr


def test_tradeoff_sweeps_gamma_ff(ten):
    t = sweep(ten, alphas=[0.5], gammas=(), gamma_ffs=[0.005, 0.01])
    ff = [p for p in t.points if p.sweep == "gamma_ff"]
    assert [p.gamma_ff for p in ff] == [0.005, 0.01]
    assert all(p.valid and p.follower_rate >= p.gamma_ff * (1 - 1e-6) for p in ff)
    assert all(k < len(t.points) and t.points[k].sweep != "gamma_ff" for k in t.pareto)


def test_interlaced_eigenvalues_match_the_submatrices():
    from rigidswarm.designer.leaders import interlaced_eigenvalues

    rng = np.random.default_rng(3)
    a = rng.normal(size=(12, 12))
    a = a @ a.T
    values, vectors = np.linalg.eigh(a)
    for index in (0, 2):
        mu = interlaced_eigenvalues(values, vectors, index)
        direct = [np.linalg.eigvalsh(np.delete(np.delete(a, j, 0), j, 1))[index] for j in range(12)]
        assert np.allclose(mu, direct, rtol=1e-9, atol=1e-12)


def test_selection_on_thirty_agents_beats_random_sets():
    form = load_formation("random:30:3:seed=2")
    omega = design_sparse_stress(form, objective="formation").omega
    choice = select_leaders(omega, form.positions, 4)
    assert choice.rate == pytest.approx(follower_lambda_min(omega, choice.leaders), rel=1e-9)
    rng = np.random.default_rng(11)
    best = max(follower_lambda_min(omega, rng.choice(30, 4, replace=False)) for _ in range(300))
    assert choice.rate >= best - 1e-12


def test_default_gamma_ff_settles_below_an_unreachable_target_and_matches_the_reference():
    # random:20:3 with leaders 0..3: no stress gives the followers 3x P1's rate (docs/leaders.md)
    form = load_formation("random:20:3:seed=1", [0, 1, 2, 3])
    p1 = design_sparse_stress(form, objective="formation")
    d = design_sparse_stress(form, objective="followers")
    assert_valid(d)
    # certified to CERT_TOL = 1e-7 (without the refined Newton directions of the follower cone
    # the dual residual stalled at ~1e-7 here: "optimal_inaccurate")
    cert = d.solver["certificate"]
    assert d.solver["status"] == "optimal" and d.params["gamma_ff_is_default"]
    assert cert["duality_gap"] < 1e-7 and cert["dual_infeasibility"] < 1e-7 and cert["elastic"] < 1e-9
    target = 3 * p1.metrics.follower_lambda_min
    assert p1.metrics.follower_lambda_min < d.params["gamma_ff"] < target
    assert d.metrics.follower_lambda_min >= d.params["gamma_ff"] * (1 - 1e-6)
    ref = design_sparse_stress(form, objective="followers", gamma_ff=d.params["gamma_ff"],
                               solver_path="lmi")
    obj = ref.solver["objective"]
    assert abs(d.solver["objective"] - obj) < 1e-5 * (1 + abs(obj))


def test_followers_column_generation_starts_from_p1s_final_master_and_the_leaders_links():
    from rigidswarm.designer.p1 import PRECEDING_STOP_ENTERING, designer_threads
    from rigidswarm.designer.p1_fast import INITIAL_FAR, INITIAL_NEAR, initial_links, leader_links
    from rigidswarm.designer.problem import DEFAULT_GAMMA

    # 30 agents in 3-D: 435 candidates, so column generation rather than one solve on all
    form = load_formation("random:30:3:seed=1", [0, 1, 2, 3])
    d = design_sparse_stress(form, objective="followers")
    assert_valid(d)
    assert d.solver["status"] == "optimal"  # certified on every candidate
    p1_rounds = d.solver["preceding_round_log"]
    # the P1 solve behind the default γ_ff stops at ROUND_TOL (no 1e-9 polish) ...
    assert p1_rounds and all(r["tol"] == ROUND_TOL for r in p1_rounds)
    # ... and its final master (support and tight links), with every link between two leaders
    # and each follower's to the leaders, is the first S of the leader-aware one
    data = p1_data(form.positions)
    with designer_threads():
        master = solve_p1_fast(data, d.params["alpha"], 1.0, DEFAULT_GAMMA, final_tol=ROUND_TOL,
                               stop_entering=PRECEDING_STOP_ENTERING).master
    at_leaders = leader_links(data, tuple(range(4, form.n)))
    # D + 1 = 4 leaders: every link at a leader
    assert np.all(at_leaders == np.isin(np.array(data.edges), [0, 1, 2, 3]).any(axis=1))
    assert np.count_nonzero(at_leaders & ~master) > 0
    assert d.solver["round_log"][0]["links"] == np.count_nonzero(master | at_leaders)
    # with γ_ff given (no P1 solve) they join the nearest and farthest links, to the same optimum
    given = design_sparse_stress(form, objective="followers", gamma_ff=d.params["gamma_ff"])
    assert given.solver["status"] == "optimal"
    near_far = initial_links(data, INITIAL_NEAR * 3, INITIAL_FAR)
    assert given.solver["round_log"][0]["links"] == np.count_nonzero(near_far | at_leaders)
    obj = d.solver["objective"]
    assert abs(given.solver["objective"] - obj) < 1e-6 * (1 + abs(obj))
    p1 = design_sparse_stress(form, objective="formation")
    assert d.metrics.follower_lambda_min >= 2 * p1.metrics.follower_lambda_min
    assert d.n_edges <= p1.n_edges


def test_the_p1_solve_behind_the_default_gamma_ff_has_p1s_follower_rate():
    """random:50:2:seed=2: P1's first master (494 links) already has fewer than 2 % of them
    entering, but 304 leave it, and its follower rate was 10.7 % below P1's; the solve goes on
    until few links enter and few leave, to within 1 % of the exact P1 design's rate."""
    from rigidswarm.designer.p1 import PRECEDING_STOP_ENTERING, designer_threads
    from rigidswarm.designer.problem import DEFAULT_GAMMA

    form = load_formation("random:50:2:seed=2", [0, 1, 2])
    p1 = design_sparse_stress(form, objective="formation")
    data = p1_data(form.positions)
    with designer_threads():
        sol = solve_p1_fast(data, p1.params["alpha"], 1.0, DEFAULT_GAMMA, final_tol=ROUND_TOL,
                            stop_entering=PRECEDING_STOP_ENTERING)
    rounds = sol.info["round_log"]
    assert rounds[0]["entering"] <= PRECEDING_STOP_ENTERING * rounds[0]["links"]
    assert len(rounds) > 1 and sol.master.sum() < rounds[0]["links"] / 2
    omega = stress_matrix(form.n, list(data.edges), sol.weights)
    rate = follower_lambda_min(omega, form.leaders) / np.linalg.eigvalsh(omega)[-1]
    assert rate == pytest.approx(p1.metrics.follower_lambda_min, rel=1e-2)


def test_with_no_usable_leader_aware_answer_p1_itself_is_delivered_and_said_so():
    """When every leader-aware try fails (here each target is put out of reach, γ_ff above β,
    and not allowed to settle: the fast path reports it infeasible), the answer is P1's design
    solved to the end (certified, as `objective="formation"` gives), not the P1 solve that
    stopped early for a rate, and a note names the tries and the fixes."""
    from rigidswarm.designer.p1 import _solve_followers
    from rigidswarm.designer.p1_fast import FINAL_TOL
    from rigidswarm.designer.problem import DEFAULT_GAMMA, FALLBACK_TRIES

    form = load_formation("random:12:2:seed=1", [0, 1, 2])
    data = p1_data(form.positions)
    alpha = recommended_alpha(data)
    targets = []

    def solve(block, **fast):
        if block is None:
            return solve_p1_fast(data, alpha, 1.0, DEFAULT_GAMMA, **fast)
        fast.pop("settle")
        targets.append(block.gamma_ff)
        return solve_p1_fast(data, alpha, 1.0, 0.0, **fast,
                             block=FollowerBlock(block.followers, 2.0 + block.gamma_ff))

    sol, block = _solve_followers(data, form.leaders, None, DEFAULT_GAMMA, 1.0, solve, False)
    assert block is None and len(targets) == FALLBACK_TRIES
    assert sol.status == "optimal"
    p1 = solve_p1_fast(data, alpha, 1.0, DEFAULT_GAMMA, final_tol=FINAL_TOL)
    assert np.allclose(sol.weights, p1.weights, atol=1e-7 * np.max(np.abs(p1.weights)))
    note = sol.info["followers_fallback"]
    assert note.count("infeasible at gamma_ff") == FALLBACK_TRIES
    assert "--gamma-ff" in note and "--objective formation" in note


def test_an_inaccurate_answer_is_pruned_at_its_accuracy_where_that_keeps_its_rate(tmp_path):
    """A 30-agent heart outline (every agent on one curve): the leader-aware masters stall at
    a gap or dual infeasibility of ~1e-5, so weights of that size are noise; pruning there
    first (not at the requested 1e-6) keeps far fewer links, at the followers' rate of the
    1e-6 prune."""
    import json
    import math

    from rigidswarm.designer.p1 import COARSE_PRUNE_RATE_LOSS
    from rigidswarm.designer.p1_fast import REDUCED_TOL

    t = 2 * np.pi * np.arange(30) / 30
    heart = np.column_stack([4 * np.sin(t) ** 3, (13 * np.cos(t) - 5 * np.cos(2 * t)
                                                  - 2 * np.cos(3 * t) - np.cos(4 * t)) / 4])
    path = tmp_path / "heart.json"
    path.write_text(json.dumps({"positions": heart.tolist(), "leaders": [0, 7, 22]}))
    form = load_formation(path)
    d = design_sparse_stress(form, objective="followers")
    assert_valid(d)
    cert = d.solver["certificate"]
    accuracy = max(abs(cert["duality_gap"]), cert["dual_infeasibility"])
    assert d.solver["status"] == "optimal_inaccurate" and 1e-6 < accuracy <= REDUCED_TOL
    assert d.extra["prune_tol"] == 10.0 ** math.ceil(math.log10(accuracy))
    assert d.extra["prune_tol_requested"] == 1e-6
    # taken because it kept fewer links than the 1e-6 prune at its rate; the same answer
    # pruned at 1e-6 with no polish has more, at (near) that rate
    fine = design_sparse_stress(form, objective="followers", polish="none")
    assert d.n_edges < fine.n_edges
    assert d.metrics.follower_lambda_min >= (1 - COARSE_PRUNE_RATE_LOSS) \
        * fine.metrics.follower_lambda_min * (1 - 1e-3)


def test_an_unreachable_default_target_settles_on_the_first_master():
    """random:50:2:seed=3: 3x P1's follower rate is out of reach; the elastic answer of the
    first master (P1's and the leaders' links) already tells the reach, so the target settles
    at once and the column generation goes on from the same links, to a rate between P1's and
    the 2x cap (FALLBACK_REACH of the reach)."""
    form = load_formation("random:50:2:seed=3", [0, 1, 2])
    p1 = design_sparse_stress(form, objective="formation")
    d = design_sparse_stress(form, objective="followers")
    assert_valid(d)
    assert d.solver["status"] in ("optimal", "optimal_inaccurate")
    rounds = d.solver["round_log"]
    assert rounds[0]["elastic"] > 0 and rounds[1]["links"] == rounds[0]["links"]
    assert all(r["elastic"] < 1e-9 for r in rounds[1:])
    rate, base = d.metrics.follower_lambda_min, p1.metrics.follower_lambda_min
    # its last master stalls short of FINAL_TOL here (optimal_inaccurate: within ~1e-5 of γ_ff)
    assert rate >= d.params["gamma_ff"] - 1e-5
    assert 1.2 * base < rate < 2 * base


def test_radio_range_with_the_followers_objective():
    from rigidswarm.designer.api import design

    form = load_formation("random:12:2:seed=3", [0, 1, 2])
    radius = 1.5
    p1 = design(form, max_range=radius, objective="formation")
    d = design(form, max_range=radius, objective="followers", gamma="auto")
    assert_valid(d)
    assert d.solver["status"] == "optimal" and d.params["objective"] == "followers"
    assert max(np.linalg.norm(form.positions[i] - form.positions[j]) for i, j in d.edges) <= radius
    assert d.metrics.follower_lambda_min >= 2 * p1.metrics.follower_lambda_min
    assert d.n_edges <= p1.n_edges + 3  # about as sparse (the same L1 term)
    allowed = d.params.get("n_allowed")
    assert allowed is not None and allowed < form.n * (form.n - 1) // 2


def test_auto_leaders_on_a_cluster_design(capsys):
    from rigidswarm.designer.cluster import design_multicluster
    from rigidswarm.designer.leaders import select_for_design

    form = load_formation("random:60:2:seed=4")
    clustered = design_multicluster(form, tile_size=20)
    d, choice = select_for_design(clustered, 3)
    assert d.formation.leaders == choice.leaders and d.check().valid
    assert d.extra["clusters"] == clustered.extra["clusters"] and np.allclose(d.omega, clustered.omega)
    rng = np.random.default_rng(5)
    best = max(follower_lambda_min(d.omega, rng.choice(60, 3, replace=False)) for _ in range(300))
    assert choice.rate >= best - 1e-12
    res = subprocess.run([*CLI, "design", "random:60:2:seed=4", "--method", "cluster",
                          "--leaders", "auto:3"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "on the summed cluster stress" in res.stdout and "valid stress" in res.stdout


def test_many_leaders_on_a_sparse_design_beat_random_sets_within_the_budget():
    """K above the reduced model's `MODES` + D + 1 (an IndexError before: no mode was left to
    rank by): K spanning leaders, better than the best of 300 random sets, the polish within
    its budget of exact evaluations."""
    from rigidswarm.designer import leaders_sparse
    from rigidswarm.designer.cluster import design_multicluster

    form = load_formation("random:150:2:seed=2")
    d = design_multicluster(form)
    k = leaders_sparse.MODES + 3 + 7
    choice = leaders_sparse.select_leaders_sparse(d.sparse_omega, form.positions, k)
    assert len(set(choice.leaders)) == k and affine_rank(form.positions[list(choice.leaders)]) == 3
    assert choice.rate == pytest.approx(follower_lambda_min(d.omega, choice.leaders), rel=1e-5)
    rng = np.random.default_rng(5)
    best = max(follower_lambda_min(d.omega, rng.choice(150, k, replace=False)) for _ in range(300))
    assert choice.rate > best
    assert choice.evaluations <= leaders_sparse.EXACT_BUDGET + leaders_sparse.STARTS + 2
    # the same answer every time (the reduced model's Lanczos start is seeded)
    again = [leaders_sparse.select_leaders_sparse(d.sparse_omega, form.positions, 3).leaders
             for _ in range(2)]
    assert again[0] == again[1]


def test_a_formation_far_from_the_origin_designs_as_at_the_origin():
    """An offset of 1e6 (UTM metres) keeps the leaders spanning: the leader-aware design, valid
    with the same followers' rate as at the origin."""
    from rigidswarm.model.formations import Formation
    from tests.cases import assert_valid_afc_stress

    base = load_formation("random:8:2:seed=0").positions
    near, far = (design_sparse_stress(Formation("f", base + offset, leaders=(0, 1, 2)),
                                      objective="auto") for offset in (0.0, 1e6))
    assert far.params["objective"] == "followers" and far.metrics.leaders_span
    assert_valid_afc_stress(far)
    assert far.metrics.follower_lambda_min == pytest.approx(near.metrics.follower_lambda_min,
                                                            rel=1e-6)
