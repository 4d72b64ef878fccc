"""P1 on the paper's cases: real SDP solves with Clarabel (and SCS as an independent check)."""

import numpy as np
import pytest

from rigidswarm.designer.p1 import design_sparse_stress, solve_p1_cvxpy
from rigidswarm.designer.problem import DesignError, p1_data, recommended_alpha
from rigidswarm.model.formations import load_formation
from rigidswarm.model.stress import complete_graph_edges
from tests.cases import REFERENCE_CASES, assert_valid_afc_stress


@pytest.fixture(scope="module")
def designs():
    cache = {}

    def get(spec, alpha=None, polish="project", **kw):
        key = (spec, alpha, polish, tuple(sorted(kw.items())))
        if key not in cache:
            cache[key] = design_sparse_stress(
                load_formation(spec), alpha=alpha, polish=polish, **kw
            )
        return cache[key]

    return get


@pytest.mark.parametrize("case", REFERENCE_CASES, ids=lambda c: f"{c.formation}-a{c.alpha}")
def test_reference_case(designs, case):
    d = designs(case.formation, case.alpha)
    assert_valid_afc_stress(d)
    m = d.metrics
    if case.max_edges is not None:
        assert m.n_edges <= case.max_edges
    if case.min_convergence_ratio is not None:
        assert m.convergence_ratio > case.min_convergence_ratio
    if case.complete:
        n = m.n_agents
        assert m.n_edges == n * (n - 1) // 2
        nonzero = np.array(m.eigenvalues[m.dimension + 1 :])
        assert np.allclose(nonzero, 1.0, atol=1e-6)


def test_polygon_fig2_sequence(designs):
    """Paper Fig. 2: on the 10-gon, α = 0.5 is sparser than α = 1.5, sparser than α = 5, and
    convergence improves along the same sequence."""
    e = [designs("polygon-10", a).metrics for a in (0.5, 1.5, 5.0)]
    assert e[0].n_edges < e[1].n_edges < e[2].n_edges
    assert e[0].convergence_ratio < e[1].convergence_ratio < e[2].convergence_ratio


def test_recommended_alpha_is_printed_value():
    data = p1_data(load_formation("polygon-10").positions)
    assert recommended_alpha(data) == pytest.approx(0.52, abs=0.01)  # paper: 0.51–0.52


def test_xiao_reaches_generic_lower_bound_and_beats_published_rate(designs):
    d = designs("xiao-6", 0.8)
    assert d.metrics.n_edges == 2 * 6 - 2
    assert d.metrics.convergence_ratio > 0.385  # Xiao et al.'s published λ4
    # edge count is not monotone in α: the paper's α = 0.8 is sparser than the recommended one
    assert designs("xiao-6").metrics.n_edges > d.metrics.n_edges


def test_leader_follower_rate_reported(designs):
    d = designs("zhao-7")
    assert d.metrics.leaders_span is True
    assert d.metrics.follower_lambda_min > 0


@pytest.mark.parametrize("spec", ["cube", "octahedron", "prism:3", "random:8:3:seed=1"])
def test_3d_shapes(designs, spec):
    assert_valid_afc_stress(designs(spec))


@pytest.mark.parametrize("spec", ["random:10:2:seed=3", "grid:3x3"])
def test_more_shapes(designs, spec):
    assert_valid_afc_stress(designs(spec))


def test_pruning_breaks_equilibrium_and_polish_mends_it(designs):
    # the cvxpy path: its zero weights are ~1e-9, so pruning them visibly breaks eq. (4) (the
    # fast path's are ~1e-12 and pruning alone stays below the 1e-9 threshold)
    raw = designs("polygon-10", None, polish="none", solver_path="lmi")
    mended = designs("polygon-10", None, polish="project", solver_path="lmi")
    assert raw.extra["before_polish"]["null_residual"] > 1e-9 >= mended.metrics.null_residual
    assert raw.edges == mended.edges
    assert mended.extra["before_polish"]["null_residual"] == pytest.approx(
        raw.metrics.null_residual, rel=1e-6
    )


