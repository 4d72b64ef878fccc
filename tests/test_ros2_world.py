"""`rigidswarm world` (issue 26, point 3): simulated robots that speak only ROS 2.

- pure: the world's reading of a Twist inverts the agent's (`agent.robot.twist_of`): a unicycle
  world turns the agent's (v, ω) back into the look-ahead velocity it was made from, and the
  model then drives exactly (v, ω); the pose the world publishes gives the agent back the
  body's formation point;
- a real world process on a real router: a Twist from a plain Zenoh publisher (rosbags CDR)
  moves its robot at that velocity, the other robot stays, a robot without commands for the
  timeout stops; SIGTERM ends it cleanly (exit 0, tokens gone, report written);
- end to end: a scenario with ``[run] robots = "ros2"`` run by `rigidswarm run` flies the agents
  against the world it starts: converged, every process exits 0, recorded, summary.json's
  ``robots`` has each agent's pose source and commands and the world's count of them.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from rigidswarm.agent.robot import Drive, formation_point, twist_of
from rigidswarm.model.bodies import BodySpec, make_body
from rigidswarm.model.bodies.spec import Limits
from rigidswarm.model.formations import load_formation
from rigidswarm.orchestrator.commandlines import agent_argv, world_argv, world_start
from rigidswarm.orchestrator.compose import ComposeOptions, compose_spec
from rigidswarm.orchestrator.errors import UserError
from rigidswarm.orchestrator.recorder import rrd_contents, verify_rrd
from rigidswarm.orchestrator.scenario import ScenarioError, parse_scenario_text
from rigidswarm.orchestrator.world import WorldConfig, body_commands, body_poses
from rigidswarm.wire import keys
from rigidswarm.wire.keys import robot_topics
from rigidswarm.wire.ros2_cdr import PoseStamped
from rigidswarm.wire.ros2_node import discover
from rigidswarm.wire.session import ZenohOptions, open_session
from rigidswarm.wire.trust import (
    WORLD,
    agent_user,
    ros2_node_tokens,
    ros2_topic_keys,
    swarm_access_control,
    write_swarm_trust,
)
from tests.conftest import ROOT
from tests.test_ros2_robot import POSE, STORE, TWIST, ros2_key
from tests.test_run import run_command, write_scenario
from tests.test_trust import _allowed

zenoh = pytest.importorskip("zenoh")


def as_row(t) -> np.ndarray:
    return np.array([[*t.linear.xyz, *t.angular.xyz]])


@pytest.mark.parametrize("kind", ["single", "unicycle"])
def test_the_world_reads_the_agents_twist_back_into_the_velocity_it_came_from(kind) -> None:
    rng = np.random.default_rng(7)
    spec = BodySpec.default(kind).with_params(**({"lookahead": 0.3} if kind == "unicycle"
                                                 else {}))
    body = make_body(spec, 2)
    drive = Drive(lookahead=0.3 if kind == "unicycle" else None)
    for _ in range(30):
        state = body.initial_state(rng.normal(size=(1, 2)),
                                   rng.uniform(-3, 3, 1) if kind == "unicycle" else None)
        pos, q = body_poses(body, state)
        pose = PoseStamped.at(pos[0].tolist(), 0, orientation=q[0].tolist())
        z = formation_point(pose, 2, drive)
        np.testing.assert_allclose(z, body.position(state)[0], atol=1e-12)
        u = rng.normal(size=2)
        yaw = float(state[0, 2]) if kind == "unicycle" else 0.0
        twist = twist_of(tuple(u), yaw, drive)
        np.testing.assert_allclose(body_commands(body, state, as_row(twist))[0], u, atol=1e-12)
        dt = 0.05
        after = body.step(state, body_commands(body, state, as_row(twist)), dt, Limits()).state
        if kind == "unicycle":  # the model drives exactly the (v, ω) sent
            assert after[0, 3] == pytest.approx(twist.linear.x, abs=1e-12)
            assert after[0, 2] - state[0, 2] == pytest.approx(twist.angular.z * dt, abs=1e-12)
        else:
            np.testing.assert_allclose(after[0, :2], state[0, :2] + dt * u, atol=1e-12)


@pytest.mark.parametrize(("changes", "said"), [
    ({"body": BodySpec.default("double").with_params(damping=2.0)}, "velocity commands"),
    ({"positions": ()}, "N ≥ 1 rows"),
    ({"headings": (0.0,)}, "for unicycles"),
    ({"name": "9robot"}, "name"),
    ({"rate": 0.0}, "rate"),
])
def test_world_settings_that_cannot_run_are_refused(changes, said) -> None:
    with pytest.raises(ValueError, match=said):
        WorldConfig(**{"positions": ((0.0, 0.0), (1.0, 0.0)), **changes})


def test_a_world_process_moves_its_robots_by_twist_and_stops_them_without(procs, router,
                                                                         tmp_path) -> None:
    world = procs.spawn("rigidswarm.orchestrator.cli", "world", "--robots", "2", "--connect",
                        router, "--rate", "50", "--command-timeout", "0.4", "--report",
                        str(tmp_path / "world.json"), name="world")
    T = STORE.types
    v3 = T["geometry_msgs/msg/Vector3"]
    cmd = bytes(STORE.serialize_cdr(T[TWIST](linear=v3(0.5, -0.25, 0.0), angular=v3(0, 0, 0)),
                                    TWIST))
    with open_session(ZenohOptions(connect=(router,))) as s:
        subs = [s.declare_subscriber(ros2_key(f"/robot{i}/pose", POSE),
                                     zenoh.handlers.RingChannel(1)) for i in range(2)]
        pub = s.declare_publisher(ros2_key("/robot1/cmd_vel", TWIST))

        def pose(i: int, timeout: float = 60.0) -> tuple[int, np.ndarray]:
            deadline = time.monotonic() + timeout
            while (smp := subs[i].try_recv()) is None:
                assert time.monotonic() < deadline, procs.log("world")
                time.sleep(0.01)
            m = STORE.deserialize_cdr(smp.payload.to_bytes(), POSE)
            assert m.header.frame_id == "world" and m.pose.orientation.w == 1.0
            stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec  # exact, in ns
            return stamp, np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z])

        t_a, p_a = pose(1)
        np.testing.assert_allclose(p_a, [1.0, 0.0, 0.0])  # --robots: 1 m apart on x
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:  # 2 s of commands at 20 Hz
            pub.put(cmd)
            time.sleep(0.05)
        t_b, p_b = pose(1)
        moved = p_b - p_a
        assert np.linalg.norm(moved) > 0.5  # it moved about 1 m, along the command:
        assert moved[1] / moved[0] == pytest.approx(-0.5, rel=1e-6) and moved[2] == 0.0
        # no faster than commanded over the time between the stamps (the time each pose describes)
        assert np.linalg.norm(moved) <= math.hypot(0.5, 0.25) * (t_b - t_a) * 1e-9 + 1e-9
        time.sleep(1.0)  # past the command timeout: stopped
        t_c, p_c = pose(1)
        time.sleep(0.5)
        t_d, p_d = pose(1)
        assert t_d > t_c and np.array_equal(p_c, p_d)
        np.testing.assert_allclose(pose(0)[1], [0.0, 0.0, 0.0])  # never commanded
        nodes = {e.node_name for e in discover(s, 0, timeout=2.0) if e.endpoint is None}
        assert {"robot0", "robot1"} <= nodes
        world.send_signal(signal.SIGTERM)
        assert procs.wait_all([world], 20.0) == [0], procs.log("world")
        time.sleep(0.5)
        assert not {e.node_name for e in discover(s, 0, timeout=2.0)} & {"robot0", "robot1"}
    rep = json.loads((tmp_path / "world.json").read_text())
    assert rep["robots"] == 2 and rep["ticks"] > 0
    r0, r1 = rep["agents"]["0"], rep["agents"]["1"]
    assert r0["commands"] == 0 and r0["stopped_ticks"] == rep["ticks"]
    assert r1["commands"] >= 30 and not r1["command_drops"] and r1["stopped_ticks"] > 0
    assert (r1["pose_topic"], r1["command_topic"]) == ("/robot1/pose", "/robot1/cmd_vel")
    np.testing.assert_allclose(r1["pose"], p_d, atol=1e-12)
    closest = rep["closest_approach"]  # robot 1 only ever moved away from robot 0
    assert closest["pair"] == [0, 1] and closest["distance"] == pytest.approx(1.0, abs=1e-12)


ROBOTS = """
[formation]
shape = "xiao-6"
[run]
rate = 20
robots = "ros2"
"""


@pytest.mark.parametrize(("extra", "said"), [
    ('mode = "sync"\n', "async mode"),
    ('body = "quadrotor"\n', "take velocity commands"),
    ("dt = 0.5\n", "physical time"),
    ('robots = "ros1"\n', "robots"),
])
def test_robot_scenarios_that_cannot_fly_name_the_fix(extra, said) -> None:
    text = ROBOTS.replace('robots = "ros2"\n', "") if extra.startswith("robots") else ROBOTS
    with pytest.raises(ScenarioError, match=said):
        parse_scenario_text(text + extra)
    with pytest.raises(ScenarioError, match="holonomic robots only"):
        parse_scenario_text(ROBOTS + 'body = "unicycle"\n[safety]\nmin_distance = 0.1\n')


def test_a_robot_scenario_gives_agents_their_robot_and_the_world_their_start(tmp_path) -> None:
    sc = parse_scenario_text(ROBOTS + 'body = "unicycle"\nheadings = "random"\n')
    assert sc.run.dt == pytest.approx(1 / 20) and sc.run.robots == "ros2"
    argv = agent_argv(sc, 4)
    assert not any(a.startswith(("--initial", "--heading")) for a in argv)
    assert argv[argv.index("--pose-from") + 1] == "ros2:/robot4/pose"
    assert argv[argv.index("--command-to") + 1] == "ros2:/robot4/cmd_vel"
    start = world_start(sc)
    np.testing.assert_allclose(start["positions"], sc.initial_positions)
    assert start["headings"] == list(sc.run.headings)
    world = world_argv(sc, "s.json", launcher=("rigidswarm",), connect="tcp/h:1", report="w.json")
    assert world[:4] == ["rigidswarm", "world", "--positions", "s.json"]
    assert "unicycle" in world and "--connect" in world
    with pytest.raises(UserError, match="rigidswarm run"):
        compose_spec(sc, ComposeOptions(scenario_file="s.toml"))


FLEET = """
name = "{name}"
[formation]
shape = "xiao-6"
[run]
mode = "async"
rate = {rate}
gain = 8.0
duration = 20
seed = 2
spread = 0.3
robots = "ros2"
[record]
rrd = true
"""


def test_a_scenario_flies_the_agents_against_the_world_and_records_it(tmp_path) -> None:
    """``[run] robots = "ros2"``: `rigidswarm run` starts `rigidswarm world` and every agent
    with --pose-from / --command-to against it; the swarm converges on the robots' poses."""
    path, _ = write_scenario(tmp_path, FLEET, rate=20)
    out = tmp_path / "out"
    proc = run_command(path, out, timeout=400.0)
    summary = json.loads((out / "summary.json").read_text())
    assert proc.returncode == 0 and summary["converged"], proc.stderr[-3000:]
    assert summary["exits"]["world"] == 0 and all(
        summary["exits"][f"agent-{i}"] == 0 for i in range(6))
    robots, world = summary["robots"]["agents"], summary["robots"]["world"]
    for i in range(6):
        r, w = robots[str(i)], world["agents"][str(i)]
        assert (r["pose_from"], r["command_to"]) == (f"/robot{i}/pose", f"/robot{i}/cmd_vel")
        assert r["kind"] == "holonomic" and r["poses"] > 50 and r["pose_drops"] == 0
        assert r["commands"] > 50 and w["commands"] >= r["commands"] - 5  # heard by the world
        assert not w["command_drops"]
    # the agents' last frames are the robots' poses: the world's final poses are on target
    z = np.array([world["agents"][str(i)]["pose"][:2] for i in range(6)])
    target = load_formation("xiao-6").positions
    assert np.max(np.linalg.norm(z - target, axis=1)) < 5 * summary["tolerance"]
    ok, text = verify_rrd(out / "run.rrd")
    assert ok, text
    events = "\n".join(rrd_contents(out / "run.rrd").events)
    assert "fly the robots of `rigidswarm world`" in events
    for i in range(6):  # which agent flew which robot, and its pose age
        assert f"agent {i} flew /robot{i}/pose -> /robot{i}/cmd_vel" in events, events
    assert "pose age p50" in events
    rrd = rrd_contents(out / "run.rrd")  # the pose age of every robot as a time series
    doc = " ".join(t for row in rrd.column("/robots/agents", "TextDocument:text") for t in row)
    steps = rrd.rows["/swarm/agents"]
    for i in range(6):
        assert f"| {i} | `/robot{i}/pose` | `/robot{i}/cmd_vel` |" in doc, doc
        ages = np.array([r[0] for r in rrd.column(f"/robots/pose_age/{i}", "Scalars:scalars")
                         if r])
        assert len(ages) > steps // 2, (len(ages), steps)  # one per control period (wall time)
        assert np.all(np.isfinite(ages)) and np.all(ages >= 0.0)  # stamped before it was taken
        assert len(np.unique(ages)) > 1  # measured each period, not one value repeated


