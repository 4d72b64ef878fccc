"""Reference cases with their known answers (from the paper and its sources) and the reusable
checks every design must pass, in the spirit of cvxpy's own test cases."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rigidswarm.model.stress import StressDesign

PSD_TOL = 1e-9
NULL_TOL = 1e-9


@dataclass(frozen=True)
class ReferenceCase:
    formation: str
    alpha: float | None  # None: the recommended 1/||psi||_inf
    max_edges: int | None = None  # known answer: at most this many edges
    min_convergence_ratio: float | None = None  # known answer: λ_{D+2}/λ_max above this
    complete: bool = False  # known answer: the complete graph with all nonzero λ equal


# Paper, Fig. 2: polygon-10 (45 candidates); P1 at α = 0.5 is the sparsest of the compared
# methods (Lin et al. on the wheel structure: 18 edges, Yang et al.: 24). 15 is the minimum
# for any valid stress on the 10-gon (every vertex needs 3 neighbours; the Xiao B&B proves it).
# xiao-6: 2N−2 = 10 is the generic lower bound, reached at α = 0.8 (the paper's code) with λ4
# above Xiao et al.'s published 0.385. zhao-7: Zhao's hand-made graph has 12 edges.
REFERENCE_CASES = (
    ReferenceCase("polygon-10", 0.5, max_edges=15),
    ReferenceCase("polygon-10", None),
    ReferenceCase("polygon-10", 1.5),
    ReferenceCase("polygon-10", 5.0, complete=True),
    ReferenceCase("xiao-6", 0.8, max_edges=10, min_convergence_ratio=0.385),
    ReferenceCase("zhao-7", None, max_edges=12),
)


def assert_valid_afc_stress(design: StressDesign) -> None:
    """Ω ⪰ 0, rank N−D−1, ΩP̄ᵀ = 0 to round-off, λ_max = 1, symmetric, weights match Ω."""
    m = design.metrics
    omega = design.omega
    assert np.allclose(omega, omega.T)
    assert m.lambda_min >= -PSD_TOL, f"not PSD: λ_min = {m.lambda_min}"
    assert m.rank == m.n_agents - m.dimension - 1, f"rank {m.rank}"
    assert m.null_residual <= NULL_TOL, f"null residual {m.null_residual}"
    assert abs(m.lambda_max - 1.0) < 1e-9, "not normalised to λ_max = 1"
    assert np.allclose(omega.sum(axis=1), 0.0, atol=1e-12)
    assert m.lambda_d2 > 1e-6
    verdict = design.check()
    assert verdict.valid, verdict.explain()
