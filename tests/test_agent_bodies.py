"""Agents with bodies (issue 25, step 2): real agent processes over a real Zenoh router.

- sync lockstep agents of each body (double, unicycle, quadrotor) end where `simulate_bodies`
  ends, to round-off, with the same saturation fractions (zhao-7, leaders on a maneuver);
- an async double-integrator swarm converges, its frames carry the velocity, and frames whose
  velocity is malformed (NaN, wrong length) or missing are dropped and counted;
- the pos frame's optional vel/pvel/att round-trip, and malformed ones are rejected with a
  reason (pure);
- bad body flags are one line, exit 2; a scenario's [run].body / [body] errors name the fix;
- `rigidswarm run` of a body scenario: a body unstable on the design is refused before the
  agents start; a quadrotor run records each agent's attitude transform and reports
  per-agent saturation and final error in metres.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from rigidswarm.designer.p1 import design_sparse_stress
from rigidswarm.model.bodies.arguments import add_body_arguments, body_from_args
from rigidswarm.model.bodies.simulate import simulate_bodies
from rigidswarm.model.formations import load_formation
from rigidswarm.model.maneuver import Maneuver
from rigidswarm.orchestrator.recorder import rrd_contents, verify_rrd
from rigidswarm.orchestrator.scenario import ScenarioError, parse_scenario_text
from rigidswarm.wire import keys
from rigidswarm.wire.codec import WireError, pack
from rigidswarm.wire.messages import Position, PositionDecoder
from rigidswarm.wire.report import AgentReport
from rigidswarm.wire.session import ZenohOptions, open_session
from tests.conftest import ROOT, Processes, free_port
from tests.test_run import processes_of, write_scenario


@pytest.fixture(scope="module")
def designs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple]:
    out = {}
    root = tmp_path_factory.mktemp("designs")
    for name, leaders in (("xiao-6", [0, 1, 2]), ("zhao-7", [0, 1, 2])):
        d = design_sparse_stress(load_formation(name, leaders=leaders))
        path = root / f"{name}.json"
        path.write_text(d.to_json())
        out[name] = (d, path)
    return out


def spawn(procs: Processes, endpoint: str, swarm: str, tmp: Path, z0: np.ndarray,
          *args: str) -> list[subprocess.Popen]:
    return [procs.spawn("rigidswarm.agent", "--swarm", swarm, "--id", str(i), "--connect",
                        endpoint, "--report", str(tmp / f"report-{i}.json"),
                        "--initial=" + ",".join(map(repr, z0[i].tolist())), *args,
                        name=f"agent-{i}") for i in range(len(z0))]


def finish(procs: Processes, agents: list[subprocess.Popen], tmp: Path,
           timeout: float = 90.0) -> list[AgentReport]:
    codes = procs.wait_all(agents, timeout)
    logs = "\n".join(procs.log(f"agent-{i}")[-400:] for i in range(len(agents)))
    assert codes == [0] * len(agents), f"agent exit codes {codes}\n{logs}"
    return [AgentReport.load(tmp / f"report-{i}.json") for i in range(len(agents))]


def spec_of(flags: list[str]):
    p = argparse.ArgumentParser()
    add_body_arguments(p)
    return body_from_args(p.parse_args(flags))


@pytest.mark.parametrize("flags", [
    ["--body", "double", "--max-speed", "0.3"],
    ["--body", "unicycle", "--max-speed", "0.1"],
    ["--body", "quadrotor", "--max-speed", "0.5"],
], ids=lambda f: f[1])
def test_sync_body_agents_end_where_simulate_bodies_ends(designs, procs, router, tmp_path,
                                                         flags) -> None:
    design, path = designs["zhao-7"]
    n, steps, dt = design.formation.n, 40, 0.1
    maneuver = Maneuver.translation([0.5, 0.0], duration=2.0, start=1.0)
    (tmp_path / "man.json").write_text(json.dumps(maneuver.to_dict()))
    z0 = design.formation.positions + 0.5 * np.random.default_rng(0).standard_normal((n, 2))
    agents = spawn(procs, router, f"sync-{flags[1]}", tmp_path, z0, "--weights", str(path),
                   "--maneuver", str(tmp_path / "man.json"), "--mode", "sync", "--rate", "0",
                   "--dt", str(dt), "--steps", str(steps), *flags)
    reports = finish(procs, agents, tmp_path)
    ref = simulate_bodies(design.omega, z0, steps, dt, spec_of(flags), leaders=[0, 1, 2],
                          maneuver=maneuver, positions=design.formation.positions)
    z = np.array([r.position for r in reports])
    assert np.max(np.abs(z - ref.trajectory.z[-1])) < 1e-9
    assert np.max(np.abs(z - z0)) > 0.1  # it moved
    np.testing.assert_allclose(np.array([r.body_state for r in reports]), ref.states[-1],
                               atol=1e-9)
    followers = [r.saturated_fraction for r in reports[3:]]
    np.testing.assert_allclose(followers, ref.saturated[3:], atol=1e-12)
    assert all(r.saturated_fraction is None for r in reports[:3])  # leaders are placed
    assert all(r.body == flags[1] and not r.drops for r in reports)


def _frame(target: int, **fields) -> bytes:
    body = {"id": target, "seq": 10**6, "t": time.time(), "epoch": 0, "p": [0.0, 0.0],
            "k": 10**6, "inc": 1}
    body.update(fields)
    return pack("pos", body)


def test_async_double_integrators_converge_with_velocities_on_the_wire(designs, procs, router,
                                                                       tmp_path) -> None:
    # With leaders: a leaderless swarm of double integrators keeps the affine velocity that
    # asynchronous ticks and the limits give it (ker Ω moves at constant velocity), leaders
    # hold P in place, so the followers' distance to P is the error.
    design, path = designs["xiao-6"]  # λ(Ω_ff) decays at 0.79/s at gain 32 (zhao-7: 0.30 at 8)
    n, swarm, target, rounds = design.formation.n, "double-async", 3, 5
    z0 = design.formation.positions + 0.5 * np.random.default_rng(1).standard_normal((n, 2))
    agents = spawn(procs, router, swarm, tmp_path, z0, "--weights", str(path), "--rate", "50",
                   "--gain", "32", "--duration", "12", "--body", "double", "--max-speed", "0.1")
    bad = {"non_finite": _frame(target, vel=[math.nan, 0.0]),
           "dimension": _frame(target, vel=[0.0, 0.0, 0.0])}
    no_velocity = _frame(target)  # a point agent's frame: valid, useless to a double
    with open_session(ZenohOptions(connect=(router,))) as s:
        sub = s.declare_subscriber(keys.pos_all(swarm), zenoh.handlers.RingChannel(1024))
        deadline, heard = time.monotonic() + 30, {}
        while len(heard) < n and time.monotonic() < deadline:  # every agent subscribed
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.005)
                continue
            heard[keys.last_id(str(sample.key_expr))] = Position.decode(sample.payload.to_bytes())
        assert sorted(heard) == list(range(n)), f"only {sorted(heard)} published"
        assert all(f.velocity is not None and len(f.velocity) == 2 and f.attitude is None
                   for f in heard.values())
        for _ in range(rounds):
            for data in (*bad.values(), no_velocity):
                s.put(keys.pos(swarm, target), data)
            time.sleep(0.05)
        reports = finish(procs, agents, tmp_path)
    listeners = [i for i in range(n) if target in reports[i].links]
    assert listeners
    for i, r in enumerate(reports):
        expected = rounds if i in listeners else 0
        assert r.drops.get("non_finite", 0) == expected, (i, r.drops)
        assert r.drops.get("dimension", 0) == 2 * expected, (i, r.drops)  # wrong length, none
    z = np.array([r.position for r in reports])
    err0, err = (np.linalg.norm(x[3:] - design.formation.positions[3:]) for x in (z0, z))
    assert err < 1e-3 * err0, (err0, err)
    assert any(r.saturated_fraction for r in reports[3:])  # 0.1 m/s: the first seconds
    assert all(r.saturated_fraction < 0.5 for r in reports[3:])


def test_a_body_agent_flies_without_scipy(designs, router, tmp_path) -> None:
    """The body's stability check reaches `model.simulator`, whose sparse paths load scipy
    (pyproject's import contract ignores that edge): an agent's Ω is dense, scipy stays out."""
    report = tmp_path / "r.json"
    code = (
        "import sys\nfrom rigidswarm.agent.__main__ import cli\n"
        f"rc = cli(['--swarm', 'noscipy', '--id', '3', '--connect', {router!r}, '--weights', "
        f"{str(designs['xiao-6'][1])!r}, '--steps', '5', '--start-wait', '0.1', '--rate', '50', "
        f"'--body', 'double', '--initial=0.5,0.5', '--report', {str(report)!r}])\n"
        "print('rc', rc, 'scipy', 'scipy' in sys.modules, 'numpy', 'numpy' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert "rc 0 scipy False numpy True" in out.stdout, out.stdout + out.stderr
    rep = AgentReport.load(report)
    assert rep.body == "double" and rep.step == 5 and len(rep.body_state) == 4


def test_body_fields_round_trip_and_malformed_ones_are_rejected() -> None:
    m = Position(3, 9, 1.5, 0, (0.5, -1.0), 4, (0.4, -1.0), 7, velocity=(0.1, 0.2),
                 prev_velocity=(0.0, 0.1), attitude=(math.cos(0.3), 0.0, 0.0, math.sin(0.3)))
    data = m.encode()
    decoder = PositionDecoder()
    assert Position.decode(data) == m == decoder.decode(data) == decoder.decode(data)
    plain = Position(3, 9, 1.5, 0, (0.5, -1.0), 4, inc=7)
    assert decoder.decode(plain.encode()) == plain and decoder.decode(data) == m
    for fields, reason in (({"vel": [0.1]}, "dimension"), ({"vel": [math.inf, 0.0]}, "non_finite"),
                           ({"vel": "fast"}, "schema"), ({"pvel": [0.0, 0.0]}, "schema"),
                           ({"att": [1.0, 0.0, 0.0]}, "schema"),
                           ({"att": [0.5, 0.0, 0.0, 0.0]}, "schema"),
                           ({"att": [math.nan, 0.0, 0.0, 1.0]}, "non_finite")):
        with pytest.raises(WireError) as exc:
            PositionDecoder().decode(_frame(3, **fields), dim=2)
        assert exc.value.reason == reason, fields


def test_an_epoch_without_an_agent_is_judged_on_its_members() -> None:
    """An epoch that leaves agent 7 out (killed: no links) keeps its index: its zero row was a
    zero mode of Ω_ff, from which a double integrator's damping was chosen (math domain error
    in every agent of a new user's run when the killed leader's epoch came)."""
    from rigidswarm.agent.body import BodyDriver, body_problem
    from rigidswarm.model.bodies import BodySpec
    from rigidswarm.wire.messages import Weights

    design = design_sparse_stress(load_formation("zhao-7", leaders=[0, 1, 2]))
    w = Weights.from_design_dict(design.to_dict())
    eight = Weights(w.epoch, 8, w.dim, w.edges, w.leaders, (*w.positions, (9.0, 9.0)))
    assert eight.members == tuple(range(7))
    for kind in ("double", "single", "quadrotor"):
        spec = BodySpec.default(kind)
        assert body_problem(spec, eight, 1.0, 0.05) == body_problem(spec, w, 1.0, 0.05), kind
    assert body_problem(BodySpec.default("double"), eight, 1.0, 0.05) is None
    driver, alone = BodyDriver(BodySpec.default("double"), 2), BodyDriver(BodySpec.default("double"), 2)
    driver.epoch(eight, 1.0)
    alone.epoch(w, 1.0)
    assert driver.model.damping == pytest.approx(alone.model.damping) and driver.model.damping > 0
    forged = Weights(w.epoch, 7, w.dim, tuple((i, j, 0.0 if 6 in (i, j) else x)
                                             for i, j, x in w.edges), w.leaders, w.positions)
    problem = body_problem(BodySpec.default("double"), forged, 1.0, 0.05)
    assert "not positive definite" in problem  # follower 6 unlinked: dropped, no crash


@pytest.mark.parametrize(("args", "message"), [
    (["--body", "unicycle", "--weights", "{zhao}", "--heading", "nan"], "heading nan"),
    (["--body", "double", "--body-param", "dampign=2"], "no parameter dampign"),
    (["--body", "double", "--max-turn-rate", "1"], "max_turn_rate limits a heading"),
    (["--body", "quadrotor", "--max-speed", "fast"], "give a number"),
    (["--heading", "1"], "for --body unicycle"),
    (["--body", "double", "--body-param", "damping=0.01", "--weights", "{zhao}", "--gain", "10",
      "--dt", "0.5", "--mode", "sync"], "needs dt <"),
])
def test_bad_body_flags_fail_with_a_clear_line(designs, args, message) -> None:
    args = [a.replace("{zhao}", str(designs["zhao-7"][1])) for a in args]
    out = subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", "agent", "--swarm",
                          "s", "--id", "3", *args, "--connect", f"tcp/127.0.0.1:{free_port()}",
                          "--wait-router", "0"], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2, out.stderr
    assert message in out.stderr and "Traceback" not in out.stderr, out.stderr


BODY_BASE = '[formation]\nshape = "xiao-6"\n[run]\nrate = 20\n'


@pytest.mark.parametrize(("extra", "message"), [
    ('body = "double"\n[body]\ndampign = 2\n', "[body]: unknown key 'dampign'; did you mean "
                                                "'damping'?"),
    ('body = "tank"\n', "[run].body: 'tank' is not allowed; choose one of single, double"),
    ('[body]\nmax_speed = 1\n', "[run].body is not set; add body = "),
    ('body = "double"\ndt = 0.5\n', "remove dt (it is 1/rate with a double body)"),
    ('body = "double"\n[body]\nmax_turn_rate = 1\n', "unknown key 'max_turn_rate'"),
    ('body = "unicycle"\n[body]\nmax_speed = -1\n', "max_speed = -1.0 must be > 0"),
    ('body = "double"\nheadings = "random"\n', "random headings are for unicycles"),
])
def test_a_bad_body_in_a_scenario_is_a_clear_error(extra, message) -> None:
    with pytest.raises(ScenarioError) as exc:
        parse_scenario_text(BODY_BASE + extra)
    assert message in str(exc.value), exc.value


def test_a_body_scenario_passes_its_body_to_every_agent() -> None:
    from rigidswarm.orchestrator.commandlines import agent_argv

    sc = parse_scenario_text(BODY_BASE + 'body = "unicycle"\nheadings = "random"\n'
                             '[body]\nmax_speed = "none"\nlookahead = 0.2\n')
    assert sc.run.dt == pytest.approx(0.05) and sc.run.body.limits.max_speed is None
    argv = agent_argv(sc, 4)
    p = argparse.ArgumentParser()
    add_body_arguments(p)
    p.add_argument("--heading", type=float)
    args, _ = p.parse_known_args(argv)
    assert body_from_args(args) == sc.run.body
    assert args.heading == pytest.approx(sc.run.headings[4])


def run_command(path: Path, out: Path, timeout: float = 150.0) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(path), "--out", str(out),
         "--no-progress"], cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert not processes_of(path.stem), "processes left behind"
    return proc


def test_a_body_unstable_on_the_design_is_refused_before_the_agents_start(tmp_path) -> None:
    path, _ = write_scenario(tmp_path, 'name = "{name}"\n' + BODY_BASE.replace("20", "{rate}")
                             + 'gain = 50\nbody = "double"\nduration = 5\n[body]\ndamping = 40\n',
                             rate=5)
    proc = run_command(path, tmp_path / "out")
    assert proc.returncode == 2, proc.stderr[-2000:]
    last = proc.stderr.strip().splitlines()[-1]
    assert "[run].body = 'double'" in last and "needs dt <" in last and "raise [run].rate" in last
    assert not list((tmp_path / "out" / "agents").glob("agent-*.json"))


QUADROTORS = """name = "{name}"
[formation]
shape = "xiao-6"
[run]
rate = {rate}
gain = 16.0
duration = 12
seed = 2
spread = 0.3
body = "quadrotor"
[body]
max_speed = 1.0
"""


def test_a_quadrotor_run_records_attitudes_and_reports_saturation_in_metres(tmp_path) -> None:
    path, _ = write_scenario(tmp_path, QUADROTORS, rate=20)
    out = tmp_path / "out"
    proc = run_command(path, out)
    summary = json.loads((out / "summary.json").read_text())
    assert proc.returncode == 0 and summary["converged"], proc.stderr[-2000:]
    bodies = summary["bodies"]
    assert bodies["body"]["kind"] == "quadrotor" and bodies["body"]["limits"]["max_speed"] == 1.0
    agents = bodies["agents"]
    assert sorted(agents) == [str(i) for i in range(6)]
    leaders = load_formation("xiao-6").leaders
    for i, a in agents.items():
        assert (a["saturated_fraction"] is None) == (int(i) in leaders)
        assert 0 <= a["final_error_m"] < summary["tolerance"]
    assert any(a["saturated_fraction"] for a in agents.values())  # spread 0.3 m at gain 16
    ok, text = verify_rrd(out / "run.rrd")
    assert ok, text
    rrd = rrd_contents(out / "run.rrd")
    for i in range(6):
        quats = rrd.column(f"/swarm/bodies/{i}", "Transform3D:quaternion")
        assert len(quats) > 20, sorted(rrd.rows)
        q = np.array([row[0] for row in quats if row], dtype=float)
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5)
    follower = np.array([r[0] for r in rrd.column("/swarm/bodies/4", "Transform3D:quaternion")
                         if r], dtype=float)
    assert np.max(np.abs(follower[:, :3])) > 1e-3  # it tilted to fly (x, y, z of xyzw)


@pytest.mark.slow
def test_the_unicycles_example_flies_and_records_headings(tmp_path) -> None:
    """examples/unicycles.toml as a user runs it (50 s of physical time, random headings)."""
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "rigidswarm.orchestrator.cli", "run",
         str(ROOT / "examples" / "unicycles.toml"), "--out", str(out), "--no-progress"],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    summary = json.loads((out / "summary.json").read_text())
    assert proc.returncode == 0 and summary["converged"], proc.stderr[-2000:]
    agents = summary["bodies"]["agents"]
    assert all(agents[str(i)]["final_error_m"] < summary["tolerance"] for i in range(6))
    assert all(agents[str(i)]["saturated_fraction"] > 0 for i in (3, 4, 5))  # 0.22 m/s
    rrd = rrd_contents(out / "run.rrd")
    arrows = rrd.column("/swarm/headings", "Arrows2D:vectors")
    assert len(arrows) > 100 and max(len(a) for a in arrows) == 6
    first = np.array(arrows[0], dtype=float)
    assert np.ptp(np.arctan2(first[:, 1], first[:, 0])) > 0.5  # random headings at the start
