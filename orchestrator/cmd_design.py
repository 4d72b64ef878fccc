"""``rigidswarm design``: a sparse stress matrix for a formation by P1."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rigidswarm.designer.problem import (
    AUTO_CLUSTER_N,
    DESIGN_METHODS,
    GAMMA_AUTO,
    OBJECTIVES,
    POLISH_MODES,
    SOLVER_PATHS,
    DesignParams,
)
from rigidswarm.orchestrator.restrictions import add_restriction_arguments, restrictions_from_args

if TYPE_CHECKING:
    from rigidswarm.model.stress import StressCheck, StressDesign, StressMetrics

NAME = "design"
HELP = "design a sparse stress matrix for a formation (problem P1)"
DESCRIPTION = """\
Design a sparse stress matrix Ω for FORMATION by the convex SDP P1 of Li, Leus & Rajan:
minimise ||w||_1 - alpha psi'w  s.t.  gamma I <= Psi diag(w) Psi' <= beta I,  E w = 0.
The result is pruned, polished to an exact equilibrium, checked (PSD, rank N-D-1,
Omega [P' 1] = 0) and normalised to lambda_max = 1.

With leaders, the followers converge at lambda_min(Omega_ff): --objective followers (the
default when the leaders affinely span R^D) designs for that rate instead (gamma_ff I <=
Omega_ff replaces gamma I <= Psi diag(w) Psi'); --leaders auto:K also chooses the K leaders.

FORMATION is a formation file -- JSON {"positions": [[x, y], ...], "leaders": [0, 1, 2]} (or a
list of positions), TOML with the same keys, or CSV/TXT of one agent a line "x, y[, z]" (an
optional header line; columns named x, y, z are picked) -- or a built-in:
  polygon:N[:RADIUS]  random:N:D[:seed=S]  grid:RxC  cube  prism[:K]  octahedron
  polygon-10  xiao-6  zhao-7   (the paper's reference configurations)

With --max-range/--forbid/--require/--candidates only the allowed links are candidates, and gamma
defaults to auto: gamma_max, the largest gamma any valid stress on them reaches, is solved first
(printed), and P1 runs at --gamma-fraction of it. When gamma_max is 0 no valid stress exists
there; the error gives the smallest range that admits one.
"""


DEFAULTS = DesignParams()  # every option's default is its DesignParams field's


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("formation", metavar="FORMATION",
                   help="formation file (JSON, TOML, CSV) or built-in name (see above)")
    p.add_argument("--alpha", type=float, default=None,
                   help="weight of the convergence term; default 1/||psi||_inf (printed)")
    p.add_argument("--beta", type=float, default=None,
                   help=f"bound on ||Omega||_2 (default {DEFAULTS.beta:g})")
    p.add_argument(
        "--leaders",
        default=None,
        help="comma-separated leader indices (overrides the file's leaders), 'none', or "
        "auto:K to choose K leaders that maximise lambda_min(Omega_ff)",
    )
    p.add_argument(
        "--objective", choices=OBJECTIVES, default=None,
        help="formation: the paper's P1 (lambda_{D+2}); followers: the followers' rate "
        f"lambda_min(Omega_ff) for the leaders; auto: followers when the leaders span (default "
        f"{DEFAULTS.objective})")
    p.add_argument(
        "--gamma-ff",
        type=float,
        default=None,
        help="lower bound on lambda_min(Omega_ff) for --objective followers (default 3x the "
        "value of the P1 design)",
    )
    p.add_argument(
        "--polish", choices=POLISH_MODES, default=None,
        help="after pruning: project onto exact equilibrium (project), maximise lambda_{D+2} on "
        f"the found links (rate), or nothing (none, the paper's code); default {DEFAULTS.polish}")
    p.add_argument("--prune-tol", type=float, default=None,
                   help="drop weights below this fraction of the largest |w| (default "
                   f"{DEFAULTS.prune_tol:g})")
    p.add_argument(
        "--solver-path", choices=SOLVER_PATHS, default=None,
        help="fast: column generation with a certified optimum; lmi: two small LMIs via cvxpy; "
        f"plain: explicit spectral norm (reference); default {DEFAULTS.solver_path}")
    p.add_argument(
        "--method", choices=DESIGN_METHODS, default=None,
        help="p1: one P1 over all agents; cluster: overlapping clusters, each designed by P1, "
        f"summed (large swarms); auto: cluster above N = {AUTO_CLUSTER_N} unless a P1-only "
        f"option is given (default {DEFAULTS.method})")
    p.add_argument("--out", type=Path, default=None, help="write the design as JSON here")
    p.add_argument("--plot", type=Path, default=None, help="write a PNG of graph and eigenvalues")
    add_restriction_arguments(p)


def params_from_args(args: argparse.Namespace) -> DesignParams:
    """The `DesignParams` of the command line: the options given, the defaults for the rest
    (γ auto with link restrictions, `DesignParams`)."""
    from rigidswarm.orchestrator.errors import UserError

    if args.prune_tol is not None and not args.prune_tol >= 0:  # also rejects NaN
        raise UserError(f"--prune-tol {args.prune_tol}: use a fraction >= 0, e.g. 1e-6")
    given = {k: getattr(args, k) for k in ("method", "alpha", "beta", "gamma", "objective",
                                             "gamma_ff", "polish", "prune_tol", "solver_path")}
    return DesignParams(**{k: v for k, v in given.items() if v is not None},
                        gamma_fraction=args.gamma_fraction, **restrictions_from_args(args))


def summary(design: StressDesign) -> str:
    m = design.metrics
    p = design.params
    n_candidates = design.extra.get("before_polish", {}).get("n_candidates", "?")
    lines = [
        f"formation   {design.formation.name}: N = {m.n_agents}, D = {m.dimension}"
        + (f", leaders {m.leaders}" if m.leaders else ""),
        f"alpha       {p['alpha']:.4g}"
        + (
            " (default 1/||psi||_inf)"
            if p.get("alpha_is_default")
            else f" (recommended 1/||psi||_inf = {p['alpha_recommended']:.4g})"
        ),
        f"beta/gamma  {p['beta']:g} / {p['gamma']:g}"
        + (f", gamma_ff {p['gamma_ff']:.4g}" if "gamma_ff" in p else ""),
        f"objective   {p.get('objective', 'formation')}",
    ]
    if "followers_fallback" in p:
        lines.append(f"fallback    {p['followers_fallback']}")
    if "gamma_max" in design.extra:
        frac = design.extra.get("gamma_fraction")
        r = design.extra["restriction"]
        lines.append(
            f"gamma_max   {design.extra['gamma_max']:.4g} on {r['n_allowed']} of "
            f"{r['n_complete']} links allowed"
            + (f" (range R = {r['max_range']:g})" if r["max_range"] is not None else "")
            + (f"; gamma = {frac:g} gamma_max" if frac is not None else ""))
    lines += [
        f"edges       {m.n_edges} of {n_candidates} candidates ({m.n_positive} positive, "
        f"{m.n_negative} negative), max degree {m.max_degree}",
        floor_line(m),
        f"lambda      lambda_{m.dimension + 2}/lambda_max = {m.convergence_ratio:.4g}, "
        f"lambda_min = {m.lambda_min:.1e}, rank {m.rank} (N-D-1 = {m.expected_rank})",
        f"residual    ||Omega Pbar'|| / (||Omega|| ||Pbar||) = {m.null_residual:.1e}",
    ]
    if m.follower_lambda_min is not None:
        lines.append(
            f"followers   lambda_min(Omega_ff) = {m.follower_lambda_min:.4g}, "
            f"leaders span R^D: {m.leaders_span}"
        )
    before = design.extra.get("before_polish")
    if before:
        lines.append(
            f"polish      {design.extra['polish']}: before residual {before['null_residual']:.1e},"
            f" ratio {before['convergence_ratio']:.4g} -> after {m.null_residual:.1e},"
            f" {m.convergence_ratio:.4g}"
            + _prune_note(design.extra)
        )
    lines.append(f"delay       {_margin_line(design)}")
    verdict = design.check()
    lines.append(
        f"solve       {design.solve_time_s:.2f} s, {design.solver.get('name')} "
        f"status {design.solver.get('status')}"
    )
    lines.append(f"check       {verdict.explain()}")
    return "\n".join(lines)


def floor_line(m: StressMetrics) -> str:
    """The links against the fewest any valid design can have (`model.stress.link_floor`)."""
    from rigidswarm.model.stress import link_floor

    floor = link_floor(m.n_agents, m.dimension)
    return (f"floor       {m.n_edges} links = {m.n_edges / floor:.2f}x the floor DN - D(D+1)/2 "
            f"+ 1 = {floor} ({floor / m.n_agents:.2f} per agent; generic formations)")


MARGIN_MAX_N = 2000  # the delay margin's dense eigenvalue problem stays under a few seconds


def _prune_note(extra: dict[str, Any]) -> str:
    """Why the design was pruned at another tolerance than asked for: finer, where the links
    kept carried no valid stress, or coarser, an inaccurate answer's accuracy."""
    if "prune_tol_requested" not in extra:
        return ""
    used, asked = extra["prune_tol"], extra["prune_tol_requested"]
    if used < asked:
        return f" (pruned at {used:g}: at {asked:g} the links carried no valid stress)"
    return (f" (pruned at {used:g}, the solver's accuracy: fewer links than at {asked:g}, the same"
            " rate within 1 %)")


def _margin_line(design: StressDesign) -> str:
    """The delay margin at a scenario's default gain 1, dt 0.5 and rate 50 Hz (`model.delay`)."""
    from rigidswarm.model.delay import delay_margin

    form = design.formation
    if form.n > MARGIN_MAX_N:
        return f"not computed above N = {MARGIN_MAX_N} (dense eigenvalues; model.delay)"
    try:
        margin = delay_margin(design.omega, form.dim, 1.0, 0.5, form.leaders, 50.0)
    except ValueError as exc:
        return f"no margin: {exc}"
    return margin.describe() + " at gain 1, dt 0.5, 50 Hz (scales with 1/(gain·dt))"


def cluster_summary(design: StressDesign, verdict: StressCheck) -> str:
    """The summary of a multicluster design (`designer.cluster.design_multicluster`)."""
    m = design.metrics
    clusters = design.extra["clusters"]
    sizes = [len(c["members"]) for c in clusters]
    lines = [
        f"formation   {design.formation.name}: N = {m.n_agents}, D = {m.dimension}"
        + (f", leaders {m.leaders}" if m.leaders else ""),
        f"clusters    {len(clusters)} ({max(c['level'] for c in clusters) + 1} levels), "
        f"{min(sizes)}-{max(sizes)} agents each, each designed by P1 (fast path)",
        f"edges       {m.n_edges} ({m.n_edges / m.n_agents:.2f} per agent; {m.n_positive} "
        f"positive, {m.n_negative} negative), max degree {m.max_degree}",
        floor_line(m),
        f"lambda      lambda_{m.dimension + 2}/lambda_max = {m.convergence_ratio:.2e}, "
        f"lambda_min = {m.lambda_min:.1e}, rank {m.rank} (N-D-1 = {m.expected_rank})",
        f"residual    ||Omega Pbar'|| / (||Omega|| ||Pbar||) = {m.null_residual:.1e}",
    ]
    options = design.extra.get("cluster_options", {})
    if options.get("max_range") is not None:
        lines.append(f"range       R = {options['max_range']:g}: longest link "
                     f"{max(design.extra['link_lengths']):.4g}, clusters grown as range balls")
    if options.get("gamma") == GAMMA_AUTO:
        lines.append(f"gamma       auto: {options['gamma_fraction']:g} gamma_max of each cluster")
    if m.follower_lambda_min is not None:
        lines.append(f"followers   lambda_min(Omega_ff) = {m.follower_lambda_min:.2e}, "
                     f"leaders span R^D: {m.leaders_span}")
    lines.append(f"solve       {design.solve_time_s:.2f} s")
    lines.append(f"check       {verdict.explain()}")
    return "\n".join(lines)


def progress_printer(after_s: float = 2.0) -> Callable[[str], None]:
    """A progress callback that prints to stderr once the solve has run for ``after_s``."""
    start = time.perf_counter()

    def show(line: str) -> None:
        if time.perf_counter() - start >= after_s:
            print(line, file=sys.stderr, flush=True)

    return show


def run(args: argparse.Namespace) -> int:
    from rigidswarm.designer.p1 import designer_threads

    with designer_threads():  # also the checks and metrics (dense N x N eigenvalues)
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from rigidswarm.designer.api import design
    from rigidswarm.model.formations import load_formation, parse_auto_leaders, parse_leaders
    from rigidswarm.orchestrator.errors import UserError, check_output_path

    params = params_from_args(args)
    for flag, path in (("--out", args.out), ("--plot", args.plot)):
        if path is not None:
            check_output_path(path, flag, figure=flag == "--plot")
    auto_k = parse_auto_leaders(args.leaders)
    formation = load_formation(args.formation, None if auto_k else parse_leaders(args.leaders))
    if not auto_k and formation.leaders_problem():
        raise UserError(f"{formation.leaders_problem()}, --leaders auto:{formation.dim + 1} or "
                        "--leaders none")
    method = params.method_for(formation.n)
    if params.method == "auto":
        print(f"method      {method} (auto: cluster above N = {AUTO_CLUSTER_N} unless a P1-only "
              "option is given; --method forces p1 or cluster)")
    if method == "cluster":
        made = design(formation, params, method="cluster", progress=progress_printer())
        if auto_k:
            made = _cluster_auto_leaders(made, formation, auto_k)
        verdict = made.check()
        print(cluster_summary(made, verdict))
    else:
        params = replace(params, method="p1")
        if auto_k:
            made = _design_auto_leaders(formation, auto_k, params)
        else:
            made = design(formation, params, progress=progress_printer())
        print(summary(made))
        verdict = made.check()
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(made.to_json())
        print(f"wrote       {args.out}")
    if args.plot:
        from rigidswarm.designer.plot import plot_design

        print(f"wrote       {plot_design(made, args.plot)}")
    return 0 if verdict.valid else 1


def _cluster_auto_leaders(design, formation, k: int):
    """``--leaders auto:K --method cluster``: the clusters are designed without leaders (each
    cluster's P1 does not see them), so the leaders are chosen for the summed Ω, on a few random
    starts (N is large here)."""
    from rigidswarm.designer.leaders import CLUSTER_SAMPLES, select_for_design
    from rigidswarm.model.stress import follower_lambda_min

    design, choice = select_for_design(design, k, samples=CLUSTER_SAMPLES)
    print(f"leaders     auto:{k} -> {list(choice.leaders)} on the summed cluster stress: "
          f"lambda_min(Omega_ff) = {choice.rate:.4g} ({choice.evaluations} evaluations)")
    if formation.leaders_span():
        file_rate = follower_lambda_min(design.working_omega(), formation.leaders)
        print(f"            file's leaders {list(formation.leaders)}: {file_rate:.4g} "
              f"({choice.rate / file_rate:.1f}x faster with the chosen ones)")
    return design


def _design_auto_leaders(formation, k: int, params: DesignParams):
    """``--leaders auto:K``: choose the leaders jointly with the design, print the choice and
    its rate against the formation file's leaders (designed with the same objective)."""
    from rigidswarm.designer.api import design
    from rigidswarm.designer.leaders import choose_leaders
    from rigidswarm.model.stress import follower_lambda_min

    objective = "followers" if params.objective == "auto" else params.objective
    kwargs = {f.name: getattr(params, f.name) for f in fields(params)
              if f.name not in ("method", "objective")}
    made, choice = choose_leaders(formation, k, objective, progress=progress_printer(), **kwargs)
    rate = made.metrics.follower_lambda_min
    print(f"leaders     auto:{k} -> {list(choice.leaders)}: lambda_min(Omega_ff) = {rate:.4g} "
          f"({choice.evaluations} evaluations)")
    if formation.leaders_span():
        # P1's Ω does not depend on the leaders: the file's leaders are scored on the same one
        theirs = made if objective == "formation" else \
            design(formation, replace(params, objective=objective), progress=progress_printer())
        file_rate = follower_lambda_min(theirs.omega, formation.leaders)
        print(f"            file's leaders {list(formation.leaders)}: {file_rate:.4g} with "
              f"{theirs.n_edges} links ({rate / file_rate:.1f}x faster with the chosen ones)")
    elif formation.leaders:
        print(f"            file's leaders {list(formation.leaders)} do not span R^{formation.dim}")
    return made
