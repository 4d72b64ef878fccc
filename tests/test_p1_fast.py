"""The fast P1 path (column generation + rank-one IPM) against the cvxpy references, with its
optimality certificate recomputed here from the returned weights and duals."""

import numpy as np
import pytest

from rigidswarm.designer.p1 import design_sparse_stress, prune_mask, solve_p1_cvxpy
from rigidswarm.designer.p1_fast import solve_p1_fast
from rigidswarm.designer.problem import DesignError, p1_data, recommended_alpha
from rigidswarm.model.formations import augmented_configuration, load_formation
from rigidswarm.model.stress import stress_matrix
from tests.cases import assert_valid_afc_stress

BETA, GAMMA = 1.0, 0.1
REL_OBJ = 1e-6

AGREEMENT_CASES = [
    ("polygon-10", 0.5, "plain"),
    ("polygon-10", None, "lmi"),
    ("polygon-10", 1.5, "lmi"),
    ("polygon-10", 5.0, "lmi"),
    ("xiao-6", 0.8, "plain"),
    ("zhao-7", None, "lmi"),
    ("cube", None, "lmi"),
    ("octahedron", None, "lmi"),
    ("grid:3x4", None, "lmi"),
    ("random:10:2:seed=1", None, "lmi"),
    ("random:12:2:seed=4", None, "plain"),
    ("random:10:3:seed=2", None, "lmi"),
]


def reduced_costs_independent(formation, data, alpha, x1, x2, y):
    """g_e = α ψ_e + b_eᵀ Q (X₁−X₂) Qᵀ b_e − (Eᵀy)_e via N × N matrices and position blocks."""
    pos = formation.positions
    pbar = augmented_configuration(pos)
    w_mat = data.q @ (x1 - x2) @ data.q.T  # the dual in the agents' coordinates
    yb = y.reshape(pos.shape[0], pbar.shape[0])  # block i of y is the multiplier of (ΩP̄ᵀ)_i
    g = []
    for i, j in data.edges:
        psi_e = w_mat[i, i] + w_mat[j, j] - 2 * w_mat[i, j]
        diff = pbar[:, i] - pbar[:, j]
        psi_norm = np.sum((data.q[i] - data.q[j]) ** 2)
        g.append(alpha * psi_norm + psi_e - diff @ (yb[i] - yb[j]))
    return np.array(g)


def check_certificate(formation, data, alpha, c, sol, tol=1e-6):
    w = sol.weights
    omega = stress_matrix(data.n, data.edges, w)
    pbar = augmented_configuration(formation.positions)
    eig = np.linalg.eigvalsh(data.q.T @ omega @ data.q)
    # primal feasibility (eq. 9b–d)
    assert eig[0] >= GAMMA - tol
    assert eig[-1] <= BETA + tol
    assert np.linalg.norm(omega @ pbar.T) <= tol * max(np.linalg.norm(omega), 1.0)
    # dual feasibility on every candidate: X ⪰ 0 and |g_e| ≤ c_e
    assert np.linalg.eigvalsh(sol.x1)[0] >= -tol
    assert np.linalg.eigvalsh(sol.x2)[0] >= -tol
    g = reduced_costs_independent(formation, data, alpha, sol.x1, sol.x2, sol.y)
    assert np.all(np.abs(g) <= c + tol * (1 + c.max())), np.max(np.abs(g) - c)
    # zero duality gap: c'|ω| − αψ'ω = γ tr X₁ − β tr X₂
    primal = c @ np.abs(w) - alpha * data.psi @ w
    dual = GAMMA * np.trace(sol.x1) - BETA * np.trace(sol.x2)
    assert primal - dual <= tol * (1 + abs(primal))
    assert primal == pytest.approx(sol.objective, rel=1e-9, abs=1e-12)
    # complementary slackness seen through the support: links carrying weight are tight
    supp = prune_mask(w, 1e-4)
    assert np.allclose(np.abs(g[supp]), c[supp], rtol=1e-4, atol=1e-6)
    assert sol.info["certificate"]["optimal"]


