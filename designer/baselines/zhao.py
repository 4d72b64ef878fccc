"""Zhao, "Affine formation maneuver control of multiagent systems", IEEE Trans. Automatic
Control 63(12), 2018 (Section IV-B, the stress design of the 7-agent example).

On a given graph G, every equilibrium stress is ω = N_E z with N_E a basis of ker E_G (eq. (7)
of the paper restricted to G: Ω P̄ᵀ = 0). Zhao then finds z by an LMI that makes Ω positive
semidefinite of rank N − D − 1, i.e. Qᵀ Ω Q ≻ 0. Scaling makes ≻ 0 equivalent to ⪰ I; among the
solutions we take the one of least trace (a definite, reproducible point of the LMI's feasible
set; Zhao's MATLAB feasibility call returns an arbitrary one):

    minimise tr(Qᵀ Ω Q) = ψᵀ ω   s.t.   Qᵀ Ω(ω) Q ⪰ I,   ω = N_E z.

The result is normalised to λ_max = 1 like every design. Zhao's own graph for zhao-7 (12 links)
is the structure ``zhao-7``; other formations use `designer.baselines.structures`.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg

from rigidswarm.designer.baselines.lin import graph_edges
from rigidswarm.designer.p1 import project_to_equilibrium, solve_cvxpy
from rigidswarm.designer.problem import DesignError, p1_data
from rigidswarm.model.formations import Formation
from rigidswarm.model.stress import StressDesign, design_from_weights
from rigidswarm.wire.edges import Edge


def zhao_design(
    formation: Formation,
    edges: list[Edge] | tuple[Edge, ...] | None = None,
    structure: str | None = None,
) -> StressDesign:
    """Zhao (2018): null space of E on the graph plus the LMI Qᵀ Ω Q ⪰ I (module doc)."""
    import cvxpy as cp

    t0 = time.perf_counter()
    graph, source = graph_edges(formation, edges, structure)
    data = p1_data(formation.positions, graph)
    basis = scipy.linalg.null_space(data.e, rcond=1e-10)
    if basis.shape[1] == 0:
        raise DesignError(
            f"Zhao: the graph ({source}, {len(graph)} links) has no equilibrium stress for this "
            "configuration (ker E is trivial); add links"
        )
    z = cp.Variable(basis.shape[1])
    w = basis @ z
    k = data.q.shape[1]
    gram = data.psi_matrix @ cp.diag(w) @ data.psi_matrix.T
    prob = cp.Problem(cp.Minimize(data.psi @ w), [gram >> np.eye(k)])
    solve_cvxpy(prob, "CLARABEL")  # a solver failure is a DesignError, not a traceback
    if z.value is None or prob.status not in ("optimal", "optimal_inaccurate"):
        raise DesignError(
            f"Zhao: the LMI Q'ΩQ >= I has no solution on the graph ({source}, {len(graph)} links; "
            f"solver status {prob.status}): the graph is not universally rigid here; add links"
        )
    weights = project_to_equilibrium(data.e, basis @ np.asarray(z.value))
    return design_from_weights(
        formation, data.edges, weights, method="zhao2018",
        params={"graph": source, "null_space_dim": int(basis.shape[1])},
        solve_time_s=time.perf_counter() - t0,
        solver={"name": "CLARABEL via cvxpy", "status": prob.status,
                "problem": "min tr(Q'ΩQ) s.t. Q'ΩQ >= I, w in ker E_G"},
        extra={"graph_edges": [list(e) for e in graph]},
    )
