"""γ_max of an allowed link set and the smallest range R* that admits a valid stress (real SDPs)."""

import numpy as np
import pytest

from rigidswarm.designer.candidates import candidate_set, design_restricted
from rigidswarm.designer.problem import DesignError
from rigidswarm.designer.range import gamma_max, holds, pair_lengths, poor_agents, range_up, smallest_range
from rigidswarm.model.formations import load_formation
from rigidswarm.model.stress import complete_graph_edges
from tests.cases import assert_valid_afc_stress


def within(positions, radius):
    pairs, lengths = pair_lengths(positions)
    return [e for e, x in zip(pairs, lengths, strict=True) if x <= radius]


def test_gamma_max_is_reached_by_a_valid_stress_and_bounds_p1():
    """The stress that reaches γ_max is an equilibrium with its eigenvalues in [γ_max, β]; P1
    at 0.9 γ_max designs, P1 at 1.1 γ_max is infeasible."""
    form = load_formation("random:12:2:seed=1", [0, 1, 2])
    edges = within(form.positions, 1.3)
    g = gamma_max(form.positions, edges)
    assert g.converged and 0 < g.gamma_max < 1
    from rigidswarm.designer.problem import p1_data

    data = p1_data(form.positions, edges)
    assert np.linalg.norm(data.e @ g.weights) < 1e-7 * np.linalg.norm(g.weights)
    eig = np.linalg.eigvalsh(data.psi_matrix @ np.diag(g.weights) @ data.psi_matrix.T)
    assert eig[0] == pytest.approx(g.gamma_max, abs=1e-6) and eig[-1] <= 1 + 1e-6
    d = design_restricted(form, max_range=1.3, gamma=0.9 * g.gamma_max)
    assert_valid_afc_stress(d)
    with pytest.raises(DesignError, match="more than any stress"):
        design_restricted(form, max_range=1.3, gamma=1.1 * g.gamma_max)


def test_complete_graph_reaches_beta_and_a_cycle_nothing():
    p = load_formation("polygon-10").positions
    assert gamma_max(p, complete_graph_edges(10), beta=2.0).gamma_max == pytest.approx(2.0, 1e-6)
    cycle = gamma_max(p, [(i, (i + 1) % 10) for i in range(10)])
    assert not cycle.admits_stress


def test_smallest_range_is_a_pair_distance_with_a_stress_just_above_and_none_below():
    form = load_formation("random:12:2:seed=1")
    v = smallest_range(form.positions)
    pairs, lengths = pair_lengths(form.positions)
    assert np.min(np.abs(lengths - v.smallest_range)) < 1e-12
    below = np.max(lengths[lengths < v.smallest_range])
    assert not gamma_max(form.positions, within(form.positions, below)).admits_stress
    assert gamma_max(form.positions, within(form.positions, v.smallest_range)).admits_stress
    assert v.solves < len(pairs)  # bisection, not a scan


def test_too_short_range_says_so_and_gives_r_star():
    form = load_formation("random:12:2:seed=1")
    r_star = smallest_range(form.positions).smallest_range
    r = r_star * 0.999
    with pytest.raises(DesignError, match=rf"no valid stress within R = {r:g}; the smallest "
                       rf"range that admits one is {range_up(r_star)}"):
        design_restricted(form, max_range=r)
    # at R* itself γ_max is tiny (3.6e-5 here) and P1 numerically delicate; 5 % more range is
    # comfortable
    assert_valid_afc_stress(design_restricted(form, max_range=1.05 * r_star))


def test_forbidden_links_name_the_agents_that_cannot_be_held():
    """Agent 4 keeps only links to 0 and 9 (collinear with it? no: two links in 2-D cannot hold
    a generic point) — the check names it; the local test agrees."""
    form = load_formation("polygon-10")
    forbidden = [(4, j) for j in range(10) if j not in (4, 3, 5, 0)]
    cs = candidate_set(form, forbidden=forbidden)
    assert poor_agents(form.positions, cs.edges) == []  # three links in general position hold it
    forbidden.append((0, 4))
    with pytest.raises(DesignError, match=r"agent 4 has 2 allowed link\(s\) but needs at least 3"):
        design_restricted(form, forbidden=forbidden)
    p = form.positions
    assert not holds(p, 4, [3, 5]) and holds(p, 4, [3, 5, 0])