@pytest.mark.parametrize("spec, alpha, ref_path", AGREEMENT_CASES,
                         ids=[f"{s}-a{a}-{p}" for s, a, p in AGREEMENT_CASES])
def test_fast_matches_reference_and_is_certified(spec, alpha, ref_path):
    formation = load_formation(spec)
    data = p1_data(formation.positions)
    a = recommended_alpha(data) if alpha is None else alpha
    ref = solve_p1_cvxpy(data, a, BETA, GAMMA, ref_path)
    fast = solve_p1_fast(data, a, BETA, GAMMA)
    assert fast.status == "optimal"
    assert abs(fast.objective - ref.objective) <= REL_OBJ * max(abs(ref.objective), 1e-3)
    check_certificate(formation, data, a, np.ones(data.m), fast)
    # same support after pruning, polishing and verification
    d_fast = design_sparse_stress(formation, alpha=alpha, solver_path="fast")
    d_ref = design_sparse_stress(formation, alpha=alpha, solver_path=ref_path)
    assert_valid_afc_stress(d_fast)
    assert sorted(d_fast.edges) == sorted(d_ref.edges)
    assert d_fast.metrics.convergence_ratio == pytest.approx(d_ref.metrics.convergence_ratio,
                                                             rel=1e-3)


@pytest.mark.parametrize("spec", ["random:30:2:seed=3", "polygon:24", "random:30:3:seed=5"])
def test_column_generation_matches_one_shot_solve(spec):
    """With a small initial candidate subset, column generation reaches the optimum of the solve
    on all candidates, certified on all of them."""
    formation = load_formation(spec)
    data = p1_data(formation.positions)
    a = recommended_alpha(data)
    full = solve_p1_fast(data, a, BETA, GAMMA, full_solve_max_edges=data.m)
    lines: list[str] = []
    cg = solve_p1_fast(data, a, BETA, GAMMA, full_solve_max_edges=10, progress=lines.append)
    assert full.info["rounds"] == 1
    assert cg.info["rounds"] >= 2 and len(lines) == cg.info["rounds"]
    assert cg.info["master_links"] < data.m
    assert cg.status == "optimal"
    assert cg.objective == pytest.approx(full.objective, rel=REL_OBJ)
    assert np.array_equal(prune_mask(cg.weights), prune_mask(full.weights))
    check_certificate(formation, data, a, np.ones(data.m), cg)


RANGE = 1.6


def test_restricted_candidates():
    formation = load_formation("random:14:2:seed=7")
    pos = formation.positions
    edges = [(i, j) for i in range(14) for j in range(i + 1, 14)
             if np.linalg.norm(pos[i] - pos[j]) < RANGE]
    data = p1_data(pos, edges)
    assert data.m < 91
    a = recommended_alpha(data)
    ref = solve_p1_cvxpy(data, a, BETA, GAMMA, "lmi")
    fast = solve_p1_fast(data, a, BETA, GAMMA, full_solve_max_edges=20)
    assert fast.weights.shape == (data.m,)
    assert fast.objective == pytest.approx(ref.objective, rel=REL_OBJ)
    check_certificate(formation, data, a, np.ones(data.m), fast)
    d_fast = design_sparse_stress(formation, candidates=edges, solver_path="fast")
    d_ref = design_sparse_stress(formation, candidates=edges, solver_path="lmi")
    assert set(d_fast.edges) <= set(edges)
    assert sorted(d_fast.edges) == sorted(d_ref.edges)


