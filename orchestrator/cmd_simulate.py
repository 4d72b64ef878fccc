"""``rigidswarm simulate``: the reference simulator on a formation or a stored design."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rigidswarm.model.bodies import BodyError, BodySpec, arguments, make_body
from rigidswarm.model.bodies.arguments import add_body_arguments
from rigidswarm.model.formations import parse_auto_leaders, parse_leaders
from rigidswarm.model.maneuver import MANEUVER_PRESETS
from rigidswarm.orchestrator.errors import UserError, check_output_path

NAME = "simulate"
HELP = "simulate the AFC closed loop (reference simulator) and print the tracking error"
DESCRIPTION = f"""\
Run the reference simulator of the swarm z' = -g (Omega x I) z: the forward-Euler scheme the
agent processes run (leaders on the maneuver target A(t) p* + b(t) at every step, followers
u_i = -g sum_j w_ij (z_i - z_j)), next to the exact continuous-time solution. Prints the
tracking error delta(t) (leaders: ||z - A p* - b||_F; leaderless: distance to the nearest affine
image of P), the theoretical and fitted convergence rates, and with a moving maneuver the
bound on the tracking lag; for point agents, the delay margin in ticks (model.delay).

FORMATION is a built-in or a formation file (JSON, TOML or CSV; designed here as `rigidswarm
design` does with its defaults, see its --help) or a design JSON written by `rigidswarm design
--out`.
--maneuver: one of {", ".join(MANEUVER_PRESETS)} (about the formation's centroid; 'tour' is translate,
then rotate, then shrink) or a JSON file {{"via_points": [{{"t": .., "A": [[..]], "b": [..]}}]}}
with absolute times (the simulation starts at t = 0).