def test_a_robot_run_under_trust_converges_with_each_agent_on_its_own_robot(tmp_path) -> None:
    """``rigidswarm run --trust`` with ``[run] robots``: the world logs in as ``world`` and the
    router's access control (default deny) lets each agent read only its robot's pose and
    command only that robot (`wire.trust`), and the swarm still converges."""
    path, name = write_scenario(tmp_path, FLEET.replace("[record]\nrrd = true\n", ""), rate=20)
    write_swarm_trust(tmp_path / "trust", name, 6)
    out = tmp_path / "out"
    proc = run_command(path, out, timeout=400.0, extra=("--trust", str(tmp_path / "trust")))
    summary = json.loads((out / "summary.json").read_text())
    assert proc.returncode == 0 and summary["converged"], proc.stderr[-3000:]
    assert summary["exits"]["world"] == 0
    world = summary["robots"]["world"]["agents"]
    for i in range(6):
        r = summary["robots"]["agents"][str(i)]
        assert r["poses"] > 50 and r["commands"] > 50 and world[str(i)]["commands"] > 50


LATENT_SHARE = 0.8  # of d_s, what the filter keeps between robots over ROS 2 (latency)


def test_holonomic_robots_fly_through_the_safety_filter(tmp_path) -> None:
    """``[safety]`` with ``[run] robots``: every agent, leaders too (they drive to their
    targets), filters its commanded velocity (a holonomic robot is a single integrator) at its
    robot's pose, against the others' frames;
    from a bunched start (a 3 x 2 grid 0.4 apart) a sensed robot changed some commands, no two
    robots came closer than `LATENT_SHARE` of d_s = 0.15 (the world's own closest approach:
    the filter acts on data tens of ms old), and the swarm converges."""
    grid = "[[0, 0], [0.4, 0], [0.8, 0], [0, 0.4], [0.4, 0.4], [0.8, 0.4]]"
    text = FLEET.replace("spread = 0.3\n", f"initial = {grid}\n").replace(
        "duration = 20", "duration = 30").replace("[record]\nrrd = true\n", "")
    path, _ = write_scenario(tmp_path, text + "[safety]\nmin_distance = 0.15\n", rate=20)
    out = tmp_path / "out"
    proc = run_command(path, out, timeout=400.0)
    summary = json.loads((out / "summary.json").read_text())
    assert proc.returncode == 0 and summary["converged"], proc.stderr[-3000:]
    # The robots' own closest approach (every world tick). The filter acts on poses and
    # frames 15-90 ms old: at the start's ~1.3 m/s a pair can come that much inside d_s. The
    # robots kept 0.168-0.195 on a quiet machine and 0.134 once at load 5 (docs/safety.md).
    physical = summary["robots"]["world"]["closest_approach"]
    assert physical["distance"] >= LATENT_SHARE * 0.15, (physical, summary["closest_approach"])
    # frames paired by step were sampled up to a tick's jitter apart (20 ms: 2.6 cm more)
    assert summary["closest_approach"]["distance"] >= LATENT_SHARE * 0.15 - 0.026, (
        summary["closest_approach"], physical)
    agents = summary["safety"]["agents"]
    assert all(agents[str(i)]["filtered"] > 50 for i in range(6)), agents
    assert sum(agents[str(i)]["changed"] for i in range(6)) > 0, agents
    assert all(summary["robots"]["agents"][str(i)]["commands"] > 50 for i in range(6))


