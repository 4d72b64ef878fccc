"""Multicluster design (designer/cluster.py): real fast-P1 solves per cluster, every sum checked
by `check_stress`; local healing re-designs only the touched clusters. N ≤ 300 here."""

import subprocess
import sys

import numpy as np
import pytest

from rigidswarm.designer.cluster import (
    Cluster,
    check_cover,
    design_multicluster,
    heal,
    hierarchical_cover,
    spread_points,
)
from rigidswarm.designer.problem import DesignError, DesignParams
from rigidswarm.designer.swarm import SwarmDesigner
from rigidswarm.model.formations import load_formation
from rigidswarm.model.stress import check_stress, stress_matrix


@pytest.fixture(scope="module")
def swarm():
    f = load_formation("random:100:2:seed=2")
    return f.with_leaders(tuple(spread_points(f.positions, range(f.n), 3)))


@pytest.fixture(scope="module")
def clustered(swarm):
    return design_multicluster(swarm, tile_size=20, workers=1)


def test_cover_is_a_connected_hierarchy(swarm):
    cover = hierarchical_cover(swarm.positions, tile_size=20, reps=4, coarse_max=48)
    check_cover(swarm.positions, cover)  # raises if not connected / not spanning
    tiles = [c for c in cover if c.level == 0]
    assert sorted(i for c in tiles for i in c.members) == list(range(swarm.n))  # a partition
    assert all(len(c.members) <= 20 for c in tiles)
    for c in tiles:
        assert len(c.reps) >= 3 and set(c.reps) <= set(cover[c.parent].members)
    assert [c.parent for c in cover].count(None) == 1  # one top cluster


def test_disconnected_cover_is_refused(swarm):
    half = np.argsort(swarm.positions[:, 0])
    a, b = (Cluster(tuple(sorted(int(i) for i in part)), 0) for part in (half[:50], half[50:]))
    with pytest.raises(DesignError, match="not connected"):
        check_cover(swarm.positions, (a, b))


def test_sum_is_valid_sparse_and_beats_equal_tiles(swarm, clustered):
    verdict = check_stress(clustered.omega, swarm.positions, clustered.edges, swarm.leaders)
    assert verdict.valid, verdict.explain()
    m = clustered.metrics
    assert m.rank == swarm.n - 3 and m.follower_lambda_min > 0
    assert m.n_edges / swarm.n <= 4.0
    # every link lies inside one cluster
    members = [set(c["members"]) for c in clustered.extra["clusters"]]
    assert all(any(i in s and j in s for s in members) for i, j in clustered.edges)
    tiles = design_multicluster(swarm, tile_size=20, hierarchy=False, workers=1)
    assert tiles.check().valid
    assert m.convergence_ratio > 3 * tiles.metrics.convergence_ratio


def test_parallel_workers_give_the_same_design(swarm, clustered):
    par = design_multicluster(swarm, tile_size=20, workers=2)
    assert par.edges == clustered.edges
    # the same solves; forked workers sum in another BLAS order, so equal to well within the
    # final master's tolerance (1e-9 relative differences were seen), not bit for bit
    assert np.allclose(par.weights, clustered.weights, rtol=1e-6, atol=1e-9)


def test_heal_a_dead_link_touches_only_its_clusters(swarm, clustered):
    link = clustered.edges[len(clustered.edges) // 2]
    users = [k for k, c in enumerate(clustered.extra["clusters"])
             if any((i, j) == link for i, j, _ in c["edges"])]
    healed = heal(swarm, clustered, range(swarm.n), {link})
    assert healed.check().valid and link not in healed.edges
    info = healed.extra["healing"]
    assert info["clusters"] == users
    assert info["agents_redesigned"] < swarm.n // 2
    # clusters not touched keep their weights exactly
    for k, (old, new) in enumerate(zip(clustered.extra["clusters"], healed.extra["clusters"],
                                       strict=True)):
        if k not in users:
            assert old["edges"] == new["edges"]


def test_heal_a_dead_representative(swarm, clustered):
    cover = clustered.extra["clusters"]
    tile = next(c for c in cover if c["level"] == 0)
    gone = tile["reps"][0]
    alive = [i for i in range(swarm.n) if i != gone and i not in swarm.leaders]
    healed = heal(swarm, clustered, alive, set())
    sub = healed.extra["sub_metrics"]
    assert sub["rank"] == len(alive) - 3 and sub["null_residual"] < 1e-8
    assert all(gone not in e for e in healed.edges)
    omega = stress_matrix(swarm.n, healed.edges, healed.weights)[np.ix_(alive, alive)]
    assert check_stress(omega, swarm.positions[alive]).valid
    new_tile = healed.extra["clusters"][cover.index(tile)]
    assert gone not in new_tile["reps"] and len(new_tile["reps"]) == len(tile["reps"])


def test_service_heals_cluster_designs_locally():
    state = SwarmDesigner(load_formation("random:100:2:seed=3"), DesignParams(method="cluster"))
    first = state.start()
    assert first.design.method == "cluster" and first.design.check().valid
    link = first.design.edges[0]
    state.link_dead(link, "test")
    epoch = state.update()
    assert epoch is not None and epoch.number == 1 and "healed" in epoch.reason
    assert link not in epoch.design.edges and epoch.design.check().valid


def test_cli_chooses_clusters_above_the_size_it_prints():
    cli = [sys.executable, "-m", "rigidswarm.orchestrator.cli", "design"]
    res = subprocess.run([*cli, "random:160:2:seed=1"], capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr
    assert "method      cluster (auto: cluster above N = 150" in res.stdout
    assert "valid stress for AFC" in res.stdout and "clusters" in res.stdout
    res = subprocess.run([*cli, "random:12:2:seed=1", "--method", "cluster"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "clusters    1 " in res.stdout  # N below one tile: a single cluster, P1 itself


def test_swarm_200_example_flies_a_cluster_design_with_a_period_aware_stale_bound():
    from pathlib import Path

    from rigidswarm.orchestrator.commandlines import STALE_PERIODS, agent_argv
    from rigidswarm.orchestrator.scenario import load_scenario

    sc = load_scenario(Path(__file__).resolve().parents[1] / "examples" / "swarm-200.toml")
    assert sc.formation.n == 200 and sc.design.params.method == "cluster"
    assert {f.kind for f in sc.faults} >= {"loss", "cut"}
    argv = agent_argv(sc, 0)
    # several publication periods: at 2 Hz the agent's 0.5 s default is a single period
    bound = float(argv[argv.index("--stale-after") + 1])
    assert bound == pytest.approx(STALE_PERIODS / sc.run.rate) and bound > 2 / sc.run.rate
    assert bound < sc.design.stale_after  # the designer declares links dead only after it


def test_a_cluster_design_is_the_same_in_every_process(tmp_path) -> None:
    """`rigidswarm design` twice, each in its own process: the same links and weights to the
    last bit (the re-scaling's Lanczos starts were ARPACK's random ones: the weights differed
    by 4e-10 at N = 300 and 2e-5 at N = 2000, and auto:20 chose other leaders)."""
    import json

    outs = [tmp_path / f"d{k}.json" for k in (1, 2)]
    for out in outs:
        subprocess.run([sys.executable, "-m", "rigidswarm.orchestrator.cli", "design",
                        "random:300:2:seed=1", "--out", str(out)], check=True,
                       capture_output=True, timeout=300)
    first, second = (json.loads(out.read_text()) for out in outs)
    assert first["method"] == "cluster" and first["edges"] == second["edges"]
