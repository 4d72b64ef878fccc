"""The delay fault and the delay margin.

Pure: the margin of `model.delay` against a direct simulation of the delayed recursion (scalar
and with real designs' Ω), the receiver's hold (`agent.faults`: seeded jitter, FIFO order,
restore), the scenario's ``delay`` key, the monitor's growth flag. Real processes over Zenoh:
a delayed link's frames reach the agent later and in order, counted, and the swarm under the
margin converges.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from rigidswarm.agent.faults import FaultFilter
from rigidswarm.designer.p1 import design_sparse_stress
from rigidswarm.model.bodies import BodySpec, make_body
from rigidswarm.model.bodies.stability import resolve
from rigidswarm.model.delay import (
    companion_margin_steps,
    delay_margin,
    kuruklis_bound,
    margin_steps,
    neighbour_delay_margin,
)
from rigidswarm.model.formations import load_formation
from rigidswarm.model.simulator import relevant_eigenvalues
from rigidswarm.orchestrator.scenario import ScenarioError, parse_scenario_text
from rigidswarm.orchestrator.summary import TOL, RunHistory, summarise
from rigidswarm.wire import keys
from rigidswarm.wire.messages import Fault
from rigidswarm.wire.session import ZenohOptions, open_session
from tests.test_agents import (
    ASYNC_GAIN,
    ASYNC_RATE,
    finish,
    spawn_agents,
    swarm_errors,
    wait_for_positions,
)

# ---- the margin against the delayed recursion, simulated ---------------------------------------


def growth(step: np.ndarray, x0: np.ndarray, d: int, steps: int) -> float:
    """‖x‖ over the last d + 1 states after ``steps`` of x(k+1) = x(k) + step(x(k), x(k−d)),
    divided by the same over the first d + 1 (all equal to x0): < 1 decays, > 1 grows (the
    run stops once it has grown 1e9-fold)."""
    hist = [x0.copy() for _ in range(d + 1)]
    for _ in range(steps):
        hist.append(hist[-1] + step(hist[-1], hist[-1 - d]))
        hist.pop(0)
        if np.abs(hist[-1]).max() > 1e9 * np.abs(x0).max():  # grown: stop before overflow
            break
    return float(max(np.linalg.norm(x) for x in hist) / np.linalg.norm(x0))


def inside(d: int) -> float:
    """An h·λ well inside (bound(d + 1), bound(d)): margin d, far from both edges."""
    return math.sqrt(kuruklis_bound(d) * kuruklis_bound(d + 1))


@pytest.mark.parametrize("d", [0, 1, 2, 3, 5, 8])
def test_the_margin_is_stable_and_one_more_step_is_not_scalar(d: int) -> None:
    a = inside(d)
    assert margin_steps(a) == d
    steps = 4000 * (d + 1)
    assert growth(lambda x, xd: -a * xd, np.ones(1), d, steps) < 1e-3
    assert growth(lambda x, xd: -a * xd, np.ones(1), d + 1, steps) > 1e3


def test_the_bound_falls_with_the_delay_and_edges_are_not_stable() -> None:
    bounds = [kuruklis_bound(d) for d in range(30)]
    assert all(b > c for b, c in itertools.pairwise(bounds))
    assert margin_steps(kuruklis_bound(3)) == 2  # on the bound itself: not stable at 3
    assert margin_steps(2.0) == -1 and margin_steps(1.999) == 0
    with pytest.raises(ValueError, match="> 0"):
        margin_steps(0.0)
    with pytest.raises(ValueError, match="whole number"):
        kuruklis_bound(-1)


@pytest.fixture(scope="module")
def designs() -> dict[str, object]:
    return {name: design_sparse_stress(load_formation(name, leaders=leaders))
            for name, leaders in (("polygon-10", None), ("zhao-7", [0, 1, 2]))}


@pytest.mark.parametrize("name", ["polygon-10", "zhao-7"])
def test_the_designs_margin_holds_for_the_whole_delayed_swarm(designs, name: str) -> None:
    """X(k+1) = X(k) − h Ω_ff X(k − d) (leaderless: Ω, the error to the affine images) decays
    at d = margin and grows at margin + 1, for h set inside a margin of 3 steps."""
    design = designs[name]
    form = design.formation
    lead = list(form.leaders)
    lam = relevant_eigenvalues(design.omega, form.dim, lead)[-1]
    dt = inside(3) / lam  # gain 1
    margin = delay_margin(design.omega, form.dim, 1.0, dt, lead, rate=50)
    assert margin.steps == 3 and margin.ms == pytest.approx(60.0)
    fol = [i for i in range(form.n) if i not in lead]
    om = design.omega[np.ix_(fol, fol)]
    x0 = np.random.default_rng(1).standard_normal((len(fol), form.dim))
    if not lead:  # start off the affine images: the component in ker Ω never moves
        basis = np.linalg.eigh(om)[1][:, form.dim + 1:]
        x0 = basis @ (basis.T @ x0)
    step = lambda x, xd: -dt * om @ xd  # noqa: E731
    assert growth(step, x0, 3, 20000) < 1e-2
    assert growth(step, x0, 4, 20000) > 1e2


def test_the_agents_own_current_state_is_at_least_as_delay_tolerant(designs) -> None:
    """The agents' law (own state now, neighbours late) simulated directly: stable at its
    computed margin (which is ≥ Kuruklis's here), and for a margin below the cap, unstable at
    one more step."""
    design = designs["zhao-7"]
    lead = [0, 1, 2]
    fol = [3, 4, 5, 6]
    om = design.omega[np.ix_(fol, fol)]
    diag = np.diag(np.diag(om))
    x0 = np.random.default_rng(2).standard_normal((len(fol), 2))
    for dt in (0.5, 1.0):
        d = neighbour_delay_margin(design.omega, 2, 1.0, dt, lead, max_steps=12)
        assert d >= delay_margin(design.omega, 2, 1.0, dt, lead).steps
        step = lambda x, xd, dt=dt: -dt * (diag @ x - (diag - om) @ xd)  # noqa: E731
        assert growth(step, x0, d, 20000) < 1.0
        if d < 12:
            assert growth(step, x0, d + 1, 20000) > 1.0


# ---- bodies: the network term late, through the body's own tick -------------------------------


@pytest.mark.parametrize("a", [inside(d) for d in (0, 1, 2, 4, 9)] + [0.05, 0.7, 1.3])
def test_the_point_bodys_companion_margin_is_kuruklis(a: float) -> None:
    """s(k+1) = M₀ s(k) + (M − M₀) s(k − d) with M₀ = 1, M = 1 − hλ is Kuruklis's recursion:
    the companion matrices' margin equals the closed form's."""
    assert companion_margin_steps(np.eye(1), np.array([[[1.0 - a]]])) == margin_steps(a)


def test_a_double_integrators_margin_holds_for_the_swarm_flown_by_its_own_step(designs) -> None:
    """zhao-7 with leaders 0, 1, 2 (at rest on their targets), the followers' bodies ticked by
    `Body.step` under `Body.command` of the network term Ω_ff s(k − d) (the shared states
    (p, v) d ticks late): the error decays at the body's `delay_margin` and grows one tick
    beyond. (The quadrotor's margin comes from its sampled velocity loop, a model of its
    controller's lag: not checked against its full dynamics here.)"""
    design = designs["zhao-7"]
    lead, fol = [0, 1, 2], [3, 4, 5, 6]
    dim, kind = 2, "double"
    omega = design.omega
    spec = resolve(BodySpec.default(kind), omega, 2, lead, 1.0)
    body = make_body(spec, dim)
    dt = 0.05
    margin = delay_margin(omega, 2, 1.0, dt, lead, rate=20, body=body)
    assert margin.next_bound is None and margin.body == kind and 1 <= margin.steps < 40
    assert margin.steps != delay_margin(omega, 2, 1.0, dt, lead).steps  # not the point's
    om = omega[np.ix_(fol, fol)]
    rng = np.random.default_rng(3)
    s0 = body.initial_state(rng.standard_normal((len(fol), dim)))

    def flown(d: int, ticks: int = 6000) -> float:
        hist = [s0.copy() for _ in range(d + 1)]
        for _ in range(ticks):
            late = np.asarray(body.shared(hist[-1 - d]), dtype=float)
            command = body.command(om @ late, 1.0)
            hist.append(body.step(hist[-1], command, dt, spec.limits).state)
            hist.pop(0)
            if not np.all(np.abs(hist[-1]) < 1e6):
                return math.inf
        return float(np.abs(body.position(hist[-1])).max() / np.abs(body.position(s0)).max())

    assert flown(margin.steps) < 1e-2
    assert flown(margin.steps + 1) > 1.0


# ---- the receiver's hold -----------------------------------------------------------------------


def test_a_delay_holds_each_sample_in_order_with_seeded_jitter() -> None:
    fault = Fault.decode(Fault("delay", links=((0, 1),), delay_ms=100, jitter_ms=40,
                               seed=5).encode())
    assert (fault.delay_ms, fault.jitter_ms) == (100, 40)
    a, b = FaultFilter(0), FaultFilter(0)
    a.apply(fault)
    b.apply(fault)
    times = [0.01 * k for k in range(400)]
    ra = [a.release_time(1, t) for t in times]
    assert ra == [b.release_time(1, t) for t in times]  # seeded: the same schedule again
    holds = np.array(ra) - np.array(times)
    assert np.all(np.diff(ra) >= 0)  # FIFO: never before the sample before it
    assert holds.min() >= 0.06 - 1e-12 and holds.max() <= 0.14 + 0.04  # 100 ± 40 ms (+ FIFO)
    assert np.std(holds) > 0.01  # the jitter is there
    assert a.release_time(2, 0.0) is None  # another link: not held
    other = FaultFilter(1)
    other.apply(fault)
    assert [other.release_time(0, t) for t in times] != ra  # own stream per link direction


def test_a_delay_does_not_change_which_samples_a_loss_drops() -> None:
    plain, delayed = FaultFilter(3), FaultFilter(3)
    for f in (plain, delayed):
        f.apply(Fault("loss", p=0.3, seed=9))
    delayed.apply(Fault("delay", delay_ms=50, jitter_ms=20, seed=9))
    drops = []
    for f in (plain, delayed):
        drops.append([f.drops(4) for _ in range(500)])
        if f is delayed:
            assert f.release_time(4, 0.0) is not None
    assert drops[0] == drops[1]


def test_restore_ends_a_delay_without_letting_later_samples_overtake() -> None:
    f = FaultFilter(0)
    f.apply(Fault("delay", links=((0, 1),), delay_ms=500))
    held = f.release_time(1, 0.0)
    f.apply(Fault("restore", links=((0, 1),)))
    assert f.release_time(1, 0.1) == held  # still behind the held one
    assert f.release_time(1, 1.0) is None  # nothing held any more: used at once
    f.apply(Fault("delay", delay_ms=200))  # every link, also neighbours heard later
    assert f.release_time(7, 2.0) == pytest.approx(2.2)
    f.apply(Fault("delay", delay_ms=0))
    assert f.release_time(7, 3.0) is None


# ---- the scenario and the monitor --------------------------------------------------------------

BASE = '[formation]\nshape = "polygon-10"\n[run]\nduration = 20\n'


def test_the_scenario_key_delay_every_link_or_per_link() -> None:
    sc = parse_scenario_text(BASE + '[[faults]]\nt = 2\ndelay = {ms = 80, jitter_ms = 5}\n'
                             '[[faults]]\nt = 4\ndelay = {link = [[0, 1], [1, 2]], ms = 20}\n')
    every, *links = sc.faults
    assert (every.link, every.ms, every.jitter_ms) == (None, 80, 5)
    assert [f.link for f in links] == [(0, 1), (1, 2)] and links[0].jitter_ms == 0
    assert every.describe() == "delay 80 ± 5 ms on every link"
    assert every.to_dict() == {"t": 2, "kind": "delay", "ms": 80, "jitter_ms": 5}
    for bad, words in (("delay = {jitter_ms = 5}", "missing 'ms'"),
                       ("delay = {ms = -1}", "ms"), ("delay = {ms = 5, p = 0.1}", "p")):
        with pytest.raises(ScenarioError, match=words):
            parse_scenario_text(BASE + f"[[faults]]\nt = 1\n{bad}\n")


def test_growth_is_flagged_once_and_reported() -> None:
    h = RunHistory(dt=0.5, duration=50.0, tol=1e-3)  # extent 1
    flagged = [h.add_error(k, 0.5 * k, 2.0 * 1.05 ** k) for k in range(100)]
    first = flagged.index(True)
    assert sum(flagged) == 1 and 2.0 * 1.05 ** first > 20.0 >= 2.0 * 1.05 ** (first - 1)
    s = summarise(h)
    assert s["unstable"]["step"] == first and s["unstable"]["initial_error"] == 2.0
    calm = RunHistory(dt=0.5, duration=50.0, tol=1e-3)
    assert not any(calm.add_error(k, 0.5 * k, 2.0 * (1 + math.sin(k))) for k in range(100))
    assert summarise(calm)["unstable"] is None


# ---- real processes over Zenoh -----------------------------------------------------------------


def test_delayed_frames_arrive_later_in_order_counted_and_the_swarm_converges(
        procs, router, tmp_path) -> None:
    """polygon-10, async at 100 Hz, g·dt = 0.065: the margin is 23 ticks (230 ms). A delay of
    60 ± 20 ms on every link and 150 ms on link 0-1 (both under it): each link's frames are
    held (counted in ``delayed``), none reordered, the latency shows the hold, and δ falls to
    1e-3."""
    design = design_sparse_stress(load_formation("polygon-10"))
    path = tmp_path / "polygon-10.json"
    path.write_text(design.to_json())
    margin = delay_margin(design.omega, 2, ASYNC_GAIN, 1 / ASYNC_RATE, (), ASYNC_RATE)
    assert margin.ms > 150
    n, swarm = design.formation.n, "delayed"
    agents = spawn_agents(procs, router, n, swarm, tmp_path, "--weights", str(path),
                          "--mode", "async", "--rate", str(ASYNC_RATE), "--gain", str(ASYNC_GAIN),
                          "--duration", "8", "--seed", "1", "--history")
    with open_session(ZenohOptions(connect=(router,))) as s:
        wait_for_positions(s, swarm, n)
        s.put(keys.faults(swarm), Fault("delay", delay_ms=60, jitter_ms=20, seed=3).encode())
        s.put(keys.faults(swarm), Fault("delay", links=((0, 1),), delay_ms=150, seed=3).encode())
    reports = finish(procs, agents, tmp_path)
    for r in reports:
        assert r.drops.get("reordered", 0) == 0 and r.drops.get("implausible", 0) == 0
        for j, link in r.links.items():
            assert link.received > 300, (r.id, j, link)
            # all since the fault: most of the run (on a busy machine 79 %: agents that came up
            # first flew a while before every agent was heard and the fault was sent)
            assert link.delayed > 0.5 * link.received, (r.id, j, link)
        assert r.latency_ms.p50 >= 40.0  # 60 − 20 ms at the least, plus the network
    assert 1 in reports[0].links and 0 in reports[1].links
    assert reports[0].latency_ms.p99 >= 150.0 and reports[1].latency_ms.p99 >= 150.0
    # no neighbour of agent 5 is on link 0-1: its slowest frames are the 60 ± 20 ms ones
    assert reports[5].latency_ms.p99 < min(reports[0].latency_ms.p99, reports[1].latency_ms.p99)
    _, err = swarm_errors(reports, design.formation.positions)
    assert err[-1] < 1e-3 and err[-1] < 1e-3 * err[0]


def test_a_delay_beyond_the_margin_is_flagged_unstable_and_the_run_stops(swarm) -> None:
    """prism, leaderless, g·dt = 1 at 50 Hz: the agents' law is stable up to 2 ticks of delay
    (`neighbour_delay_margin`); 8 ticks (160 ms) on every link make δ grow (ρ = 1.049 a tick),
    the monitor flags it and the run stops before its end, saying so in summary.json.
    Undelayed, g·dt·λ = 1 converges in one tick: the ticks before the fault reaches the agents
    can leave δ at round-off (a loaded run's grew to 8e-5 by t = 300), and from 1e-16 of the
    extent the growth needs ~830 ticks to reach the flag: the run lasts 1400."""
    result = swarm.run({"formation": {"shape": "prism"},
                        "run": {"mode": "async", "rate": 50, "dt": 0.5, "gain": 2.0,
                                "duration": 700, "seed": 3, "spread": 0.5}},
                       faults=[{"t": 0, "delay": {"ms": 160}}])
    s = result.summary
    assert s["unstable"] is not None and not s["converged"]
    extent = s["tolerance"] / TOL
    assert s["unstable"]["error"] > 10 * max(s["unstable"]["initial_error"], extent)
    assert s["stopped_early"].startswith("unstable") and s["final_time"] < 700
    assert s["delay_margin"]["steps"] < 8
    kinds = [e["kind"] for e in s["events"]]
    assert "unstable" in kinds and "preflight" in kinds
