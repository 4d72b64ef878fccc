"""The designer's public entry points: `design` (any method, any formation spec) and
`load_design` (a design JSON, or a fresh P1 design of a formation)."""

from __future__ import annotations

import difflib
import inspect
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from numpy.typing import ArrayLike

from rigidswarm.designer.problem import GAMMA_AUTO, DesignError
from rigidswarm.model.formations import Formation, as_formation
from rigidswarm.model.stress import StressDesign, dense_size_problem

RESTRICTION_KEYS = ("max_range", "forbidden", "required", "candidates", "gamma_fraction")


def design(formation: Formation | str | Path | ArrayLike, *, method: str = "p1",
           leaders: Sequence[int] | None = None, **params: Any) -> StressDesign:
    """Design a stress matrix for ``formation`` with ``method``.

    Parameters
    ----------
    formation : Formation, str, Path or (N, D) array-like
        A `Formation`, a formation file (JSON, TOML, CSV), a reference name (``"xiao-6"``), a built-in
        (``"polygon:8"``, ``"random:20:2:seed=1"``; see `load_formation`) or the positions P
        themselves (a numpy array of any real dtype, a list or tuple of rows).
    method : str
        ``"p1"`` (the paper's sparse SDP, eq. 9; default), ``"cluster"`` (overlapping
        clusters, each designed by P1, summed: large swarms; it takes ``max_range`` and
        ``gamma="auto"`` too, see `rigidswarm.designer.cluster.design_multicluster`) or a
        baseline of `rigidswarm.designer.compare` (``"lin"``, ``"zhao"``, ``"yang"``,
        ``"xiao"``, ``"reweighted"``, …).
    leaders : sequence of int, optional
        Leader indices, overriding the formation's own.
    **params
        Keyword arguments of the method, e.g. ``alpha``, ``beta``, ``gamma``, ``polish``,
        ``candidates`` for P1 (`rigidswarm.designer.p1.design_sparse_stress`). Restrictions
        ``max_range``, ``forbidden``, ``required`` (and ``candidates``), ``gamma="auto"`` or
        ``gamma_fraction`` design on the allowed links with γ chosen from γ_max
        (`rigidswarm.designer.candidates.design_restricted`, docs/radio-range.md).

    Returns
    -------
    StressDesign
        Weights, edges, Ω (normalised to λ_max = 1), metrics, solve time and solver status.

    Examples
    --------
    >>> from rigidswarm import design
    >>> d = design("polygon-10", alpha=0.5)
    >>> d.n_edges, d.metrics.rank, d.metrics.null_residual < 1e-9
    (15, 7, True)
    >>> r = design("polygon-10", max_range=2.4)   # links of length <= 2.4 only, gamma auto
    >>> r.n_edges, round(r.extra["gamma_max"], 4), r.params["gamma"] < r.extra["gamma_max"]
    (20, 0.0955, True)
    """
    form = as_formation(formation, leaders)
    if (why := dense_size_problem(form.n)) is not None:  # before any solve, not after it
        raise DesignError(why)
    if method == "p1":
        from rigidswarm.designer.candidates import design_restricted
        from rigidswarm.designer.p1 import design_sparse_stress

        _check_keywords(method, params, design_sparse_stress, design_restricted)
        if params.get("gamma") == GAMMA_AUTO or any(k in params for k in RESTRICTION_KEYS):
            return design_restricted(form, **params)
        return design_sparse_stress(form, **params)
    if method == "cluster":
        from rigidswarm.designer.cluster import design_multicluster

        _check_keywords(method, params, design_multicluster)
        return design_multicluster(form, **params)
    from rigidswarm.designer.compare import parse_method, run_method

    if params:
        raise DesignError(f"method {method!r} takes no keyword parameters here; use "
                          "rigidswarm.designer.compare.run_method for its options")
    return run_method(form, parse_method(method))


def _check_keywords(method: str, params: dict[str, Any], *functions: Callable[..., Any]) -> None:
    """A DesignError naming a keyword none of ``functions`` takes (a typo such as ``gama``
    was Python's TypeError about an inner function), with the closest one they do take."""
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    known = {p.name for f in functions for p in inspect.signature(f).parameters.values()
             if p.kind in kinds} - {"formation"}
    for key in params:
        if key not in known:
            near = difflib.get_close_matches(key, sorted(known), n=1)
            raise DesignError(f"design(method={method!r}) has no parameter {key!r}"
                              + (f"; did you mean {near[0]!r}?" if near else "")
                              + f" It takes {', '.join(sorted(known))}")


def load_design(spec: str | Path, leaders: Sequence[int] | None = None,
                alpha: float | None = None) -> StressDesign:
    """A design JSON written by ``rigidswarm design --out`` (one with ``"edges"``), or else a
    P1 design of the formation ``spec`` names; ``leaders`` overrides the formation's.

    Examples
    --------
    >>> load_design("xiao-6", alpha=0.8).n_edges
    10
    """
    path = Path(spec)
    if path.suffix == ".json" and path.is_file():
        data = _read_json(path)
        if isinstance(data, dict) and "edges" in data:
            return design_from_file_data(data, path, leaders)
    return design(spec, leaders=leaders, alpha=alpha)


def read_design(path: str | Path, leaders: Sequence[int] | None = None) -> StressDesign:
    """The design JSON at ``path`` (as ``rigidswarm design --out`` writes it), or a DesignError
    that names the problem; ``leaders`` overrides the file's."""
    return design_from_file_data(_read_json(Path(path)), path, leaders)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DesignError(f"{path}: not readable JSON ({exc}); give a design or formation "
                          "JSON") from None


def design_from_file_data(data: Any, where: str | Path, leaders: Sequence[int] | None = None
                          ) -> StressDesign:
    """`StressDesign.from_dict` for a file's contents: a hand-edited one gets a DesignError that
    names ``where`` and what is wrong instead of a traceback."""
    try:
        design = StressDesign.from_dict(data)
    except (ValueError, TypeError) as exc:  # FormationError included
        raise DesignError(f"{where}: not a design as rigidswarm design --out writes it: "
                          f"{exc}") from None
    if leaders is not None:
        form = design.formation.with_leaders(tuple(leaders))
        design = StressDesign.from_dict({**data, "formation": form.to_dict()})
    return design
