"""Restricted candidate sets: range, forbidden and required links; real P1 solves."""

import numpy as np
import pytest

from rigidswarm.designer.candidates import candidate_set, design_restricted, min_degrees
from rigidswarm.designer.problem import DesignError
from rigidswarm.model.formations import load_formation
from tests.cases import assert_valid_afc_stress


def lengths(design):
    pos = design.formation.positions
    return np.array([np.linalg.norm(pos[i] - pos[j]) for i, j in design.edges])


@pytest.mark.parametrize("spec,radius", [("polygon-10", 3.3), ("random:12:2:seed=1", 1.5),
                                         ("random:9:3:seed=2", 1.9)])
def test_range_restricted_design_uses_no_link_longer_than_r(spec, radius):
    form = load_formation(spec)
    d = design_restricted(form, max_range=radius)
    assert_valid_afc_stress(d)
    assert lengths(d).max() <= radius + 1e-9
    full = np.linalg.norm(form.positions[:, None] - form.positions[None], axis=2)
    assert full.max() > radius  # the restriction was binding on the complete graph


def test_too_short_range_names_the_agent():
    with pytest.raises(DesignError, match=r"agent 0 has 2 allowed link\(s\) but needs at least 3"):
        design_restricted(load_formation("polygon-10"), max_range=1.3)


def test_gamma_above_gamma_max_names_gamma_max_and_auto_designs():
    """R = 2.4 keeps the cycle and the span-2 chords: a valid stress exists there (λ ratio
    0.095, the chords structure) but not with beta/gamma = 10; gamma auto designs at half of
    γ_max, and the error for gamma = 0.1 gives γ_max."""
    form = load_formation("polygon-10")
    with pytest.raises(DesignError, match=r"gamma = 0.1 is more than .*gamma_max = 0.09549"):
        design_restricted(form, max_range=2.4, gamma=0.1)
    d = design_restricted(form, max_range=2.4)
    assert_valid_afc_stress(d)
    assert d.n_edges == 20
    assert d.extra["gamma_max"] == pytest.approx(0.0954915, abs=1e-6)
    assert d.params["gamma"] == pytest.approx(0.5 * d.extra["gamma_max"])


def test_required_and_forbidden_links():
    form = load_formation("polygon-10")
    required, forbidden = [(0, 5), (6, 1)], [(0, 1), (4, 5)]
    d = design_restricted(form, required=required, forbidden=forbidden)
    assert_valid_afc_stress(d)
    w = dict(zip(d.edges, d.weights, strict=True))
    for i, j in [(0, 5), (1, 6)]:
        assert (i, j) in w and abs(w[(i, j)]) > 1e-3
    assert not ({(0, 1), (4, 5)} & set(d.edges))


def test_contradictory_restrictions_are_rejected():
    form = load_formation("polygon-10")
    with pytest.raises(DesignError, match="both required and forbidden"):
        candidate_set(form, forbidden=[(0, 5)], required=[(5, 0)])
    with pytest.raises(DesignError, match="beyond the range"):
        candidate_set(form, max_range=2.0, required=[(0, 5)])
    with pytest.raises(DesignError, match="must join two of the agents"):
        candidate_set(form, forbidden=[(0, 10)])


def test_min_degrees():
    assert list(min_degrees(load_formation("polygon-10").positions)) == [3] * 10
    assert list(min_degrees(load_formation("grid:3x4").positions)) == [2] * 12
