"""Lin et al., "Necessary and sufficient graphical conditions for affine formation control",
IEEE Trans. Automatic Control 61(10), 2016.

Lin et al. design the stress on a **given** graph G: a stress ω supported on the edges of G with
Ω P̄ᵀ = 0 and Ω ⪰ 0 of rank N − D − 1 (their Theorem on universal rigidity / affine
localizability). We solve it for the fastest such stress on G (normalised to λ_max = 1):

    maximise t   s.t.   t I ⪯ Qᵀ Ω Q ⪯ β I,   Ω = B_G diag(ω) B_Gᵀ,   E_G ω = 0,

(λ_{D+2}/λ_max ≥ t/β), by `designer.p1.maximise_rate_on_support` on the P1 data restricted to
G. The paper's own comparison code (github.com/asil-lab/zli-sparse-urf, state-of-arts/lin2016.m)
takes any feasible point of Qᵀ Ω Q ⪰ 10⁻³ I, Ω P̄ᵀ = 0 on G instead, so our Lin rows give the
best rate Lin's graph allows: a comparison that favours Lin, not P1.

Lin's method is not generative: the graph comes from a sparse universally rigid construction
(`designer.baselines.structures`: the polygon wheel, the Connelly structure of xiao-6, or a
Henneberg-style construction for point sets in general position). If G carries no such stress
the method fails with a DesignError saying so.
"""

from __future__ import annotations

import time

from rigidswarm.designer.baselines.structures import default_structure, structure_edges
from rigidswarm.designer.p1 import maximise_rate_on_support, project_to_equilibrium
from rigidswarm.designer.problem import DEFAULT_BETA, DesignError, p1_data
from rigidswarm.model.formations import Formation
from rigidswarm.model.stress import StressDesign, design_from_weights
from rigidswarm.wire.edges import Edge


def graph_edges(formation: Formation, edges: list[Edge] | tuple[Edge, ...] | None,
                structure: str | None) -> tuple[tuple[Edge, ...], str]:
    """The user's graph if given, else the named (or default) structure; validated."""
    if edges is not None:
        n = formation.n
        out = sorted({(min(int(i), int(j)), max(int(i), int(j))) for i, j in edges})
        bad = [e for e in out if e[0] == e[1] or not (0 <= e[0] < n and 0 <= e[1] < n)]
        if bad:
            raise DesignError(f"graph edge {bad[0]} is not a link between two of the {n} agents")
        return tuple(out), "user graph"
    name = structure or default_structure(formation)
    return structure_edges(formation, name), name


def lin_design(
    formation: Formation,
    edges: list[Edge] | tuple[Edge, ...] | None = None,
    structure: str | None = None,
    beta: float = DEFAULT_BETA,
) -> StressDesign:
    """Lin et al. (2016): the fastest valid stress on a given graph (module doc)."""
    t0 = time.perf_counter()
    graph, source = graph_edges(formation, edges, structure)
    data = p1_data(formation.positions, graph)
    w = maximise_rate_on_support(data, beta)
    if w is None:
        raise DesignError(
            f"Lin et al.: the graph ({source}, {len(graph)} links) carries no PSD stress of rank "
            f"N-D-1 = {formation.n - formation.dim - 1} for this configuration (it is not "
            "universally rigid); add links or use another structure"
        )
    w = project_to_equilibrium(data.e, w)
    return design_from_weights(
        formation, data.edges, w, method="lin2016",
        params={"graph": source, "beta": beta},
        solve_time_s=time.perf_counter() - t0,
        solver={"name": "CLARABEL via cvxpy", "problem": "max lambda_{D+2} on the graph"},
        extra={"graph_edges": [list(e) for e in graph]},
    )
