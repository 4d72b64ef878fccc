"""Minimal-change healing on real SDPs: a cut keeps every surviving link and changes few, the
exhaustive oracle bounds the symmetric case, lost leaders are replaced by promoted followers,
and the scenario chooses the re-design mode."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from rigidswarm.designer.healing import (
    DIRECT_MAX_DIM,
    HEAL_RATE_SHARE,
    fewest_additions_exhaustive,
    heal_design,
    heal_or_scratch,
    plan_heal,
    rate_reference,
    support_rate,
)
from rigidswarm.designer.problem import DesignError, DesignParams
from rigidswarm.designer.swarm import SwarmDesigner, design_over
from rigidswarm.model.formations import load_formation
from rigidswarm.orchestrator.scenario import ScenarioError, parse_scenario_text

PARAMS = DesignParams()


def test_generic_cuts_keep_every_surviving_link_and_change_few() -> None:
    form = load_formation("random:12:2")
    base = design_over(form, range(form.n), set(), PARAMS)
    changed = []
    for cut in base.edges[::4]:
        healed = heal_design(form, range(form.n), {cut}, base.edges, PARAMS)
        assert healed.check().valid, cut
        assert set(base.edges) - {cut} <= set(healed.edges)  # nothing surviving is removed
        assert cut not in healed.edges and healed.extra["removed"] == [list(cut)]
        changed.append(len(set(healed.edges) ^ (set(base.edges) - {cut})))
        assert healed.metrics.convergence_ratio >= HEAL_RATE_SHARE * PARAMS.gamma / PARAMS.beta \
            - 1e-6
    assert np.median(changed) == 0 and max(changed) <= 6


def test_symmetric_cut_adds_links_the_oracle_says_are_needed() -> None:
    form = load_formation("polygon-10")
    base = design_over(form, range(form.n), set(), PARAMS)
    cut = (0, 1)  # a perimeter link of the regular polygon
    assert cut in base.edges
    kept = sorted(set(base.edges) - {cut})
    assert support_rate(form.positions, kept).ratio == 0.0  # re-weighting alone cannot heal
    healed = heal_design(form, range(form.n), {cut}, base.edges, PARAMS)
    added = [tuple(e) for e in healed.extra["added"]]
    assert healed.check().valid and healed.extra["strategy"].startswith("add links")
    assert set(kept) <= set(healed.edges)
    others = [(i, j) for i in range(10) for j in range(i + 1, 10)
              if (i, j) not in base.edges]
    floor = HEAL_RATE_SHARE * PARAMS.gamma / PARAMS.beta
    # No set of 2 new links heals (the exhaustive oracle), so at least 3 are needed; and no
    # added link can go: the heal is a minimum among the sets within its own.
    assert fewest_additions_exhaustive(form.positions, kept, others, floor, 2) is None
    assert len(added) == 3
    assert support_rate(form.positions, healed.edges).ratio >= floor
    for a in added:
        assert support_rate(form.positions, [*kept, *(b for b in added if b != a)]).ratio < floor


def test_the_cut_that_added_seven_links_now_adds_few() -> None:
    """random:20:2, cut 1-10: re-weighting reaches only λ_{D+2}/λ_max = 0.022; the costed P1 at
    P1's own α added 7 links after pruning (its ψᵀω term pays for links), at a share of it 2."""
    form = load_formation("random:20:2")
    base = design_over(form, range(form.n), set(), PARAMS)
    assert (1, 10) in base.edges
    healed = heal_design(form, range(form.n), {(1, 10)}, base.edges, PARAMS)
    assert healed.check().valid and healed.extra["strategy"].startswith("add links")
    assert 1 <= len(healed.extra["added"]) <= 3 and healed.extra["removed"] == [[1, 10]]
    assert healed.extra["sub_metrics"]["convergence_ratio"] >= \
        HEAL_RATE_SHARE * PARAMS.gamma / PARAMS.beta


