"""A new user's sweep of the designer (docs/designer.md, "Sweep"): formations outside examples/,
hyper-parameters at their edges, coordinates at odd scales; every design is checked with
`check_stress` (PSD, rank N − D − 1, Ω P̄ᵀ = 0 relative to scale, links used)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rigidswarm import design
from rigidswarm.designer.p1 import design_sparse_stress
from rigidswarm.designer.problem import DesignError
from rigidswarm.model.formations import FormationError
from rigidswarm.model.stress import check_stress

# the paper beside the repository, as the project brief has it (../shared/paper)
PAPER = Path(__file__).resolve().parents[2] / "shared" / "paper" / "sparse-urf-stress-design.tex"


def polygon(n: int, radius: float = 1.0) -> np.ndarray:
    t = 2 * np.pi * np.arange(n) / n
    return radius * np.c_[np.cos(t), np.sin(t)]


def checked(d, positions: np.ndarray):
    """The design's verdict from its own Ω, the formation and its links, asserted valid."""
    verdict = check_stress(np.asarray(d.omega), positions, [tuple(e) for e in d.edges])
    assert verdict.valid, verdict.explain()
    n, dim = positions.shape
    assert verdict.metrics.rank == n - dim - 1
    assert verdict.metrics.null_residual < 1e-9
    return verdict


@pytest.mark.parametrize("path", ["fast", "lmi"])
def test_p1_does_not_depend_on_the_scale_of_beta(path: str) -> None:
    # P1 is homogeneous: ω*(β, γ) = β ω*(1, γ/β). With the solvers' absolute tolerances a small
    # β returned the complete graph of polygon:8 (28 links, "optimal") instead of 12.
    pos = polygon(8)
    ref = design(pos, solver_path=path)
    for beta in (1e-6, 1e4):
        d = design(pos, beta=beta, gamma=beta / 10, solver_path=path)
        checked(d, pos)
        assert d.edges == ref.edges, f"beta = {beta:g}: {d.n_edges} links, {ref.n_edges} at 1"
        assert d.metrics.convergence_ratio == pytest.approx(ref.metrics.convergence_ratio, abs=1e-6)
        assert d.params["beta"] == beta and d.params["gamma"] == pytest.approx(beta / 10)


def test_infeasible_p1_names_the_callers_gamma_and_beta() -> None:
    # the ring with its second neighbours reaches γ_max ≈ 0.0955 β on the 10-gon
    ring = [(i, (i + k) % 10) for k in (1, 2) for i in range(10)]
    with pytest.raises(DesignError, match=r"gamma = 5e-07, beta = 1e-06.*at most gamma = 9\.5"
                                          r"\de-08"):
        design_sparse_stress(polygon(10), beta=1e-6, gamma=5e-7, candidates=ring)


def grid(k: int) -> np.ndarray:
    return np.array([[i, j] for i in range(k) for j in range(k)], dtype=float)


@pytest.mark.parametrize("name,positions", [
    ("polygon:5", polygon(5)), ("polygon:13", polygon(13)), ("grid 4x4", grid(4)),
    ("two circles", np.r_[polygon(6), polygon(7, 2.0)]),
    ("N = D + 2 in 3-D", np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1.2, .9]])),
])
def test_non_generic_formations_get_valid_designs(name: str, positions: np.ndarray) -> None:
    checked(design(positions), positions)


def test_design_is_the_same_at_every_unit_and_offset() -> None:
    base = np.random.default_rng(3).normal(size=(10, 2))
    ref = design(base)
    for pos in (base * 1e-6, base * 1e6, base * 1e6 + 1e9):
        d = design(pos)
        checked(d, pos)
        assert d.edges == ref.edges
        assert np.allclose(d.omega, ref.omega, atol=1e-7)


def test_near_coincident_agents_are_reported_with_their_distance() -> None:
    pos = polygon(8)
    near = pos.copy()
    near[3] = near[2] + [1e-10, 0.0]
    with pytest.raises(FormationError, match=r"agents 2 and 3 are 1e-10 apart"):
        design(near)
    same = pos.copy()
    same[3] = same[2]
    with pytest.raises(FormationError, match="agents 2 and 3 are at the same point"):
        design(same)