def test_l1_weights():
    formation = load_formation("random:12:2:seed=2")
    data = p1_data(formation.positions)
    a = recommended_alpha(data)
    c = np.random.default_rng(0).uniform(0.5, 2.0, data.m)
    ref = solve_p1_cvxpy(data, a, BETA, GAMMA, "lmi", l1_weights=c)
    fast = solve_p1_fast(data, a, BETA, GAMMA, l1_weights=c)
    unweighted = solve_p1_fast(data, a, BETA, GAMMA)
    assert fast.objective == pytest.approx(ref.objective, rel=REL_OBJ)
    assert not np.isclose(fast.objective, unweighted.objective, rtol=1e-3)
    check_certificate(formation, data, a, c, fast)
    cg = solve_p1_fast(data, a, BETA, GAMMA, l1_weights=c, full_solve_max_edges=10)
    assert cg.objective == pytest.approx(ref.objective, rel=REL_OBJ)
    check_certificate(formation, data, a, c, cg)


def test_infeasible_candidate_set_is_reported():
    """A path graph carries no universally rigid stress: the fast path says infeasible, and
    design_sparse_stress turns that into the same DesignError as the reference path."""
    formation = load_formation("random:8:2:seed=1")
    path = [(i, i + 1) for i in range(7)]
    data = p1_data(formation.positions, path)
    sol = solve_p1_fast(data, recommended_alpha(data), BETA, GAMMA)
    assert sol.status == "infeasible"
    for solver_path in ("fast", "lmi"):
        with pytest.raises(DesignError, match="at any gamma: they cannot hold the formation"):
            design_sparse_stress(formation, candidates=path, solver_path=solver_path)


def test_a_gamma_above_what_the_allowed_links_reach_is_refused_with_their_limit():
    """Links that carry a stress, but not with this gamma: the error gives the links' γ_max,
    and a gamma just below it designs a valid stress."""
    formation = load_formation("polygon-10")
    links = [(i, (i + k) % 10) for i in range(10) for k in (1, 2)]
    with pytest.raises(DesignError, match="they allow at most gamma = ") as refused:
        design_sparse_stress(formation, candidates=links, gamma=0.9)
    limit = float(str(refused.value).split("at most gamma = ")[1].split(";")[0])
    assert 0 < limit < 0.9
    design = design_sparse_stress(formation, candidates=links, gamma=0.95 * limit)
    assert design.check().valid and set(design.edges) <= {tuple(sorted(e)) for e in links}


def test_a_final_master_that_stalls_short_of_final_tol_is_usable_not_failed():
    """random:100:2 within R = 0.45 as `rigidswarm design` runs it (one BLAS thread): the last
    master stalled at a duality gap of 2e-7 (> CERT_TOL, the IPM short of FINAL_TOL) and the
    design was refused as 'failed' although ω was feasible. It is `optimal_inaccurate` now, and
    a feasible ω whose gap or dual infeasibility exceeds REDUCED_TOL is still not usable."""
    from dataclasses import replace

    from rigidswarm.designer.api import design
    from rigidswarm.designer.p1 import designer_threads
    from rigidswarm.designer.p1_fast import CERT_TOL, REDUCED_TOL, Certificate

    with designer_threads():
        d = design("random:100:2:seed=1", max_range=0.45, gamma="auto")
    assert d.check().valid
    assert d.extra["longest_link"] <= 0.45
    assert d.solver["status"] in ("optimal", "optimal_inaccurate")
    stalled = Certificate(4.63793, 4.63792, 2.2e-7, 7e-7, 0.0, 1e-14, 1e-10, 3e-17, 0.0)
    assert stalled.primal_feasible and not stalled.optimal and stalled.within(REDUCED_TOL)
    assert not replace(stalled, duality_gap=10 * REDUCED_TOL).within(REDUCED_TOL)
    assert not replace(stalled, lambda_min_minus_gamma=-10 * CERT_TOL).within(REDUCED_TOL)