--body: the agents' bodies, in metres and seconds: single (z' = u, the default), double
(position and velocity, a = -sum_j w_ij [g (p_i - p_j) + damping (v_i - v_j)]), unicycle
(2-D, driven through a look-ahead point) or quadrotor (a Crazyflie 2.x flying the AFC velocity).
Limits: --max-speed (m/s), --max-accel (m/s^2), --max-turn-rate (rad/s, unicycles); 'none'
removes one (the defaults are the vehicle's: TurtleBot3 Burger, Crazyflie). Other parameters:
--body-param NAME=VALUE (damping, lookahead, mass, inertia=JXX,JYY,JZZ, arm_length, ...).
"""


@dataclass(frozen=True)
class SimulateConfig:
    spec: str
    alpha: float | None
    leaders: tuple[int, ...] | None  # None: the formation's own
    steps: int
    dt: float
    gain: float
    maneuver: str | None
    maneuver_start: float | None
    maneuver_duration: float | None
    noise: float
    seed: int
    rows: int
    plot: Path | None
    out: Path | None
    body: BodySpec | None = None  # None: today's single integrator without limits
    random_headings: bool = False
    cut: int = 0  # links cut mid-run and healed (orchestrator.flight)
    cut_at: float | None = None
    record: Path | None = None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("formation", metavar="FORMATION", help="built-in, formation file or design JSON")
    p.add_argument("--alpha", type=float, default=None,
                   help="P1's alpha when designing here (default 1/||psi||_inf)")
    p.add_argument("--leaders", default=None,
                   help="comma-separated leader indices (default: the formation's; 'none' for a "
                   "leaderless run)")
    p.add_argument("--steps", type=int, default=2000, help="Euler steps (default 2000)")
    p.add_argument("--dt", type=float, default=0.05, help="step in seconds (default 0.05)")
    p.add_argument("--gain", type=float, default=1.0, help="control gain g (default 1)")
    p.add_argument("--maneuver", default=None,
                   help=f"leaders' maneuver: {', '.join(MANEUVER_PRESETS)} or a via-point JSON file")
    p.add_argument("--maneuver-start", type=float, default=None,
                   help="preset start time in s (default: 1/4 of the run)")
    p.add_argument("--maneuver-duration", type=float, default=None,
                   help="preset duration in s (default: 2/5 of the run)")
    p.add_argument("--noise", type=float, default=0.5,
                   help="initial offset from P: Gaussian, this times the formation radius "
                   "(default 0.5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial offset (default 0)")
    p.add_argument("--rows", type=int, default=12, help="rows of the printed table (default 12)")
    p.add_argument("--plot", type=Path, default=None, help="write delta(t) (log scale) as a PNG")
    p.add_argument("--out", type=Path, default=None,
                   help="write times, errors and rates as JSON")
    add_body_arguments(p)
    p.add_argument("--headings", choices=("zero", "random"), default="zero",
                   help="unicycles' initial headings: all facing +x, or random (--seed)")
    p.add_argument("--cut", type=int, default=0,
                   help="cut this many random links at --cut-at and fly on with the designer's "
                   "local re-design (any size; the states are then kept decimated)")
    p.add_argument("--cut-at", type=float, default=None,
                   help="time of the cut in s (default: the middle of the run)")
    p.add_argument("--record", type=Path, default=None,
                   help="write a Rerun recording (.rrd) of the flight, decimated to ~120 frames")


MAX_HISTORY_BYTES = 2**31  # every step of both trajectories is kept (δ(t), the table, the plot)


def config_from_args(args: argparse.Namespace) -> SimulateConfig:
    if args.steps < 1:
        raise UserError(f"--steps {args.steps}: give at least 1 step")
    if not (math.isfinite(args.dt) and args.dt > 0):
        raise UserError(f"--dt {args.dt}: give a positive step in seconds")
    if not (math.isfinite(args.gain) and args.gain > 0):
        raise UserError(f"--gain {args.gain}: give a positive gain")
    if args.rows < 2:
        raise UserError(f"--rows {args.rows}: give at least 2")
    for flag, path in (("--out", args.out), ("--plot", args.plot)):
        if path is not None:
            check_output_path(path, flag, figure=flag == "--plot")
    if not (math.isfinite(args.noise) and args.noise >= 0):
        raise UserError(f"--noise {args.noise}: give a number >= 0 (times the formation radius)")
    if args.maneuver is not None and args.maneuver not in MANEUVER_PRESETS and not Path(
            args.maneuver).is_file():
        raise UserError(f"--maneuver {args.maneuver!r}: neither a preset "
                        f"({', '.join(MANEUVER_PRESETS)}) nor an existing JSON file")
    if args.cut < 0:
        raise UserError(f"--cut {args.cut}: give a number of links >= 0")
    if args.record is not None and args.record.suffix != ".rrd":
        raise UserError(f"--record {args.record}: give a .rrd file, e.g. flight.rrd")
    if parse_auto_leaders(args.leaders):
        raise UserError(f"--leaders {args.leaders}: the leaders are chosen with the design; run "
                        f"rigidswarm design {args.formation} --leaders {args.leaders} --out "
                        "design.json, then rigidswarm simulate design.json")
    if args.headings == "random" and args.body != "unicycle":
        raise UserError(f"--headings random is for unicycles; a {args.body} body has no heading")
    return SimulateConfig(
        spec=args.formation, alpha=args.alpha, leaders=parse_leaders(args.leaders),
        steps=args.steps, dt=args.dt, gain=args.gain, maneuver=args.maneuver,
        maneuver_start=args.maneuver_start, maneuver_duration=args.maneuver_duration,
        noise=args.noise, seed=args.seed, rows=args.rows, plot=args.plot, out=args.out,
        body=body_from_args(args), random_headings=args.headings == "random",
        cut=args.cut, cut_at=args.cut_at, record=args.record,
    )


def body_from_args(args: argparse.Namespace) -> BodySpec | None:
    """The body flags as a BodySpec (`model.bodies.arguments`), a bad one a UserError."""
    try:
        return arguments.body_from_args(args)
    except BodyError as exc:
        raise UserError(str(exc)) from None


def load_design(config: SimulateConfig) -> Any:
    """The design to simulate (`rigidswarm.designer.api.load_design`: a design file, or a
    formation designed with the `DesignParams` defaults and ``--alpha``), leaders checked."""
    from rigidswarm.designer.api import load_design as load
    from rigidswarm.designer.problem import DesignParams

    design = load(config.spec, leaders=config.leaders, params=DesignParams(alpha=config.alpha))
    check_leaders(design.formation, config.maneuver is not None)
    verdict = design.check()  # a hand-edited or foreign design file: nothing to track
    if not verdict.valid:
        raise UserError(f"{config.spec}: the design is no valid stress for its formation "
                        f"({verdict.explain()}); design it again (rigidswarm design ... --out)")
    return design


def check_leaders(formation: Any, maneuver: bool) -> None:
    if maneuver and not formation.leaders:
        raise UserError(f"--maneuver needs leaders; {formation.name} has none: pass --leaders, "
                        f"e.g. {formation.dim + 1} agents that affinely span R^{formation.dim}")
    if formation.leaders_problem():
        raise UserError(f"{formation.leaders_problem()}, or --leaders none")


def load_maneuver(config: SimulateConfig, positions: np.ndarray) -> Any:
    from rigidswarm.model.maneuver import Maneuver, ManeuverError, preset_maneuver

    if config.maneuver is None:
        return None
    t_total = config.steps * config.dt
    if config.maneuver in MANEUVER_PRESETS:
        start = 0.25 * t_total if config.maneuver_start is None else config.maneuver_start
        dur = 0.4 * t_total if config.maneuver_duration is None else config.maneuver_duration
        try:
            return preset_maneuver(config.maneuver, positions, start, dur)
        except ManeuverError as exc:
            raise UserError(f"--maneuver {config.maneuver}: {exc}") from None
    path = Path(config.maneuver)
    try:
        maneuver = Maneuver.from_dict(json.loads(path.read_text()))
    except json.JSONDecodeError as exc:
        raise UserError(f"--maneuver {path}: not valid JSON ({exc})") from None
    except ManeuverError as exc:
        raise UserError(f"--maneuver {path}: {exc}") from None
    if maneuver.dim != positions.shape[1]:
        raise UserError(f"--maneuver {path}: a {maneuver.dim}-D maneuver for a "
                        f"{positions.shape[1]}-D formation")
    return maneuver


def _run(config: SimulateConfig, design: Any, maneuver: Any) -> Any:
    """The simulator's report for this design (an unstable step is simulated and warned of)."""
    from rigidswarm.model import simulator as sim

    form = design.formation
    pos, lead = form.positions, list(form.leaders)
    try:
        size = 0 if config.body is None else make_body(config.body, form.dim).state_size
    except BodyError as exc:
        raise UserError(f"{config.spec}: {exc}") from None
    history = 8 * (config.steps + 1) * (2 * pos.size + form.n * size)  # float64, both runs
    if history > MAX_HISTORY_BYTES:
        raise UserError(f"--steps {config.steps}: the trajectories of {form.n} agents would take "
                        f"{history / 2**30:.3g} GiB (limit {MAX_HISTORY_BYTES / 2**30:g}); lower "
                        "--steps, or raise --dt for the same simulated time")
    rng = np.random.default_rng(config.seed)
    z0 = initial_state(config, pos, rng)
    headings = rng.uniform(-np.pi, np.pi, form.n) if config.random_headings else None
    try:  # a large design flies on its sparse Ω (design.working_omega)
        return sim.simulate(design.working_omega(), pos, z0, config.steps, config.dt,
                            config.gain, lead, maneuver, allow_unstable=True, body=config.body,
                            headings=headings)
    except (sim.SimulationError, BodyError) as exc:
        raise UserError(str(exc)) from None


def _print_body(rep: Any) -> None:
    """The body lines: what flew, how often a limit acted, how far each agent ended up."""
    run, final = rep.body, rep.final_errors
    spec = run.spec.to_dict()
    limits = ", ".join(f"{k} {'none' if v is None else f'{v:g}'}" for k, v in spec["limits"].items()
                       if k != "max_turn_rate" or run.spec.kind == "unicycle")
    params = ", ".join(f"{k} {v:.4g}" for k, v in spec["params"].items()
                       if isinstance(v, float))
    worst = int(np.argmax(run.saturated))
    print(f"body        {run.spec.kind}" + (f" ({params})" if params else "")
          + f"; limits {limits} (m, s, rad)")
    print(f"saturated   {100 * run.saturated.mean():.2f} % of ticks on average, at most "
          f"{100 * run.saturated[worst]:.2f} % (agent {worst}); peak speed "
          f"{run.peak_speed.max():.4g} m/s")
    print(f"position    final error {final.max():.4e} m at most (agent {int(np.argmax(final))}), "
          f"{final.mean():.4e} m on average")


def initial_state(config: SimulateConfig, positions: np.ndarray,
                  rng: np.random.Generator | None = None) -> np.ndarray:
    """P plus Gaussian noise of ``config.noise`` times the formation's radius (seeded)."""
    radius = float(np.max(np.linalg.norm(positions - positions.mean(axis=0), axis=1)))
    rng = np.random.default_rng(config.seed) if rng is None else rng
    return positions + config.noise * radius * rng.normal(size=positions.shape)


def _flight(config: SimulateConfig, design: Any, maneuver: Any) -> int:
    """``--cut`` / ``--record``: the flight through design epochs (orchestrator.flight)."""
    from rigidswarm.orchestrator.flight import FlightPlan, run_flight

    form = design.formation
    if config.body is not None:
        raise UserError("--cut and --record fly point agents (single integrators); leave out "
                        "--body")
    print(f"design      {form.name}: N = {form.n}, D = {form.dim}, {design.n_edges} edges "
          f"({design.method}), leaders {list(form.leaders) or 'none'}")
    plan = FlightPlan(config.cut, config.cut_at, config.record, seed=config.seed)
    info = run_flight(design, plan, initial_state(config, form.positions), config.steps,
                      config.dt, config.gain, maneuver)
    errors = info["errors"]
    print(f"final       delta = {errors[-1]:.4e}; delta(0) = {errors[0]:.4e}; max "
          f"{max(errors):.4e}")
    # the slowest epoch's rate says how long δ takes to fall (a 1000-agent outline: 2000 s);
    # a run shorter than three e-folds (δ to 5 %) gets the hint
    rate = config.gain * min(e["rate"] for e in info["epochs"] if e["rate"] is not None)
    span = config.steps * config.dt
    print(f"rate        g*{'lambda_min(Omega_ff)' if form.leaders else 'lambda_{D+2}'} = "
          f"{rate:.4g}/s (slowest epoch): delta falls e-fold in {1 / rate:.4g} s, the run is "
          f"{span:g} s" + ("; raise --steps or --gain for it to settle" if 3 / rate > span
                           else ""))
    if config.out:
        config.out.parent.mkdir(parents=True, exist_ok=True)
        config.out.write_text(json.dumps({"formation": form.name, "dt": config.dt,
                                          "steps": config.steps, **info}))
        print(f"wrote       {config.out}")
    return 0


def main(config: SimulateConfig) -> int:
    design = load_design(config)
    form = design.formation
    lead = list(form.leaders)
    maneuver = load_maneuver(config, form.positions)
    if config.cut or config.record is not None:
        return _flight(config, design, maneuver)
    rep = _run(config, design, maneuver)
    euler, errors, exact_errors = rep.euler, rep.errors, rep.exact_errors
    sample = np.searchsorted(euler.times, rep.exact.times)
    g, dt = config.gain, config.dt
    kind = "Euler steps" if config.body is None else f"ticks of {config.body.kind} bodies"
    print(f"design      {form.name}: N = {form.n}, D = {form.dim}, {design.n_edges} edges "
          f"({design.method}), leaders {lead if lead else 'none'}")
    print(f"run         {config.steps} {kind} of dt = {dt:g} s (T = {config.steps * dt:g} s),"
          f" gain {g:g}, maneuver {config.maneuver or 'none'}"
          + (f" ({maneuver.t_start:g}-{maneuver.t_end:g} s)" if maneuver is not None else ""))
    if dt >= rep.max_stable_dt:
        print(f"warning     dt = {dt:g} >= {rep.max_stable_dt:.4g} s, the largest stable step: the "
              f"{'Euler step' if config.body is None else 'swarm'} (and an agent running it) "
              "diverges")
    from rigidswarm.model.delay import delay_margin

    body = None if config.body is None else make_body(rep.body.spec, form.dim)  # damping chosen
    print(f"delay       {delay_margin(design.omega, form.dim, g, dt, lead, body=body).describe()}")
    label = "delta euler" if config.body is None else "delta body"
    print(f"\n{'t [s]':>10}  {label:>12}  {'delta exact':>12}")
    rows = np.unique(np.linspace(0, len(sample) - 1, config.rows).astype(int))
    for r in rows:
        k = sample[r]
        print(f"{euler.times[k]:10.3f}  {errors[k]:12.4e}  {exact_errors[r]:12.4e}")
    print(f"\nfinal       delta = {errors[-1]:.4e} ({label[6:]}), {exact_errors[-1]:.4e} (exact"
          f"{'' if config.body is None else ', point agents'}); delta(0) = {errors[0]:.4e}")
    _print_rates(config, rep, form, lead, maneuver)
    if config.body is not None:
        _print_body(rep)
    _write(config, rep, design, maneuver)
    return 0


def _print_rates(config: SimulateConfig, rep: Any, form: Any, lead: list[int],
                 maneuver: Any) -> None:
    which = "lambda_min(Omega_ff)" if lead else f"lambda_{form.dim + 2}"
    modes = "Omega_ff" if lead else f"lambda_{form.dim + 2}..lambda_N"
    theory = f"g*{which}" if config.body is None else f"the {config.body.kind} modes of {modes}"
    fit, rate_disc = rep.fit, rep.rate_theory_euler
    print(f"rate        theory {theory} = {rep.rate_theory_continuous:.4g}/s (continuous), "
          f"{rate_disc:.4g}/s ({'Euler, ' if config.body is None else ''}dt = {config.dt:g})"
          + (f"; fitted {fit.rate:.4g}/s on {fit.t_start:.1f}-{fit.t_end:.1f} s "
             f"({fit.rate / rate_disc:.3f} x theory)" if fit else
             f"; fitted: n/a, {rep.no_fit}; raise --steps"))
    if maneuver is not None and maneuver.t_start >= rep.euler.times[-1]:
        print(f"maneuver    starts at t = {maneuver.t_start:g} s, after the run (T = "
              f"{rep.euler.times[-1]:g} s): the leaders held still; raise --steps to see it")
    elif rep.lag_bound is not None or rep.max_error_while_moving is not None:
        moving = "n/a" if rep.max_error_while_moving is None else \
            f"{rep.max_error_while_moving:.4e}"
        bound = "" if rep.lag_bound is None else \
            f", lag bound speed/(g lambda_min) = {rep.lag_bound:.4e}"
        print(f"maneuver    max delta while moving {moving}{bound}")


def _write(config: SimulateConfig, rep: Any, design: Any, maneuver: Any) -> None:
    form = design.formation
    if config.out:
        report = {
            "formation": form.name, "leaders": list(form.leaders), "edges": design.n_edges,
            "dt": config.dt, "gain": config.gain, "steps": config.steps,
            "maneuver": maneuver.to_dict() if maneuver is not None else None, **rep.to_dict(),
        }
        config.out.parent.mkdir(parents=True, exist_ok=True)
        config.out.write_text(json.dumps(report))
        print(f"wrote       {config.out}")
    if config.plot:
        path = plot_errors(config, form.name, rep.euler.times, rep.errors, rep.exact,
                           rep.exact_errors, maneuver)
        print(f"wrote       {path}")


def plot_errors(config: SimulateConfig, name: str, times: np.ndarray, errors: np.ndarray,
                exact: Any, exact_errors: np.ndarray, maneuver: Any) -> Path:
    """δ(t) on a log scale, Euler and exact, with the maneuver interval shaded."""
    from rigidswarm.designer.plot import pyplot, save_figure

    fig, ax = pyplot().subplots(figsize=(6.4, 4.0))

    def positive(v: np.ndarray) -> np.ndarray:  # exact zeros (nothing to track) are not drawn
        return np.where(v > 0, v, np.nan)

    flown = "Euler" if config.body is None else f"{config.body.kind} bodies"
    ax.semilogy(times, positive(errors), label=f"{flown}, dt = {config.dt:g} (agents)")
    ax.semilogy(exact.times, positive(exact_errors), "--", label="exact")
    if maneuver is not None and maneuver.t_end > maneuver.t_start:
        ax.axvspan(maneuver.t_start, maneuver.t_end, color="0.9", label="maneuver")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tracking error δ(t)")
    ax.set_title(f"{name}: gain {config.gain:g}")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    return save_figure(fig, config.plot, dpi=120)


def run(args: argparse.Namespace) -> int:
    return main(config_from_args(args))