def test_rate_sdp_on_the_interior_point_path_matches_cvxpy() -> None:
    """support_rate (rank-one IPM above DIRECT_MAX_DIM) against
    `designer.p1.maximise_rate_on_support` (cvxpy + Clarabel) on surviving supports of a 2-D
    and a 3-D formation: the same optimal rate."""
    from rigidswarm.designer.p1 import maximise_rate_on_support
    from rigidswarm.designer.problem import p1_data
    from rigidswarm.model.stress import check_stress, stress_matrix

    for spec in ("random:20:2", "random:20:3"):
        form = load_formation(spec)
        assert form.n - form.dim - 1 > DIRECT_MAX_DIM  # the IPM path
        base = design_over(form, range(form.n), set(), PARAMS)
        for cut in base.edges[:3]:
            kept = [e for e in base.edges if e != cut]
            ipm = support_rate(form.positions, kept).ratio
            w = maximise_rate_on_support(p1_data(form.positions, kept), beta=1.0)
            ref = 0.0
            if w is not None:
                v = check_stress(stress_matrix(form.n, kept, w), form.positions, kept)
                ref = v.metrics.convergence_ratio if v.valid else 0.0
            assert abs(ipm - ref) <= 1e-4 * max(1.0, ref), (spec, cut, ipm, ref)


@pytest.mark.parametrize(("spec", "leaders"), [("xiao-6", (0, 1, 2)), ("cube", (0, 1, 2, 4))])
def test_lost_leader_is_replaced_by_a_promoted_follower(spec: str, leaders: tuple) -> None:
    form = load_formation(spec, leaders)
    state = SwarmDesigner(form, PARAMS)
    state.start()
    state.agent_left(leaders[0])
    e1 = state.update()
    assert e1 is not None, state.refusal
    new_leaders = e1.design.formation.leaders
    promoted = e1.design.extra["promoted"]
    assert len(promoted) == 1 and promoted[0] in form.followers and "promoted" in e1.reason
    assert set(new_leaders) == set(leaders[1:]) | set(promoted)
    assert e1.design.formation.with_leaders(new_leaders).leaders_span()
    sub = e1.design.extra["sub_metrics"]
    assert sub["follower_lambda_min"] > 1e-3 and sub["rank"] == sub["expected_rank"]


def test_too_few_agents_left_is_said_so() -> None:
    state = SwarmDesigner(load_formation("polygon:5"), PARAMS)
    state.start()
    state.agent_left(0)
    state.agent_left(1)
    assert state.update() is None
    assert "only 3 agents remain" in state.refusal and "needs at least 4" in state.refusal


def test_scratch_mode_and_scenario_option() -> None:
    base = '[formation]\nshape = "xiao-6"\n[design]\n'
    assert parse_scenario_text(base + 'redesign = "scratch"\n').design.redesign_mode == "scratch"
    sc = parse_scenario_text(base + "redesign = true\n")
    assert sc.design.redesign and sc.design.redesign_mode == "minimal"
    assert not parse_scenario_text(base + "redesign = false\n").design.redesign
    with pytest.raises(ScenarioError, match="redesign"):
        parse_scenario_text(base + 'redesign = "fast"\n')
    form = load_formation("xiao-6")
    state = SwarmDesigner(form, PARAMS, mode="scratch")
    e0 = state.start()
    state.link_dead(e0.design.edges[0], "test")
    e1 = state.update()
    assert e1 is not None and e1.design.method == "p1-restricted" and e1.design.check().valid