def test_an_iterate_within_reduced_accuracy_is_usable_and_that_close_to_the_optimum():
    """The interior-point iterates of one P1 master, stopped after k iterations: those the
    status calls usable (not ``failed``) are feasible and within REDUCED_TOL of the optimum's
    objective; one whose gap lies between ROUND_TOL and REDUCED_TOL, short of converging, is
    usable (a 120-agent heart outline's leader-aware masters stalled there and were called
    failed), and a feasible one further out is not."""
    from rigidswarm.designer import p1_fast as fast
    from rigidswarm.designer.conic import solve_restricted

    data = p1_data(load_formation("random:12:2:seed=1").positions)
    alpha, c = recommended_alpha(data), np.ones(data.m)
    u, sv, f = fast.row_basis(data.e)

    def stopped_after(k: int) -> tuple:
        res = solve_restricted(fast._links(data), data.psi, f, c, alpha, BETA, GAMMA,
                               fast.ELASTIC_PENALTY, fast.FINAL_TOL, max_iter=k)
        cert = fast.certify(data, alpha, BETA, GAMMA, c, res.w, res.x1, res.x2,
                            u @ (res.y / sv), res.s)
        return cert, fast.solution_status(cert, res, settled=True), res.converged

    optimum, status, _ = stopped_after(100)
    assert status == "optimal"
    iterates = [stopped_after(k) for k in range(4, 20)]
    for cert, status, _ in iterates:
        if status in ("optimal", "optimal_inaccurate"):
            assert cert.primal_feasible
            assert (cert.primal_objective - optimum.primal_objective) \
                <= fast.REDUCED_TOL * (1 + abs(optimum.primal_objective))
    assert any(fast.ROUND_TOL < cert.duality_gap <= fast.REDUCED_TOL and not converged
               and status == "optimal_inaccurate" for cert, status, converged in iterates)
    assert any(cert.primal_feasible and cert.duality_gap > fast.REDUCED_TOL and status == "failed"
               for cert, status, _ in iterates)


def test_a_huge_alpha_is_feasible_as_any_alpha():
    """α only weighs the objective (P1's feasible set does not depend on it): at α = 1e9 the fast
    path is certified like the reference, not reported infeasible."""
    formation = load_formation("random:10:2:seed=1")
    data = p1_data(formation.positions)
    sol = solve_p1_fast(data, 1e9, BETA, GAMMA)
    assert sol.status == "optimal", sol.info["certificate"]
    design = design_sparse_stress(formation, alpha=1e9)
    assert_valid_afc_stress(design)
    assert design.n_edges == design_sparse_stress(formation, alpha=1e9, solver_path="lmi").n_edges


def test_leader_links_join_each_follower_to_its_nearest_leaders_and_its_farthest():
    from rigidswarm.designer.p1_fast import leader_links

    form = load_formation("random:30:2:seed=4")
    leaders, dim = list(range(8)), form.dim
    data = p1_data(form.positions)
    mask = leader_links(data, tuple(range(8, form.n)))
    ends = np.array(data.edges)
    at = np.isin(ends, leaders)
    assert np.all(mask[at.all(axis=1)])  # every link between two leaders
    assert not np.any(mask[~at.any(axis=1)])  # none between two followers
    chosen = {tuple(e) for e in ends[mask]}
    for f in range(8, form.n):
        dist = np.linalg.norm(form.positions[leaders] - form.positions[f], axis=1)
        order = np.argsort(dist, kind="stable")
        for leader in [*order[:dim + 1], order[-1]]:
            assert (min(leader, f), max(leader, f)) in chosen
    # each follower's D + 2 and each leader's D + 2 at most, not all 8 × 22 leader-follower links
    assert np.count_nonzero(mask & ~at.all(axis=1)) <= (dim + 2) * form.n
    assert np.count_nonzero(mask) < np.count_nonzero(at.any(axis=1))


