"""The delay margin of the agents' Euler loop: how many ticks of latency a design tolerates.

With every neighbour's value d ticks old, each mode of the swarm (an eigenvalue λ of the
follower block Ω_ff with leaders, of Ω leaderless) obeys, in the model where the whole term is
delayed,

    x(k+1) = x(k) − hλ·x(k − d),    h = g·dt,

which is asymptotically stable iff 0 < hλ < 2·sin(π / (2(2d + 1))) (Kuruklis 1994, "The
asymptotic stability of x(n+1) − a x(n) + b x(n−k) = 0", J. Math. Anal. Appl. 188, case a = 1;
d = 0 gives the familiar hλ < 2). The bound falls with d, so the largest eigenvalue decides:
the margin is the largest d with h·λ_max < 2 sin(π / (2(2d + 1))), i.e.

    d* = ⌈(π / (2 arcsin(h λ_max / 2)) − 1) / 2⌉ − 1,

and −1 when h λ_max ≥ 2 (unstable without any delay). Zero eigenvalues (leaderless: the affine
images, ker Ω) are neutral and do not count.

In an agent the own state is current and only the neighbours' values are late,
u_i = −g (Ω_ii z_i(k) + Σ_j Ω_ij z_j(k − d)): with Ω = Δ − A (Δ its diagonal),

    x(k+1) = (I − hΔ) x(k) + hA x(k − d),

a different recursion, not diagonalised by Ω's eigenvectors. `neighbour_delay_margin` finds
its margin exactly (the spectral radius of its companion matrix, d by d); it is never below
Kuruklis's on the designs measured, often far above (`benchmarks/delay_margin.py`, which also
measures the real swarm).

A body with a state (double integrator: (p, v); quadrotor: its sampled velocity loop) has, per
mode λ, the tick matrix M(λ) (`model.bodies.Body.mode_matrices`); M(0) = M₀ is the body alone
(its own loop, on board, not delayed) and M(λ) − M₀ is what comes through the network. With
that term d ticks late,

    s(k+1) = M₀ s(k) + (M(λ) − M₀) s(k − d),

the same whole-term model (the point body's M₀ = 1, M(λ) − M₀ = −hλ gives Kuruklis's
recursion); `companion_margin_steps` finds its margin from the spectral radius of the
companion matrix, d by d, over every mode. Pure numpy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from rigidswarm.model.simulator import relevant_eigenvalues

if TYPE_CHECKING:
    from rigidswarm.model.bodies import Body

MAX_BODY_STEPS = 64  # the largest delay `companion_margin_steps` tries by default


def kuruklis_bound(d: int) -> float:
    """2 sin(π / (2(2d + 1))): x(k+1) = x(k) − a x(k − d) is stable iff 0 < a < this.

    >>> kuruklis_bound(0)
    2.0
    >>> round(kuruklis_bound(1), 6)
    1.0

    Parameters
    ----------
    d : int
        The delay in steps, ≥ 0.
    """
    if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 0:
        raise ValueError(f"d = {d!r}: the delay is a whole number of steps ≥ 0")
    return 2.0 * math.sin(math.pi / (2.0 * (2 * d + 1)))


def margin_steps(h_lambda: float) -> int:
    """The largest delay d (steps) with h_lambda < `kuruklis_bound` (d); −1 when h_lambda ≥ 2.

    >>> margin_steps(0.5), margin_steps(1.0), margin_steps(1.9), margin_steps(2.0)
    (2, 0, 0, -1)

    Parameters
    ----------
    h_lambda : float
        g·dt·λ of the mode, > 0.
    """
    if not (math.isfinite(h_lambda) and h_lambda > 0):
        raise ValueError(f"h·lambda = {h_lambda!r} must be a finite number > 0 (a positive "
                         "gain, tick and eigenvalue)")
    if h_lambda >= 2.0:
        return -1
    d = max(0, math.ceil((math.pi / (2.0 * math.asin(h_lambda / 2.0)) - 1.0) / 2.0) - 1)
    # the closed form to within round-off, then the inequality itself decides
    while d > 0 and not h_lambda < kuruklis_bound(d):
        d -= 1
    while h_lambda < kuruklis_bound(d + 1):
        d += 1
    return d


def companion_margin_steps(m0: np.ndarray, m: np.ndarray,
                           max_steps: int = MAX_BODY_STEPS) -> int:
    """The largest d ≤ ``max_steps`` such that s(k+1) = M₀ s(k) + (M − M₀) s(k − d) is stable
    (spectral radius of its companion matrix on (s(k), …, s(k − d)) below 1) for every mode's M
    and every delay 0 … d; −1 when even d = 0 is not.

    >>> m = np.array([[[0.5]]])  # one mode of the point body: 1 − hλ with hλ = 0.5
    >>> companion_margin_steps(np.array([[1.0]]), m), margin_steps(0.5)
    (2, 2)

    Parameters
    ----------
    m0 : numpy.ndarray
        (k, k): M₀, the tick of the body alone (`Body.mode_matrices` at λ = 0).
    m : numpy.ndarray
        (M, k, k): the tick M(λ) of each mode.
    max_steps : int
        The largest delay tried; the result is at most this.
    """
    m0, m = np.asarray(m0, dtype=float), np.asarray(m, dtype=float)
    modes, k = m.shape[0], m0.shape[0]
    late = m - m0
    for d in range(max_steps + 1):
        big = np.zeros((modes, k * (d + 1), k * (d + 1)))
        big[:, :k, :k] += m0
        big[:, :k, k * d:] += late
        big[:, k:, :-k] = np.eye(k * d)
        if np.max(np.abs(np.linalg.eigvals(big)), initial=0.0) >= 1.0 - 1e-12:
            return d - 1
    return max_steps


@dataclass(frozen=True)
class DelayMargin:
    """The delay margin of a design at gain g and tick dt: ``steps`` d* (−1: unstable even
    undelayed), ``ms`` = d*/rate·1000 at the run's tick ``rate`` (None without one; the latency
    a link may add, beyond a tick, before the swarm oscillates), ``h_lambda_max`` = g·dt·λ_max,
    ``next_bound`` = 2 sin(π / (2(2d* + 3))), the h λ_max below which one more step would be
    tolerated (None for a body with a state: its margin is `companion_margin_steps`'), and the
    ``body`` kind."""

    steps: int
    ms: float | None
    h_lambda_max: float
    next_bound: float | None
    body: str = "single"

    def describe(self) -> str:
        """One line for the CLI and the run's pre-flight."""
        if self.steps < 0:
            return (f"delay margin: none (g·dt·λ_max = {self.h_lambda_max:.3g}, {self.body} "
                    "body: the tick is unstable without delay)")
        ms = "" if self.ms is None else f" = {self.ms:.0f} ms"
        why = (f"{self.steps + 1} ticks need < {self.next_bound:.3g}; Kuruklis 1994"
               if self.next_bound is not None else
               f"{self.body} body: its network term late, every mode's tick checked")
        return (f"delay margin: {self.steps} ticks{ms} of neighbour latency "
                f"(g·dt·λ_max = {self.h_lambda_max:.3g}; {why})")


def delay_margin(omega: np.ndarray, dim: int, gain: float, dt: float,
                 leaders: Sequence[int] = (), rate: float | None = None,
                 body: Body | None = None) -> DelayMargin:
    """The `DelayMargin` of stress ``omega`` (N×N) at gain g and tick dt.

    λ_max over `model.simulator.relevant_eigenvalues` (Ω_ff with leaders, else Ω's N − D − 1
    largest), h = g·dt, d* = `margin_steps` (h λ_max); ms = 1000·d*/rate. A ``body`` with a
    state (ticks of more than one dimension per mode: double integrator, quadrotor) takes
    `companion_margin_steps` over every relevant mode instead.

    >>> omega = np.array([[1.0, -1.0], [-1.0, 1.0]])  # two agents, leader 0: Ω_ff = [1]
    >>> m = delay_margin(omega, 1, gain=1.0, dt=0.1, leaders=[0], rate=20)
    >>> m.steps, m.ms
    (15, 750.0)

    Parameters
    ----------
    omega : numpy.ndarray
        The stress matrix Ω (N×N).
    dim : int
        The formation's dimension D.
    gain : float
        The control gain g, > 0.
    dt : float
        The Euler tick dt (simulated s), > 0.
    leaders : sequence of int
        The leaders (the follower block Ω_ff decides); empty: leaderless.
    rate : float or None
        The ticks per second of wall time, for ``ms``.
    body : Body or None
        The body flown (`model.bodies.make_body`, a double integrator's damping chosen); None,
        ``single`` or ``unicycle`` (its look-ahead point): the point body.
    """
    for name, value in (("gain", gain), ("dt", dt)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} = {value!r} must be a finite number > 0")
    if rate is not None and not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"rate = {rate!r} must be a finite number > 0 (ticks per second)")
    modes = relevant_eigenvalues(omega, dim, leaders)
    lam = float(np.max(modes))
    if not lam > 0:
        raise ValueError(f"lambda_max = {lam:g}: the stress has no positive mode to delay")
    h_lam = gain * dt * lam
    ticks = None if body is None else body.mode_matrices(np.r_[0.0, modes], gain, dt)
    point = ticks is None or ticks.shape[1] == 1  # a state of one dimension per mode
    d = margin_steps(h_lam) if point else companion_margin_steps(ticks[0], ticks[1:])
    return DelayMargin(steps=d, ms=None if rate is None or d < 0 else 1e3 * d / rate,
                       h_lambda_max=h_lam,
                       next_bound=kuruklis_bound(max(d, -1) + 1) if point else None,
                       body="single" if body is None else body.kind)