def test_the_floor_is_a_share_of_the_reference_rate() -> None:
    """A heal keeps HEAL_RATE_SHARE of the reference rate (that of the design from scratch it
    descends from): a slower reference (a leader-aware epoch bounds λ_min(Ω_ff), not
    λ_{D+2}) lets re-weighting suffice where γ/β would add links, and the heal carries its
    reference on, so that heals of heals do not drift down."""
    form = load_formation("xiao-6")
    base = design_over(form, range(form.n), set(), PARAMS)
    for cut in base.edges:
        reweighted = support_rate(form.positions, [e for e in base.edges if e != cut]).ratio
        if 0.05 < reweighted < HEAL_RATE_SHARE * 0.1:
            break
    else:
        pytest.fail("no cut of xiao-6 re-weights to a rate between 0.05 and 0.08")
    faster = heal_design(form, range(form.n), {cut}, base.edges, PARAMS)
    assert faster.extra["strategy"].startswith("add links")
    assert faster.extra["rate_reference"] == pytest.approx(0.1)  # γ/β: none was given
    slower = heal_design(form, range(form.n), {cut}, base.edges, PARAMS, 0.05 / HEAL_RATE_SHARE)
    assert slower.extra["strategy"] == "re-weight" and slower.extra["added"] == []
    assert slower.check().valid and slower.extra["sub_metrics"]["convergence_ratio"] >= 0.05
    assert rate_reference(slower) == pytest.approx(0.05 / HEAL_RATE_SHARE)
    assert rate_reference(base) == pytest.approx(base.metrics.convergence_ratio)


def test_a_heal_adds_only_links_that_validity_or_the_rate_needs() -> None:
    """Issue 29, point 4, as a new user tried it (a generic 30-agent formation, a cut got 2 new
    links where one restored a valid stress): over cuts of random:30:2, each healed as the
    service does (`heal_or_scratch`), the heal keeps ≥ HEAL_RATE_SHARE of the design from
    scratch's rate and no added link can go (without it: no valid stress, or one below the
    floor). On the cube, where a cut leaves far less than the reference (the floor is out of
    reach), the heal at the scratch design's own rate still changes fewer links than it."""
    form = load_formation("random:30:2")
    base = design_over(form, range(form.n), set(), PARAMS)
    added_total = 0
    for cut in base.edges[::6]:
        scratch = design_over(form, range(form.n), {cut}, PARAMS)
        healed, _ = heal_or_scratch(form, range(form.n), {cut}, base, PARAMS,
                                    lambda s=scratch: s)
        assert healed.check().valid and cut not in healed.edges
        rate = healed.extra["sub_metrics"]["convergence_ratio"]
        assert rate >= HEAL_RATE_SHARE * scratch.metrics.convergence_ratio - 1e-6, cut
        kept = sorted(set(base.edges) - {cut})
        added = [tuple(e) for e in healed.extra["added"]]
        floor = HEAL_RATE_SHARE * healed.extra["rate_reference"]
        for a in added:
            assert support_rate(form.positions, [*kept, *(b for b in added if b != a)]).ratio \
                < floor, (cut, a)
        added_total += len(added)
    assert added_total <= 3  # generic 2-D: nearly every cut re-weights
    cube = load_formation("cube")
    base = design_over(cube, range(cube.n), set(), PARAMS)
    cut = (0, 1)
    scratch = design_over(cube, range(cube.n), {cut}, PARAMS)
    with pytest.raises(DesignError):  # the reference's floor: out of reach
        heal_design(cube, range(cube.n), {cut}, base.edges, PARAMS, rate_reference(base))
    healed, note = heal_or_scratch(cube, range(cube.n), {cut}, base, PARAMS, lambda: scratch)
    assert "at the scratch design's rate" in note and healed.check().valid
    kept = set(base.edges) - {cut}
    assert len(kept ^ set(healed.edges)) < len(kept ^ set(scratch.edges))