def test_a_master_solved_again_to_final_tol_continues_its_path():
    """`solve_restricted(start=...)`: the same master, first to ROUND_TOL, then on to FINAL_TOL
    from that answer's iterate, reaches the optimum of a fresh FINAL_TOL solve in fewer new
    iterations; a start from another problem's answer is refused."""
    from rigidswarm.designer.p1_fast import (
        ELASTIC_PENALTY,
        FINAL_TOL,
        ROUND_TOL,
        initial_links,
        solve_subset,
    )
    from rigidswarm.designer.problem import l1_costs

    data = p1_data(load_formation("random:40:2:seed=3").positions)
    alpha, c = recommended_alpha(data), l1_costs(None, data.m)
    mask = initial_links(data, 12, 3)
    args = (data, mask, alpha, BETA, GAMMA, c, ELASTIC_PENALTY)
    rough, _ = solve_subset(*args, ROUND_TOL)
    fresh, _ = solve_subset(*args, FINAL_TOL)
    continued, _ = solve_subset(*args, FINAL_TOL, start=rough)
    assert continued.converged and fresh.converged
    assert continued.dual_residual <= FINAL_TOL
    assert continued.primal_objective == pytest.approx(fresh.primal_objective, rel=1e-8)
    assert np.max(np.abs(continued.w - fresh.w)) <= 1e-5 * np.max(np.abs(fresh.w))
    assert continued.iterations < fresh.iterations - 5
    other = mask.copy()
    other[np.flatnonzero(~mask)[:3]] = True
    with pytest.raises(ValueError, match="same problem"):
        solve_subset(data, other, alpha, BETA, GAMMA, c, ELASTIC_PENALTY, FINAL_TOL, start=rough)


def test_a_column_generation_told_to_stop_when_few_links_enter_stops_there():
    """``stop_entering``: the P1 solve behind the default γ_ff ends once at most that fraction of
    its master would enter (and few leave); its answer is usable (``optimal_inaccurate``, not
    certified) and its follower rate close to the certified P1's."""
    from rigidswarm.designer.p1 import designer_threads
    from rigidswarm.designer.p1_fast import ROUND_TOL
    from rigidswarm.model.stress import follower_lambda_min

    formation = load_formation("random:60:2:seed=2", [0, 1, 2])
    data = p1_data(formation.positions)
    alpha = recommended_alpha(data)
    with designer_threads():
        full = solve_p1_fast(data, alpha, BETA, GAMMA)
        early = solve_p1_fast(data, alpha, BETA, GAMMA, final_tol=ROUND_TOL, stop_entering=0.02)
    assert full.status == "optimal" and early.status == "optimal_inaccurate"
    last = early.info["round_log"][-1]
    assert 0 < last["entering"] <= 0.02 * last["links"]
    assert early.info["rounds"] < full.info["rounds"]

    def rate(sol):
        omega = stress_matrix(data.n, data.edges, sol.weights)
        return follower_lambda_min(omega, formation.leaders) / np.linalg.eigvalsh(omega)[-1]

    assert rate(early) == pytest.approx(rate(full), rel=1e-2)
    assert early.objective == pytest.approx(full.objective, rel=1e-4)


def test_a_light_link_leaves_the_leader_aware_master_only_when_far_from_tight():
    """`next_support`: with the leader-aware ``scale`` (γ_ff/β ≪ 1) a link below DROP_WEIGHT of
    max|ω| stays while its |g_e| is within FAR_SLACK of c_e (it may carry the followers' rate)
    and leaves beyond; P1's rule (scale 1) drops any such link off tight by DROP_SLACK."""
    from rigidswarm.designer.p1_fast import DROP_SLACK, DROP_WEIGHT, FAR_SLACK, next_support

    c = np.ones(6)
    mask = np.array([True, True, True, True, False, False])
    w = np.array([1.0, 0.5 * DROP_WEIGHT, 0.5 * DROP_WEIGHT, 2 * DROP_WEIGHT])
    slack = np.array([0.0, -2 * FAR_SLACK, -10 * DROP_SLACK, -2 * FAR_SLACK, 0.1, 0.2])
    enter = np.array([4, 5])
    drops = np.zeros(6, dtype=int)
    leader_aware, _ = next_support(mask, drops, w, slack, enter, c, 1, 1e-3, 0.5)
    assert leader_aware.tolist() == [True, False, True, True, True, True]
    p1, dropped = next_support(mask, drops, w, slack, enter, c, 1, 1.0, 0.5)
    assert p1.tolist() == [True, False, False, True, True, True]
    assert dropped.tolist() == [0, 1, 1, 0, 0, 0]