def test_cli_rejects_near_coincident_agents_in_one_line(tmp_path: Path) -> None:
    f = tmp_path / "near.json"
    f.write_text('{"positions": [[0, 0], [1, 0], [1, 1e-9], [0, 1], [2, 2]]}')
    run = subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", "design", str(f)],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert run.returncode == 2
    assert run.stderr.strip().count("\n") == 0 and "agents 1 and 2 are 1e-09 apart" in run.stderr
    assert list(tmp_path.iterdir()) == [f]


def equation_numbers(tex: str) -> dict[str, str]:
    """The number LaTeX gives each labelled equation: one per equation environment and per
    align line without \\notag, letters inside subequations."""
    numbers, n = {}, 0
    body = tex.split(r"\begin{document}")[-1]
    for block in re.finditer(r"\\begin\{(subequations|equation|align)\}(.*?)\\end\{\1\}", body,
                             re.S):
        kind, text = block.groups()
        if kind == "subequations":
            n += 1
            for k, line in enumerate(re.split(r"\\\\", text.split(r"\begin{align}")[1])):
                for label in re.findall(r"\\label\{([^}]*)\}", line):
                    numbers[label] = f"{n}{'abcdefgh'[k]}"
            numbers.update({lab: str(n) for lab in re.findall(r"\\label\{([^}]*)\}",
                                                              text.split(r"\begin{align}")[0])})
            continue
        for line in re.split(r"\\\\", text) if kind == "align" else [text]:
            if r"\notag" in line or r"\nonumber" in line:
                continue
            n += 1
            numbers.update({lab: str(n) for lab in re.findall(r"\\label\{([^}]*)\}", line)})
    return numbers


@pytest.mark.skipif(not PAPER.exists(), reason="the paper's .tex is not on this machine")
def test_docstrings_cite_the_papers_equation_numbers() -> None:
    eq = equation_numbers(PAPER.read_text())
    from rigidswarm.designer import p1, problem, reweighted

    for mod in (p1, problem):
        doc = mod.__doc__
        assert f"eq. {eq['equ: main formulation']})" in doc.splitlines()[0], mod.__name__
        assert f"({eq['equ: PSD main']})" in doc and f"({eq['equ: 2norm main']})" in doc
        assert f"eq. ({eq['equ: Zhao2018E']})" in doc and f"(eq. {eq['equ: trace linear']})" in doc
    assert f"eq. {eq['equ: range alpha']}" in problem.recommended_alpha.__doc__
    assert f"eq. {eq['equ: primitive formulation']})" in reweighted.__doc__


def test_a_tiny_gamma_over_beta_gives_the_design_of_a_moderate_one() -> None:
    # Where β is inactive, P1's optimum at γ is γ/γ₀ times that at γ₀ (P1 is homogeneous). At
    # γ/β = 1e-9 the solvers' absolute tolerances returned the complete graph (45 links of
    # random:10, "optimal"); β is now capped at 100 γ first (inactive there: the same optimum).
    pos = np.random.default_rng(3).normal(size=(10, 2))
    ref = design(pos, gamma=0.1)
    for gamma in (1e-9, 1e-4):
        d = design(pos, gamma=gamma)
        checked(d, pos)
        assert d.edges == ref.edges, f"gamma = {gamma:g}: {d.n_edges} links, {ref.n_edges} at 0.1"
        assert d.metrics.convergence_ratio == pytest.approx(ref.metrics.convergence_ratio, abs=1e-6)
    # with α far above the sparse range β is active: the cap is dropped, all links, ratio 1
    dense = design(pos, gamma=1e-6, alpha=5.0)
    checked(dense, pos)
    assert dense.n_edges == 45 and dense.metrics.convergence_ratio == pytest.approx(1.0, abs=1e-6)
    assert "beta_capped_at_gammas" not in dense.solver


def test_a_heal_at_a_tiny_beta_adds_the_links_of_beta_1() -> None:
    # The heal's costed P1 is solved at β = 1 too (only its support and order are used): at
    # β = 1e-9 the absolute tolerances picked other links for polygon:10 (same count).
    from rigidswarm.designer.healing import heal_design
    from rigidswarm.designer.problem import DesignParams
    from rigidswarm.model.formations import load_formation

    f = load_formation("polygon:10")
    d = design_sparse_stress(f)
    cut = set(d.edges[:2])
    ref = heal_design(f, range(f.n), cut, d.edges, DesignParams(beta=1.0, gamma=0.1))
    tiny = heal_design(f, range(f.n), cut, d.edges, DesignParams(beta=1e-9, gamma=1e-10))
    assert tiny.check().valid and ref.check().valid
    assert tiny.extra["added"] == ref.extra["added"]