def test_the_generic_rank_test_only_skips_supports_without_a_stress() -> None:
    """`stress_rank_reachable` is a necessary condition: on every support between the surviving
    links of a polygon-10 perimeter cut and its heal, when it says no, cvxpy's rate SDP (run
    anyway) finds no valid stress; and it says yes on the heal itself."""
    from rigidswarm.designer.healing import stress_rank_reachable
    from rigidswarm.designer.p1 import maximise_rate_on_support
    from rigidswarm.designer.problem import p1_data
    from rigidswarm.model.stress import check_stress, stress_matrix

    form = load_formation("polygon-10")
    base = design_over(form, range(form.n), set(), PARAMS)
    healed = heal_design(form, range(form.n), {(0, 1)}, base.edges, PARAMS)
    kept = [e for e in base.edges if e != (0, 1)]
    added = [tuple(e) for e in healed.extra["added"]]
    verdicts = []
    for k in range(len(added) + 1):
        for extra in itertools.combinations(added, k):
            data = p1_data(form.positions, [*kept, *extra])
            reachable = stress_rank_reachable(data, np.ones(data.m, dtype=bool))
            verdicts.append(reachable)
            if not reachable:
                w = maximise_rate_on_support(data, beta=1.0)
                assert w is None or not check_stress(stress_matrix(form.n, data.edges, w),
                                                     form.positions, data.edges).valid, extra
    assert verdicts[-1] and not all(verdicts)  # the heal passes, some subsets are skipped


def test_leader_aware_cuts_reweight_on_the_followers_floor() -> None:
    """xiao-6 with its leaders: epoch 0 is the leader-aware design, and a cut re-weights the
    surviving links whenever that holds the followers' rate (`follower_floor_of`), with a valid
    stress; over every cut the median number of changed links is 0. Through the service too."""
    from rigidswarm.designer.healing import follower_floor_of
    from rigidswarm.model.stress import follower_lambda_min

    form = load_formation("xiao-6")
    assert form.leaders
    base = design_over(form, range(form.n), set(), PARAMS)
    floor = follower_floor_of(base)
    assert base.params["objective"] == "followers" and floor is not None and floor > 0
    changed = []
    for cut in base.edges:
        healed = heal_design(form, range(form.n), {cut}, base.edges, PARAMS, None, floor)
        assert healed.check().valid, cut
        assert set(base.edges) - {cut} <= set(healed.edges)
        changed.append(len(healed.extra["added"]))
        if healed.extra["strategy"] == "re-weight (followers)":
            omega = healed.omega
            rate = follower_lambda_min(omega, form.leaders) / np.linalg.eigvalsh(omega)[-1]
            assert rate >= floor * (1 - 1e-6), cut
    assert np.median(changed) == 0
    state = SwarmDesigner(form, PARAMS)
    state.start()
    state.link_dead((1, 5), "test")
    e1 = state.update()
    assert e1 is not None and e1.design.extra["strategy"] == "re-weight (followers)"
    assert e1.design.params["objective"] == "followers" and e1.design.check().valid
    assert follower_floor_of(e1.design) == pytest.approx(floor)  # the next heal holds the same


def test_a_large_leader_aware_heal_reweights_by_the_rank_one_ipm() -> None:
    """Above K = DIRECT_MAX_DIM the followers' re-weight of a heal is the rank-one IPM's (with
    D + 1 leaders): random:40:2 after its strongest link's cut, the same followers' rate as the
    dense SDP (which took 238 s at N = 100); with more leaders it is not solved and the heal
    goes on by the rate, still a valid stress that keeps the surviving links."""
    import scipy.linalg

    from rigidswarm.designer.healing import DIRECT_MAX_DIM, _follower_rate_on, follower_floor_of
    from rigidswarm.designer.problem import p1_data
    from rigidswarm.designer.small_sdp import max_rate
    from rigidswarm.model.stress import follower_lambda_min

    for leaders in ((0, 1, 2), (0, 1, 2, 3, 4)):
        form = load_formation("random:40:2:seed=1", list(leaders))
        base = design_over(form, range(form.n), set(), PARAMS)
        cut = max(zip(base.edges, base.weights, strict=True), key=lambda e: e[1])[0]
        kept = [e for e in base.edges if e != cut]
        data = p1_data(form.positions, kept)
        assert data.q.shape[1] > DIRECT_MAX_DIM
        mask = np.ones(len(kept), dtype=bool)
        held, rate_ff = _follower_rate_on(data, mask, form.followers, form.leaders)
        healed = heal_design(form, range(form.n), {cut}, base.edges, PARAMS, None,
                             follower_floor_of(base))
        assert healed.check().valid and set(kept) <= set(healed.edges)
        if len(leaders) > 3:
            assert held.weights is None and healed.extra["strategy"] != "re-weight (followers)"
            continue
        basis = scipy.linalg.null_space(data.e, rcond=1e-10)
        b_ff = data.incidence[list(form.followers)]
        ref = max_rate(np.einsum("ke,er,le->rkl", data.psi_matrix, basis, data.psi_matrix), 1.0,
                       np.einsum("ke,er,le->rkl", b_ff, basis, b_ff))
        assert ref is not None and held.weights is not None
        omega = basis @ ref.z
        ref_omega = sum(w * np.outer(data.incidence[:, k], data.incidence[:, k])
                        for k, w in enumerate(omega))
        ref_rate = follower_lambda_min(ref_omega, form.leaders) / np.linalg.eigvalsh(ref_omega)[-1]
        assert rate_ff == pytest.approx(ref_rate, rel=1e-4)
        assert healed.extra["strategy"] == "re-weight (followers)"