def test_rate_polish_raises_convergence_on_the_same_links(designs):
    plain = designs("polygon-10", 1.5, polish="project")
    fast = designs("polygon-10", 1.5, polish="rate")
    assert_valid_afc_stress(fast)
    assert set(fast.edges) <= set(plain.edges)
    assert fast.metrics.convergence_ratio > plain.metrics.convergence_ratio + 0.05  # 0.764 → 0.854
    assert fast.extra["before_polish"]["convergence_ratio"] == pytest.approx(
        plain.metrics.convergence_ratio, abs=1e-6
    )


@pytest.mark.parametrize(
    ("spec", "alpha"), [("polygon-10", 1.5), ("xiao-6", 0.8), ("zhao-7", None)]
)
def test_plain_formulation_agrees(spec, alpha):
    """The explicit spectral-norm formulation (the paper's code) and the two-LMI form reach the
    same optimum; the plain one is solved by Clarabel and, independently, by SCS."""
    f = load_formation(spec)
    data = p1_data(f.positions)
    a = recommended_alpha(data) if alpha is None else alpha
    lmi = solve_p1_cvxpy(data, a, 1.0, 0.1, "lmi")
    plain = solve_p1_cvxpy(data, a, 1.0, 0.1, "plain")
    scs = solve_p1_cvxpy(data, a, 1.0, 0.1, "plain", solver="SCS")
    assert lmi.status == plain.status == "optimal"
    assert plain.objective == pytest.approx(lmi.objective, rel=1e-6)
    assert scs.objective == pytest.approx(lmi.objective, rel=2e-3)
    support = np.abs(lmi.weights) > 1e-6 * np.abs(lmi.weights).max()
    assert np.array_equal(support, np.abs(plain.weights) > 1e-6 * np.abs(plain.weights).max())


def test_objective_is_optimal_against_known_feasible_points():
    """Any feasible ω scores no better than the solver's: Ω = c·QQᵀ (γ ≤ c ≤ β) is feasible."""
    import scipy.linalg

    f = load_formation("xiao-6")
    data = p1_data(f.positions)
    a = recommended_alpha(data)
    sol = solve_p1_cvxpy(data, a, 1.0, 0.1)
    q = scipy.linalg.null_space(f.augmented)
    for c in (0.1, 0.5, 1.0):
        omega = c * q @ q.T
        w = np.array([-omega[i, j] for i, j in complete_graph_edges(f.n)])
        assert np.abs(w).sum() - a * data.psi @ w >= sol.objective - 1e-7


@pytest.mark.parametrize(
    ("kw", "fragment"),
    [
        ({"alpha": -1.0}, "alpha"),
        ({"alpha": 0.0}, "alpha"),
        ({"gamma": 0.0}, "gamma"),
        ({"beta": 0.1, "gamma": 0.2}, "beta"),
        ({"alpha": float("nan")}, "finite"),
        ({"polish": "magic"}, "polish"),
        ({"solver_path": "warp"}, "solver path"),
        ({"beta": "1"}, "beta = '1' is not a number"),  # a design query's text, not a float
        ({"alpha": "x"}, "alpha = 'x' is not a number"),
        ({"prune_tol": -1.0}, "prune_tol = -1"),
        ({"gamma_ff": -1.0}, "gamma_ff = -1 must be in"),  # even where it is not used
    ],
)
def test_bad_hyperparameters(kw, fragment):
    with pytest.raises(DesignError) as info:
        design_sparse_stress(load_formation("xiao-6"), **kw)
    assert fragment in str(info.value)


def test_infeasible_candidate_set_is_reported():
    """A path graph carries no nonzero stress: no valid design exists on it."""
    f = load_formation("polygon-10")
    path = [(i, i + 1) for i in range(9)]
    with pytest.raises(DesignError) as info:
        design_sparse_stress(f, candidates=path)
    assert "allowed links" in str(info.value) or "no valid stress" in str(info.value)


