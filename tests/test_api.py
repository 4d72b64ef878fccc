"""The public API: what `rigidswarm` exports, and every docstring example in it runs."""

from __future__ import annotations

import doctest
import importlib
import inspect
import os
from pathlib import Path

import pytest

import rigidswarm

ROOT = Path(__file__).resolve().parents[1]
# Modules whose examples run here: those behind `rigidswarm.__all__`, plus the shared words.
MODULES = sorted({*rigidswarm._EXPORTS.values(), "rigidswarm", "rigidswarm.model.control",
                  "rigidswarm.model.maneuver", "rigidswarm.wire.edges"})


def test_every_exported_name_resolves_and_is_documented() -> None:
    for name in rigidswarm.__all__:
        obj = getattr(rigidswarm, name)
        if inspect.isfunction(obj) or (inspect.isclass(obj) and not issubclass(obj, Exception)):
            doc = obj.__doc__ or ""  # a class's own (getdoc would fall back to a dataclass's
            assert ">>>" in doc, f"rigidswarm.{name} has no example in its docstring"  # signature)
            assert "Examples" in doc or "\n>>>" in inspect.cleandoc(doc), name


# The paper's equations (sparse-urf-stress-design.tex) each exported piece of math implements.
EQUATIONS = {"stress_matrix": "eq. 3", "check_stress": "eq. 4", "design_sparse_stress": "eq. 9",
             "design": "eq. 9", "control_input": "eq. 5", "simulate": "eq. 5",
             "DesignParams": "eq. 11"}


@pytest.mark.parametrize("name", sorted(EQUATIONS))
def test_help_states_the_math_with_the_paper_equation(name: str) -> None:
    doc = getattr(rigidswarm, name).__doc__
    assert EQUATIONS[name] in doc, f"help(rigidswarm.{name}) does not cite the paper's {EQUATIONS[name]}"


def test_a_name_not_exported_is_an_attribute_error() -> None:
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = rigidswarm.nope  # type: ignore[attr-defined]


@pytest.mark.parametrize("module", MODULES)
def test_docstring_examples_run(module: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)  # examples name files such as examples/demo.toml
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", os.environ.get("OPENBLAS_NUM_THREADS", "1"))
    mod = importlib.import_module(module)
    result = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{result.failed} failing example(s) in {module}"
    assert result.attempted > 0, f"{module} has no docstring example"
