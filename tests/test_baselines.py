"""Baselines (Lin 2016, Zhao 2018, Yang 2018) on the paper's cases: real SDP solves, every
result through the same `check` as P1, graph structures verified by a certificate stress."""

import numpy as np
import pytest

from rigidswarm.designer.baselines.lin import lin_design
from rigidswarm.designer.baselines.structures import (
    ZHAO7_EDGES,
    StructureError,
    default_structure,
    henneberg_construction,
    structure_edges,
    verify_construction,
)
from rigidswarm.designer.baselines.xiao import published_xiao6_design, xiao_design
from rigidswarm.designer.baselines.yang import yang_design
from rigidswarm.designer.baselines.zhao import zhao_design
from rigidswarm.designer.problem import DesignError
from rigidswarm.model.formations import Formation, load_formation
from tests.cases import assert_valid_afc_stress

REFERENCE = ("polygon-10", "xiao-6", "zhao-7")


def generic_bound(n: int, d: int) -> int:
    return d * n - d * (d + 1) // 2 + 1


@pytest.mark.parametrize("spec", REFERENCE)
@pytest.mark.parametrize("method", [lin_design, zhao_design, yang_design], ids=lambda f: f.__name__)
def test_baseline_valid_on_reference(spec, method):
    design = method(load_formation(spec))
    assert_valid_afc_stress(design)


def test_lin_uses_the_papers_structures():
    poly = load_formation("polygon-10")
    assert default_structure(poly) == "wheel"
    d = lin_design(poly)
    assert d.n_edges == 18 == 2 * poly.n - 2  # hub + cycle of the paper's code (Fig. 2c)
    xiao = load_formation("xiao-6")
    assert default_structure(xiao) == "connelly-xiao6"
    assert lin_design(xiao).n_edges == 10


def test_chord_structure_is_the_circulant_grunbaum_stress():
    poly = load_formation("polygon-10")
    d = lin_design(poly, structure="chords")
    assert_valid_afc_stress(d)
    assert d.n_edges == 20
    cycle = [w for (i, j), w in zip(d.edges, d.weights, strict=True) if (j - i) % 10 in (1, 9)]
    chord = [w for (i, j), w in zip(d.edges, d.weights, strict=True) if (j - i) % 10 in (2, 8)]
    theta = 2 * np.pi / 10
    assert np.allclose(cycle, cycle[0]) and np.allclose(chord, chord[0])
    assert chord[0] / cycle[0] == pytest.approx(-(1 - np.cos(theta)) / (1 - np.cos(2 * theta)))


def test_lin_maximises_rate_on_the_graph_zhao_is_feasible_only():
    form = load_formation("polygon-10")
    edges = (*structure_edges(form, "chords"), (0, 5), (2, 7))
    lin, zhao = lin_design(form, edges=edges), zhao_design(form, edges=edges)
    assert lin.metrics.convergence_ratio >= zhao.metrics.convergence_ratio - 1e-6
    assert set(lin.edges) <= set(edges) and set(zhao.edges) <= set(edges)


def test_zhao_on_zhaos_graph_with_leaders():
    form = load_formation("zhao-7")
    d = zhao_design(form)
    assert set(d.edges) == set(ZHAO7_EDGES)
    assert d.metrics.follower_lambda_min > 1e-3  # leaders 0, 1, 2 span the plane


def test_lin_on_a_flexible_graph_fails_clearly():
    form = load_formation("polygon-10")
    cycle = [(i, (i + 1) % 10) for i in range(10)]
    with pytest.raises(DesignError, match="not universally rigid"):
        lin_design(form, edges=cycle)


@pytest.mark.parametrize("spec", ["random:9:2:seed=1", "random:14:2:seed=2", "random:8:3:seed=3"])
def test_henneberg_reaches_generic_bound_with_certificate(spec):
    form = load_formation(spec)
    c = henneberg_construction(form.positions)
    assert c.surplus == 0
    assert len(c.edges) == generic_bound(form.n, form.dim)
    assert verify_construction(form, c)
    assert_valid_afc_stress(lin_design(form, structure="henneberg"))


def test_henneberg_on_a_grid_and_refusal_on_a_cube():
    """Collinear agents: some additions cannot cancel a link (surplus), the certificate holds.
    The cube's first D+2 agents include a coplanar face: a clear refusal."""
    grid = load_formation("grid:3x4")
    c = henneberg_construction(grid.positions)
    assert verify_construction(grid, c)
    assert len(c.edges) == generic_bound(grid.n, grid.dim) + c.surplus
    with pytest.raises(StructureError, match="general position"):
        henneberg_construction(load_formation("cube").positions)