def neighbour_delay_margin(omega: np.ndarray, dim: int, gain: float, dt: float,
                           leaders: Sequence[int] = (), max_steps: int = 64) -> int:
    """The largest d ≤ ``max_steps`` such that the agents' recursion with every neighbour's
    value d ticks late is stable for every delay 0 … d, −1 when even d = 0 is not.

    The recursion on the followers' errors (the whole swarm leaderless) is x(k+1) =
    (I − hΔ) x(k) + hA x(k − d), h = g·dt, Ω_ff = Δ − A; its companion matrix on
    (x(k), …, x(k − d)) has spectral radius ρ_d, and d is stable iff ρ_d < 1 (leaderless, the
    D + 1 eigenvalues 1 of the affine images, ker Ω, are left out). Cost: one eigenvalue
    problem of size N_f(d + 1) per d, so for tens of agents (the benchmarks), not for the CLI.

    >>> omega = np.array([[1.0, -1.0], [-1.0, 1.0]])  # two agents, leader 0
    >>> neighbour_delay_margin(omega, 1, gain=1.0, dt=0.5, leaders=[0], max_steps=8)
    8

    Parameters
    ----------
    omega, dim, gain, dt, leaders
        As in `delay_margin`.
    max_steps : int
        The largest delay tried; the result is at most this (stable up to it, perhaps beyond).
    """
    om = np.asarray(omega, dtype=float)
    n = om.shape[0]
    fol = [i for i in range(n) if i not in set(leaders)]
    block = om[np.ix_(fol, fol)]
    m = len(fol)
    h = gain * dt
    now = np.eye(m) - h * np.diag(np.diag(block))
    late = h * (np.diag(np.diag(block)) - block)
    for d in range(max_steps + 1):
        big = np.zeros((m * (d + 1), m * (d + 1)))
        big[:m, :m] += now
        big[:m, m * d:] += late
        big[m:, :-m] = np.eye(m * d)
        lam = np.linalg.eigvals(big)
        if not leaders:  # the affine images stay put: D + 1 eigenvalues 1
            lam = np.delete(lam, np.argsort(np.abs(lam - 1.0))[:dim + 1])
        if np.max(np.abs(lam), initial=0.0) >= 1.0 - 1e-9:
            return d - 1
    return max_steps