def test_small_sdps_by_clarabel_match_the_reference_solvers() -> None:
    """`designer.small_sdp`: the rate SDP (plain and the followers' block) has the optimum of
    cvxpy's `maximise_rate_on_support`; the costed P1 of a cube cut has the rank-one IPM's
    objective and support, and ends near the analytic centre like it (the two links that heal
    the cut, one per end, are its strongest new links), so the heal adds 2 links, the minimum."""
    import scipy.linalg

    from rigidswarm.designer.healing import HEAL_ALPHA_SHARE
    from rigidswarm.designer.p1 import maximise_rate_on_support, prune_mask
    from rigidswarm.designer.p1_fast import solve_p1_fast
    from rigidswarm.designer.problem import FollowerBlock, p1_data, recommended_alpha
    from rigidswarm.designer.small_sdp import costed_p1, max_rate

    form = load_formation("zhao-7")
    base = design_over(form, range(form.n), set(), PARAMS)
    followers = form.followers
    for cut in base.edges[:4]:
        data = p1_data(form.positions, [e for e in base.edges if e != cut])
        basis = scipy.linalg.null_space(data.e, rcond=1e-10)
        grams = np.einsum("ke,er,le->rkl", data.psi_matrix, basis, data.psi_matrix)
        b_ff = data.incidence[list(followers)]
        for block, rate_grams in ((None, None),
                                  (FollowerBlock(followers, 0.0),
                                   np.einsum("ke,er,le->rkl", b_ff, basis, b_ff))):
            ours = max_rate(grams, 1.0, rate_grams)
            ref = maximise_rate_on_support(data, beta=1.0, block=block)
            assert (ours is None) == (ref is None), cut
            if ours is not None:
                lower = (grams if rate_grams is None else rate_grams).T @ ours.z
                assert np.linalg.eigvalsh(lower)[0] == pytest.approx(ours.t, abs=1e-6)
                ref_lower = (data.psi_matrix if block is None else b_ff) @ np.diag(ref) @ \
                    (data.psi_matrix if block is None else b_ff).T
                assert ours.t == pytest.approx(np.linalg.eigvalsh(ref_lower)[0], abs=1e-5), cut

    form = load_formation("cube")
    base = design_over(form, range(form.n), set(), PARAMS)
    cut = (0, 1)
    kept = sorted(set(base.edges) - {cut})
    new = sorted(set(itertools.combinations(range(form.n), 2)) - set(kept) - {cut})
    data = p1_data(form.positions, [*kept, *new])
    alpha = HEAL_ALPHA_SHARE * recommended_alpha(data)
    costs = np.r_[np.zeros(len(kept)), np.ones(len(new))]
    ours = costed_p1(data.psi_matrix, data.psi, data.e, alpha, 1.0, 0.1, costs)
    ipm = solve_p1_fast(data, alpha, 1.0, 0.1, costs).weights
    objective = [costs @ np.abs(w) - alpha * data.psi @ w for w in (ours, ipm)]
    assert objective[0] == pytest.approx(objective[1], abs=1e-6)
    assert np.array_equal(prune_mask(ours), prune_mask(ipm))
    strongest = {new[k] for k in np.argsort(-np.abs(ours[len(kept):]))[:2]}
    assert strongest == {new[k] for k in np.argsort(-np.abs(ipm[len(kept):]))[:2]}
    healed = heal_design(form, range(form.n), {cut}, base.edges, PARAMS)
    assert {tuple(e) for e in healed.extra["added"]} == strongest and healed.check().valid
    assert fewest_additions_exhaustive(form.positions, kept, new, PARAMS.gamma / PARAMS.beta,
                                       1) is None  # no single link heals: 2 is the minimum