def test_yang_banded_pattern():
    form = load_formation("random:9:2:seed=4")
    d = yang_design(form)
    assert_valid_afc_stress(d)
    assert all(j - i <= form.dim + 1 for i, j in d.edges)


@pytest.mark.parametrize("spec", ["grid:3x4", "cube"])
def test_yang_reported_invalid_on_degenerate_windows(spec):
    """Agents on a line / face inside a band window: the banded factor loses rank. The result
    is shown invalid with the reason, not repaired."""
    d = yang_design(load_formation(spec))
    verdict = d.check()
    assert not verdict.valid
    assert any("rank" in r for r in verdict.reasons)
    assert d.extra["factor_rank"] < d.formation.n - d.formation.dim - 1


# --- Xiao et al. (2022): exact minimum-link design by branch and bound -----------------------


def test_xiao_branch_and_bound_finds_the_generic_bound_on_xiao6():
    """Without any incumbent the search finds and proves 10 = 2N − 2 links (the paper: Xiao's
    stress has 10 links; P1 at α = 0.8 too)."""
    form = load_formation("xiao-6")
    d = xiao_design(form, use_p1_incumbent=False)
    assert_valid_afc_stress(d)
    assert d.n_edges == 10 == generic_bound(6, 2)
    assert d.extra["optimal"] and d.extra["lower_bound"] == 10 and d.extra["gap"] == 0
    # the convergence requirement of the MISDP holds: λ_{D+2}/λ_max >= gamma/beta
    assert d.metrics.convergence_ratio >= 0.1 - 1e-6


def test_xiao_node_limit_returns_best_found_with_gap():
    form = load_formation("zhao-7")
    d = xiao_design(form, node_limit=5)
    assert_valid_afc_stress(d)
    assert not d.extra["optimal"]
    assert d.extra["lower_bound"] <= d.n_edges
    assert d.extra["gap"] == d.n_edges - d.extra["lower_bound"]


def test_published_xiao_stress_is_shown_invalid_as_printed():
    form = load_formation("xiao-6")
    printed = published_xiao6_design(form)
    verdict = printed.check()
    assert not verdict.valid and any("equilibrium" in r for r in verdict.reasons)
    assert printed.n_edges == 10
    assert printed.metrics.convergence_ratio == pytest.approx(0.385, abs=0.002)
    projected = published_xiao6_design(form, project=True)
    assert_valid_afc_stress(projected)
    assert projected.metrics.convergence_ratio == pytest.approx(0.385, abs=0.01)


def test_published_xiao_stress_is_refused_on_another_formation():
    """The printed matrix is a stress of xiao-6's affine images only: elsewhere it is an error,
    not a design (the service would have answered it as ok)."""
    xiao = load_formation("xiao-6")
    image = published_xiao6_design(Formation("image", xiao.positions @ [[2.0, 1.0], [0.3, -1.0]]
                                             + 1e3))
    assert image.n_edges == 10
    printed = published_xiao6_design(xiao).metrics.null_residual  # the 2 printed decimals
    assert image.metrics.null_residual == pytest.approx(printed, rel=0.1)
    for other in ("polygon:6", "octahedron"):
        with pytest.raises(DesignError, match="is for xiao-6"):
            published_xiao6_design(load_formation(other))


@pytest.mark.parametrize("method", [yang_design, lin_design])
def test_baselines_far_from_the_origin_design_as_at_the_origin(method):
    """1e9 from the origin: the henneberg construction saw a hyperplane and Yang's null spaces
    came out wrong (residual 0.37) from the offset's round-off alone."""
    base = load_formation("random:8:2:seed=2").positions
    near, far = (method(Formation("f", base + offset)) for offset in (0.0, 1e9))
    assert_valid_afc_stress(far)
    assert far.edges == near.edges
    assert far.metrics.convergence_ratio == pytest.approx(near.metrics.convergence_ratio, rel=1e-6)


def test_a_solver_failure_in_zhao_is_a_design_error():
    """Zhao's LMI on a helix of 20 agents: Clarabel fails; a DesignError (one line in the CLI,
    an error row in compare), not cvxpy's SolverError."""
    t = np.linspace(0.0, 4 * np.pi, 20)
    helix = Formation("helix", np.c_[np.cos(t), np.sin(t), 0.2 * t])
    with pytest.raises(DesignError):
        zhao_design(helix)
