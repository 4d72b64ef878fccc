"""Will a body fly a design at this gain, damping and tick, and how fast will it converge?

The unsaturated swarm of bodies is linear; on an eigenvector of Ω_ff with eigenvalue λ (with
leaders; leaderless, of Ω with λ_{D+2} … λ_N, `model.simulator.relevant_eigenvalues`) one tick
is the small matrix ``Body.mode_matrices`` and the continuous-time loop the polynomial
``Body.mode_polynomials``:

- single, unicycle (its look-ahead point):  z⁺ = (1 − dt g λ) z;  s + g λ;
- double:  [[1 − g λ dt²/2, dt − k_v λ dt²/2], [−g λ dt, 1 − k_v λ dt]];  s² + k_v λ s + g λ;
- quadrotor (velocity loop k_v):  q̇ = v, v̇ = k_v (−g λ q − v) sampled;  s² + k_v s + k_v g λ.

The tick is stable iff every mode matrix has spectral radius ρ < 1; the error then decays at
−log(max ρ)/dt (`predicted_rate` with dt), and in continuous time at min over modes of
−max Re(root) (`predicted_rate` without). For the double integrator the Jury conditions on
z² − tr z + det (tr = 2 − k_v λ dt − g λ dt²/2, det = 1 − k_v λ dt + g λ dt²/2) give the bound
in closed form: dt < min(2/(k_v λ_max), 2 k_v/g).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rigidswarm.model.bodies import Body, BodySpec, make_body
from rigidswarm.model.simulator import relevant_eigenvalues

SINGULAR_RATIO = 1e-12  # λ_min / λ_max at or below which a design's modes count as singular


def mode_rates(body: Body, lam: np.ndarray, gain: float) -> np.ndarray:
    """Continuous-time decay rate of each mode λ: −max Re of its polynomial's roots."""
    return np.array([-np.max(np.roots(poly).real) for poly in body.mode_polynomials(lam, gain)])


def spectral_radii(body: Body, lam: np.ndarray, gain: float, dt: float) -> np.ndarray:
    """ρ of one tick's matrix for each mode λ (< 1: that mode decays)."""
    return np.max(np.abs(np.linalg.eigvals(body.mode_matrices(lam, gain, dt))), axis=1)


def best_damping(lam: Sequence[float] | np.ndarray, gain: float) -> float:
    """The k_v that maximises the slowest continuous decay of s² + k_v λ s + g λ over λ in
    ``lam``. A mode decays at k_v λ/2 while underdamped (k_v < 2√(g/λ)) and at
    2g/(k_v + √(k_v² − 4g/λ)) after, so it is fastest critically damped and, for a fixed k_v,
    slowest at λ_min or at λ_max; the best k_v lies between the two critical dampings, where
    λ_min's (rising) rate meets λ_max's (falling) one: found by bisection."""
    lam = np.asarray(lam, dtype=float)
    low_l, high_l = float(lam.min()), float(lam.max())

    def rate(kv: float, l: float) -> float:
        disc = kv * kv - 4.0 * gain / l
        return kv * l / 2.0 if disc <= 0 else 2.0 * gain / (kv + math.sqrt(disc))

    lo, hi = 2.0 * math.sqrt(gain / high_l), 2.0 * math.sqrt(gain / low_l)
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if rate(mid, low_l) < rate(mid, high_l) else (lo, mid)
    return 0.5 * (lo + hi)


def _resolved(spec: BodySpec, lam: np.ndarray, gain: float) -> BodySpec:
    if spec.kind == "double" and spec.params.damping is None:
        return spec.with_params(damping=best_damping(lam, gain))
    return spec


def resolve(spec: BodySpec, omega: np.ndarray, dim: int, leaders: Sequence[int] = (),
            gain: float = 1.0) -> BodySpec:
    """``spec`` with what the design decides filled in: a double integrator's damping, when not
    given, the `best_damping` for the design's relevant eigenvalues."""
    if spec.kind == "double" and spec.params.damping is None:
        return _resolved(spec, relevant_eigenvalues(omega, dim, leaders), gain)
    return spec


def _body_and_modes(spec: BodySpec, omega: np.ndarray, dim: int, leaders: Sequence[int],
                    gain: float) -> tuple[Body, np.ndarray]:
    lam = relevant_eigenvalues(omega, dim, leaders)
    return make_body(_resolved(spec, lam, gain), dim), lam


def predicted_rate(spec: BodySpec, omega: np.ndarray, dim: int, leaders: Sequence[int] = (),
                   gain: float = 1.0, dt: float | None = None) -> float:
    """The decay rate (1/s) of the tracking error a design predicts for this body: in continuous
    time (dt None), or of the tick dt (≤ 0: the tick is unstable)."""
    body, lam = _body_and_modes(spec, omega, dim, leaders, gain)
    if dt is None:
        return float(np.min(mode_rates(body, lam, gain)))
    return _tick_rate(spectral_radii(body, lam, gain, dt), dt)