def test_robots_ros2_keys_are_each_members_own() -> None:
    acl = swarm_access_control("s", 3)
    for i in range(3):
        pose, command = (ros2_topic_keys(t) for t in robot_topics(i))
        put = _allowed(acl, agent_user(i), "put", "ingress")
        own_pose = ros2_topic_keys(keys.agent_pose_topic("s", i))  # --ros2-pose
        assert command in put and own_pose in put
        assert not any("robot" in k or "agent" in k for k in put - {command, own_pose})
        assert pose in _allowed(acl, agent_user(i), "declare_subscriber", "ingress")
        tokens = _allowed(acl, agent_user(i), "liveliness_token", "ingress")
        assert tokens == {keys.alive("s", i), ros2_node_tokens(f"agent{i}")}
    world_put = _allowed(acl, WORLD, "put", "ingress")
    assert world_put == {ros2_topic_keys(robot_topics(i)[0]) for i in range(3)}
    assert _allowed(acl, WORLD, "declare_subscriber", "ingress") == {
        ros2_topic_keys(robot_topics(i)[1]) for i in range(3)}
    for user in ("designer", "recorder"):  # nobody else speaks to the robots
        assert not any("robot" in k for k in _allowed(acl, user, "put", "ingress"))


@pytest.mark.slow
def test_the_ros2_world_example_converges_and_tracks_the_maneuver(tmp_path) -> None:
    """examples/ros2-world.toml as a user runs it: six unicycle robots of the world, random
    headings, 50 s of physical time with a maneuver."""
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "rigidswarm.orchestrator.cli", "run",
         str(ROOT / "examples" / "ros2-world.toml"), "--out", str(out), "--no-progress"],
        cwd=ROOT, capture_output=True, text=True, timeout=600)
    summary = json.loads((out / "summary.json").read_text())
    assert proc.returncode == 0 and summary["converged"], proc.stderr[-3000:]
    agents = summary["bodies"]["agents"]
    assert all(agents[str(i)]["final_error_m"] < summary["tolerance"] for i in range(6))
    robots = summary["robots"]["agents"]
    assert all(robots[str(i)]["kind"] == "unicycle" for i in range(6))
    world = summary["robots"]["world"]["agents"]
    assert any(world[str(i)]["saturated_ticks"] for i in range(6))  # 0.22 m/s, 2.84 rad/s
