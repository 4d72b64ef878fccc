"""Q. Yang et al., "Constructing universally rigid tensegrity frameworks with application in
multiagent formation control", IEEE Trans. Automatic Control, 2018 (doi 10.1109/TAC.2018.2829687;
the paper's [yang2018constructing]).

Yang et al. build the stress as Ω = D Dᵀ with P̄ D = 0: then Ω ⪰ 0 and Ω P̄ᵀ = 0 by
construction, and rank Ω = rank D. D ∈ ℝ^{N×(N−D−1)} has a banded (echelon) sparsity pattern:
column j is supported on the D+2 consecutive agents j, …, j+D+1 (in the agents' index order),
so it must be the affine dependency of those D+2 points (one-dimensional when no D+1 of them
lie on a hyperplane). We take each column as that dependency, scaled to unit norm with a
positive first entry. Links appear only between agents sharing a column, i.e. |i − j| ≤ D+1:
at most (N−D−1)(D+2)(D+1)/2 minus overlaps. rank Ω = N − D − 1 needs the columns to be
independent; it fails when a window's first agent has a zero coefficient (D+1 of the window on
a hyperplane, e.g. collinear agents of a grid, coplanar faces of a cube). Such a result is
returned as it is and `check` reports it invalid; it is not repaired.

The paper's reference code solves all columns at once and keeps a single singular vector of
the block system, which mixes the columns with arbitrary scales (and can zero some: the slow,
near-rank-deficient Yang result of the paper's Fig. 3); the column-wise construction here is
the method as published.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg

from rigidswarm.model.formations import Formation, augmented_configuration, normalised_configuration
from rigidswarm.model.stress import StressDesign, design_from_weights, edges_from_matrix


def banded_factor(positions: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """D of the module doc and the windows whose dependency space is not one-dimensional."""
    pos = np.asarray(positions, dtype=float)
    n, dim = pos.shape
    pbar = augmented_configuration(normalised_configuration(pos))  # same null spaces, no offset
    factor = np.zeros((n, n - dim - 1))
    degenerate = []
    for j in range(n - dim - 1):
        rows = list(range(j, j + dim + 2))
        ns = scipy.linalg.null_space(pbar[:, rows])
        if ns.shape[1] != 1:
            degenerate.append(j)
        v = ns[:, 0]
        lead = v[np.flatnonzero(np.abs(v) > 1e-12 * np.abs(v).max())[0]]
        factor[rows, j] = v * np.sign(lead) / np.linalg.norm(v)
    return factor, degenerate


def yang_design(formation: Formation) -> StressDesign:
    """Yang et al.: Ω = D Dᵀ with the banded null-space factor D (module doc)."""
    t0 = time.perf_counter()
    factor, degenerate = banded_factor(formation.positions)
    omega = factor @ factor.T
    edges, weights = edges_from_matrix(omega, rel_tol=1e-12)
    return design_from_weights(
        formation, edges, weights, method="yang2018",
        params={"band": formation.dim + 2},
        solve_time_s=time.perf_counter() - t0,
        solver={"name": "numpy null spaces (no solver)"},
        extra={"degenerate_windows": degenerate,
               "factor_rank": int(np.linalg.matrix_rank(factor))},
    )