def test_a_link_no_stress_weighs_leaves_the_rate_as_it_is() -> None:
    """`carries_stress`: on the heal of the polygon-10 perimeter cut 0-1 plus one candidate, where
    it says no, the rate SDP's answer is the one without that link (the forward pass of the
    fewest links skips it); it says yes on some."""
    from rigidswarm.designer.healing import carries_stress
    from rigidswarm.designer.problem import p1_data

    form = load_formation("polygon-10")
    base = design_over(form, range(form.n), set(), PARAMS)
    healed = heal_design(form, range(form.n), {(0, 1)}, base.edges, PARAMS)
    support = list(healed.edges)
    rate = support_rate(form.positions, support).ratio
    others = [e for e in itertools.combinations(range(10), 2) if e not in support and e != (0, 1)]
    verdicts = []
    for e in others:
        data = p1_data(form.positions, [*support, e])
        verdicts.append(carries_stress(data, np.arange(data.m) < len(support), len(support)))
        if not verdicts[-1]:
            assert support_rate(form.positions, [*support, e]).ratio == pytest.approx(rate, rel=1e-6)
    assert any(verdicts) and not all(verdicts)


def test_a_cut_that_leaves_less_than_gamma_heals_at_a_lower_gamma() -> None:
    """Seven agents in 3-D, four of them (0-3) on a plane, led by 0, 1, 5, 6. Without link 0-3
    the links left carry valid stresses only up to γ_max ≈ 0.03 < γ = 0.1, the default: the
    heal refused ("they allow at most gamma = 0.0273; lower gamma") and kept the broken epoch,
    so the swarm flew on without 0-3 and never converged. It now heals at γ = auto there."""
    from rigidswarm.model.formations import Formation

    cop4 = Formation("cop4", np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0],
                                       [0.3, 0.2, 1], [0.7, 0.9, -0.8], [0.5, 0.5, 0.4]]),
                     leaders=(0, 1, 5, 6))
    state = SwarmDesigner(cop4, DesignParams())
    e0 = state.start()
    assert (0, 3) in e0.design.edges
    state.link_dead((0, 3), "cut")
    e1 = state.update()
    assert e1 is not None, state.refusal
    assert (0, 3) not in e1.design.edges and e1.design.check().valid
    assert e1.design.extra["sub_metrics"]["follower_lambda_min"] > 1e-3


def test_gamma_auto_is_refused_by_name_not_a_type_error() -> None:
    """The heal's floor is γ/β: with γ = "auto" it was a TypeError ('str' / 'float')."""
    form = load_formation("xiao-6")
    base = design_over(form, range(form.n), set(), PARAMS)
    with pytest.raises(DesignError, match="numeric gamma"):
        heal_design(form, range(form.n), {base.edges[0]}, base.edges, DesignParams(gamma="auto"))
    with pytest.raises(DesignError, match="plan_heal needs a numeric gamma"):
        plan_heal(form, list(base.edges[1:]), [base.edges[0]], DesignParams(gamma="auto"))