def _tick_rate(rho: np.ndarray, dt: float) -> float:
    worst = float(np.max(rho))
    return -math.log(worst) / dt if worst > 0 else math.inf


def closed_loop_eigenvalues(spec: BodySpec, omega: np.ndarray, dim: int,
                            leaders: Sequence[int] = (), gain: float = 1.0,
                            dt: float = 0.05) -> np.ndarray:
    """(M, k): the eigenvalues of one tick, for each relevant eigenvalue λ of the design."""
    body, lam = _body_and_modes(spec, omega, dim, leaders, gain)
    return np.linalg.eigvals(body.mode_matrices(lam, gain, dt))


def max_stable_dt(body: Body, lam: np.ndarray, gain: float) -> tuple[float, str]:
    """The largest stable tick and its formula: closed form for the single integrator and the
    unicycle (2/(g λ_max)) and the double integrator (module docstring); for the quadrotor the
    sampled velocity-loop model's ρ = 1, found by bisection."""
    lam_max = float(np.max(lam))
    if body.kind in ("single", "unicycle"):
        return 2.0 / (gain * lam_max), "2/(g lambda_max)"
    if body.kind == "double":
        kv = body.damping
        return min(2.0 / (kv * lam_max), 2.0 * kv / gain), "min(2/(damping lambda_max), " \
            "2 damping/g)"
    lo, hi = 0.0, 1.0
    while np.max(spectral_radii(body, lam, gain, hi)) < 1.0 and hi < 1e6:
        lo, hi = hi, 2.0 * hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if np.max(spectral_radii(body, lam, gain, mid)) < 1.0 else (lo, mid)
    return lo, "the sampled velocity loop's |z| < 1"


@dataclass(frozen=True)
class Assessment:
    """What a design predicts for a body at gain g and tick dt: ``spec`` (a double integrator's
    damping chosen), the decay rates (1/s) in continuous time and of the tick, the largest
    stable tick (s) and its ``bound``'s formula, and the ``problem`` (None: stable)."""

    spec: BodySpec
    rate_continuous: float
    rate_discrete: float
    max_stable_dt: float
    bound: str
    problem: str | None


def assess(spec: BodySpec, omega: np.ndarray, dim: int, leaders: Sequence[int] = (),
           gain: float = 1.0, dt: float = 0.05) -> Assessment:
    """`Assessment` of ``spec`` flying the design (one eigendecomposition of Ω or Ω_ff)."""
    body, lam = _body_and_modes(spec, omega, dim, leaders, gain)
    rho = spectral_radii(body, lam, gain, dt)
    limit, formula = max_stable_dt(body, lam, gain)
    problem = None
    if np.max(rho) >= 1.0 and body.kind == "single":
        problem = (f"dt = {dt:g} makes the Euler step unstable: it needs dt < {formula} = "
                   f"{limit:.4g}; lower dt (or the gain)")
    elif np.max(rho) >= 1.0:
        worst = int(np.argmax(rho))
        damping = f", damping {body.damping:.4g}" if body.kind == "double" else ""
        problem = (f"dt = {dt:g} s makes the {body.kind} swarm unstable at gain {gain:g}{damping} "
                   f"(the mode lambda = {lam[worst]:.4g} grows by {rho[worst]:.4g} a tick): it "
                   f"needs dt < {formula} = {limit:.4g} s; lower dt (or the gain)")
    return Assessment(_resolved(spec, lam, gain), float(np.min(mode_rates(body, lam, gain))),
                      _tick_rate(rho, dt), limit, formula, problem)


def stability_problem(spec: BodySpec, omega: np.ndarray, dim: int, leaders: Sequence[int] = (),
                      gain: float = 1.0, dt: float = 0.05) -> str | None:
    """Why this body's swarm is unstable at gain g and tick dt (naming the bound and the fix),
    or None when every mode decays. The single integrator's message is the one
    `model.simulator.simulate` has always given (dt < 2/(g λ_max)). A design whose relevant
    modes are not all positive (Ω_ff singular: a follower without links, a forged epoch) is a
    problem too, named, not an error of the damping chosen from those modes."""
    lam = relevant_eigenvalues(omega, dim, leaders)
    if lam.size and not np.min(lam) > SINGULAR_RATIO * np.max(np.abs(lam)):
        return (f"the design's smallest follower mode is lambda = {np.min(lam):.3g} (Omega_ff not "
                "positive definite): the followers would not converge on it")
    return assess(spec, omega, dim, leaders, gain, dt).problem