def test_keep_edges_survive_pruning():
    """A kept link stays in the support even where P1 puts (numerically) zero weight on it."""
    f = load_formation("polygon-10")
    plain = design_sparse_stress(f, alpha=0.5)
    absent = next(e for e in complete_graph_edges(f.n) if e not in plain.edges)
    kept = design_sparse_stress(f, alpha=0.5, keep_edges=[absent[::-1]])
    assert absent in kept.edges
    assert set(plain.edges) <= set(kept.edges)
    assert_valid_afc_stress(kept)


def test_p1_too_large_for_memory_is_refused_before_allocating():
    """The complete graph of N = 1000 would need 18.6 GiB of dense P1 data: a DesignError that
    names the cluster design, raised before any of it is allocated (was a MemoryError)."""
    from rigidswarm.designer.problem import MAX_P1_BYTES

    with pytest.raises(DesignError, match=r"18.6 GiB .*cluster design"):
        p1_data(load_formation("random:1000:2").positions)
    data = p1_data(load_formation("random:40:2").positions)  # 780 links: far below the limit
    assert data.incidence.nbytes + data.psi_matrix.nbytes + data.e.nbytes < MAX_P1_BYTES / 1000


def test_near_coincident_agents_keep_the_small_weights_that_balance_them():
    """Each leader with a follower 1e-6 from it: the short links carry the followers' rate and
    weights ~1e-7 of the largest balance them; pruning at 1e-6 cut those (rank 5 of 8), so the
    prune tolerance is lowered, tenfold a step, until the links carry a valid stress (steps of
    1e-3 went to 1e-9 and kept 38 links where 1e-8 keeps 29, at the same rate)."""
    from rigidswarm.model.formations import Formation

    rng = np.random.default_rng(0)
    base = rng.uniform(-1.0, 1.0, (8, 2))
    pos = np.vstack([base, base[:3] + 1e-6 * rng.standard_normal((3, 2))])
    d = design_sparse_stress(Formation("pairs", pos, leaders=(0, 1, 2)), objective="followers")
    assert_valid_afc_stress(d)
    assert d.metrics.follower_lambda_min > 1e-3
    assert d.extra["prune_tol"] < d.extra["prune_tol_requested"] == 1e-6
    assert {(0, 8), (1, 9), (2, 10)} <= set(d.edges)
    # the step it took is the coarsest valid one: asked for one step coarser, pruning goes finer
    coarser = design_sparse_stress(Formation("pairs", pos, leaders=(0, 1, 2)),
                                   objective="followers", prune_tol=10 * d.extra["prune_tol"])
    assert coarser.extra["prune_tol"] == d.extra["prune_tol"] and coarser.n_edges == d.n_edges
    finer = design_sparse_stress(Formation("pairs", pos, leaders=(0, 1, 2)),
                                 objective="followers", prune_tol=d.extra["prune_tol"] / 10)
    assert_valid_afc_stress(finer)
    assert d.n_edges < finer.n_edges
    assert d.metrics.follower_lambda_min == pytest.approx(finer.metrics.follower_lambda_min,
                                                          rel=1e-6)


def test_a_solver_failure_offers_a_fix_only_where_there_is_one():
    """A solver that cannot run (GUROBI is not installed: cvxpy's SolverError, as when Clarabel
    fails on Lin's SDP for 120 agents in 3-D) is one DesignError line. P1's cvxpy paths name the
    other --solver-path; Lin's baseline, which `rigidswarm compare` runs, has no such option, and
    its row used to tell the user to "try --solver-path plain or SCS"."""
    from rigidswarm.designer.p1 import maximise_rate_on_support

    data = p1_data(load_formation("octahedron").positions, complete_graph_edges(6))
    with pytest.raises(DesignError, match=r"GUROBI failed .*; try --solver-path fast"):
        solve_p1_cvxpy(data, 1.0, 1.0, 0.1, path="lmi", solver="GUROBI")
    with pytest.raises(DesignError, match="GUROBI failed") as failed:
        maximise_rate_on_support(data, 1.0, solver="GUROBI")
    assert "--solver-path" not in str(failed.value) and "SCS" not in str(failed.value)
