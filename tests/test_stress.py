import numpy as np
import pytest

from rigidswarm.model.formations import load_formation
from rigidswarm.model.stress import (
    StressDesign,
    check_stress,
    complete_graph_edges,
    design_from_weights,
    edges_from_matrix,
    incidence_matrix,
    largest_eigenvalue,
    null_residual,
    stress_matrix,
    stress_metrics,
)


def test_stress_matrix_equals_incidence_form():
    rng = np.random.default_rng(0)
    edges = complete_graph_edges(6)
    w = rng.normal(size=len(edges))
    b = incidence_matrix(6, edges)
    assert np.allclose(stress_matrix(6, edges, w), b @ np.diag(w) @ b.T)
    e2, w2 = edges_from_matrix(stress_matrix(6, edges, w))
    assert e2 == edges and np.allclose(w2, w)
    # a link listed twice adds up (Ω is the sum over the list); a weight per link or an error
    assert np.allclose(stress_matrix(3, [(0, 1), (1, 0)], np.array([1.0, 2.0])),
                       stress_matrix(3, [(0, 1)], np.array([3.0])))
    with pytest.raises(ValueError, match="2 edges but 1 weights"):
        stress_matrix(3, [(0, 1), (1, 2)], np.array([1.0]))


def test_large_design_figures_match_their_dense_definitions():
    """The fast paths of large designs (λ_max by Lanczos, ‖Ω‖₂ from the spectrum, vectorised
    degrees) give the figures of the plain definitions."""
    from rigidswarm.designer.baselines.yang import yang_design
    from rigidswarm.model.stress import LANCZOS_MIN_N

    f = load_formation(f"random:{LANCZOS_MIN_N + 50}:2:seed=3")
    raw = yang_design(f)
    omega = 3.7 * raw.omega  # not normalised
    eig = np.linalg.eigvalsh(omega)
    assert abs(largest_eigenvalue(omega) - eig[-1]) <= 1e-12 * eig[-1]
    assert null_residual(omega, f.positions) == pytest.approx(
        null_residual(omega, f.positions, omega_norm=float(np.abs(eig).max())), rel=1e-9)
    m = stress_metrics(omega, f.positions, raw.edges)
    degree = np.zeros(f.n, dtype=int)
    for i, j in raw.edges:
        degree[i] += 1
        degree[j] += 1
    assert m.max_degree == degree.max() and m.n_edges == len(raw.edges)
    assert m.n_positive == int(np.sum(raw.weights > 0))
    d = design_from_weights(f, raw.edges, 3.7 * raw.weights, method="test")
    assert abs(d.metrics.lambda_max - 1.0) < 1e-12 and d.check().metrics.rank == m.rank


def _exact_stress(spec):
    """Ω = Q Qᵀ: a valid (dense) stress for any configuration, built without any solver."""
    import scipy.linalg

    f = load_formation(spec)
    q = scipy.linalg.null_space(f.augmented)
    return f, q @ q.T


@pytest.mark.parametrize("spec", ["polygon-10", "xiao-6", "cube", "random:9:3:seed=2"])
def test_check_accepts_projector_stress(spec):
    f, omega = _exact_stress(spec)
    verdict = check_stress(omega, f.positions)
    assert verdict.valid, verdict.explain()
    assert verdict.metrics.rank == f.n - f.dim - 1
    assert verdict.metrics.convergence_ratio == pytest.approx(1.0)


def test_check_rejects_and_explains():
    f, omega = _exact_stress("polygon-10")
    bad_psd = omega - 0.5 * np.outer(np.ones(10), np.ones(10)) / 10 + omega @ omega * 0
    assert not check_stress(-omega, f.positions).valid
    assert "not PSD" in check_stress(-omega, f.positions).explain()
    # a Laplacian: PSD but rank N−1 and P not an equilibrium
    lap = stress_matrix(10, complete_graph_edges(10), np.ones(45))
    verdict = check_stress(lap, f.positions)
    assert not verdict.valid
    assert any("equilibrium" in r for r in verdict.reasons)
    assert any("rank 9" in r for r in verdict.reasons)
    # removing one positively stressed link of a valid stress (a link failure) breaks it
    edges, w = edges_from_matrix(omega)
    k = int(np.argmax(w))
    broken = omega - w[k] * np.outer(
        np.eye(10)[edges[k][0]] - np.eye(10)[edges[k][1]],
        np.eye(10)[edges[k][0]] - np.eye(10)[edges[k][1]],
    )
    assert not check_stress(broken, f.positions).valid
    assert not check_stress(bad_psd + np.eye(10), f.positions).valid


def test_follower_block_metrics():
    f, omega = _exact_stress("zhao-7")
    m = check_stress(omega, f.positions, leaders=f.leaders).metrics
    assert m.leaders_span is True
    followers = [3, 4, 5, 6]
    assert m.follower_lambda_min == pytest.approx(
        np.linalg.eigvalsh(omega[np.ix_(followers, followers)])[0]
    )
    assert m.follower_lambda_min > 0


def test_design_json_round_trip():
    f, omega = _exact_stress("xiao-6")
    edges, w = edges_from_matrix(omega)
    d = design_from_weights(f, edges, 3.0 * w, method="projector", params={"k": 1})
    assert d.metrics.lambda_max == pytest.approx(1.0)  # normalised
    back = StressDesign.from_json(d.to_json())
    assert back.edges == d.edges and np.allclose(back.weights, d.weights)
    assert back.metrics == d.metrics
    assert back.formation.leaders == f.leaders
    data = d.to_dict()
    assert data["normalisation"] == "lambda_max = 1"
    assert np.allclose(np.array(data["stress_matrix"]), d.omega)
    assert all(i < j for i, j, _ in data["edges"])


@pytest.mark.parametrize("offset", [1e5, 1e7])
def test_null_residual_is_not_diluted_by_an_offset(offset):
    """The stress of a shape 1e-3 away is no stress of P, wherever P sits."""
    import scipy.linalg

    f, omega = _exact_stress("random:8:2:seed=3")
    other = f.positions + 1e-3 * np.random.default_rng(0).standard_normal(f.positions.shape)
    q = scipy.linalg.null_space(np.vstack([other.T, np.ones(8)]))
    verdict = check_stress(q @ q.T, f.positions + offset)
    assert not verdict.valid and any("equilibrium" in r for r in verdict.reasons)
    assert check_stress(omega, f.positions + offset).valid  # the true stress stays valid there


def test_a_singular_follower_block_with_spanning_leaders_blames_the_stress():
    """The cube with its centre, led by the regular tetrahedron 0, 3, 5, 6 (they span R^3), and
    the one stress of that tetrahedron and the centre (the centre is their mean): PSD, P an
    equilibrium, but rank 1 < N−D−1 and followers 1, 2, 4, 7 unstressed. The reason named the
    leaders ("must affinely span R^D"), which do span; it now names Ω."""
    f = load_formation("cube")
    w = np.zeros(9)
    w[[0, 3, 5, 6]], w[8] = 1.0, -4.0
    omega = np.outer(w, w)
    verdict = check_stress(omega, f.positions, leaders=[0, 3, 5, 6])
    assert verdict.metrics.leaders_span and verdict.metrics.null_residual < 1e-12
    block = next(r for r in verdict.reasons if "Ω_ff" in r)
    assert "must affinely span" not in block and "Ω itself" in block
    assert any("rank 1" in r for r in verdict.reasons)
    lonely = check_stress(omega, f.positions, leaders=[0, 1, 2, 3])  # the face x = -1: a plane
    assert any("must affinely span" in r for r in lonely.reasons)
