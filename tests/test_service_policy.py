"""The designer service's policy (`designer.policy.ServicePolicy`) without Zenoh: every decision
of the service, fed real decoded frames with explicit times, on real SDPs (xiao-6, led by
0, 1, 2). The Zenoh shell around it is tested over real processes in test_service.py,
test_partial_swarm.py and the healing tests."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pytest

from rigidswarm.designer.policy import (
    Log,
    Publish,
    ServiceConfig,
    ServicePolicy,
    Stop,
    weights_message,
)
from rigidswarm.designer.problem import DesignError, DesignParams
from rigidswarm.designer.queries import design_request
from rigidswarm.designer.swarm import Epoch
from rigidswarm.designer.watch import LIVELINESS_S, TOKEN_GRACE_S, LinkWatch
from rigidswarm.model.formations import load_formation
from rigidswarm.wire.edges import Edge
from rigidswarm.wire.messages import Control, DesignReply, Fault, Health, LinkHealth, Weights

FORM = load_formation("xiao-6")  # leaders 0, 1, 2


def policy(**kw) -> ServicePolicy:
    """A started policy (its first tick, at t = 0, done) that announces only new epochs (the
    periodic announcement has a test of its own)."""
    client = kw.pop("client", False)
    kw.setdefault("announce_s", 1e9)
    p = ServicePolicy(ServiceConfig("s", kw.pop("formation", FORM), **kw), client=client)
    p.tick(0.0)
    return p


def health(i: int, epoch: int = 0, step: int = 0, stale: Iterable[int] = (),
           fresh: Iterable[int] = (), t_start: float | None = None,
           position: tuple[float, ...] | None = None) -> Health:
    links = tuple(LinkHealth(j, 1.0, 1, 2, 0, True) for j in stale) + \
        tuple(LinkHealth(j, 0.01, 2, 2, 0, False) for j in fresh)
    return Health(id=i, seq=step, t=0.0, epoch=epoch, step=step, mode="async",
                  position=tuple(FORM.positions[i]) if position is None else position,
                  links=links, drops={}, ticks=step, late_ticks=0, t_start=t_start)


def published(actions: list) -> list[Weights]:
    return [a.weights for a in actions if isinstance(a, Publish)]


def logs(actions: list) -> str:
    return "\n".join(a.text for a in actions if isinstance(a, Log))


def links(w: Weights) -> set[Edge]:
    return {(i, j) for i, j, _ in w.edges}


def positive_link(w: Weights) -> Edge:
    return next((i, j) for i, j, v in w.edges if v > 0)


def test_the_first_tick_announces_epoch_0_and_later_ticks_repeat_it_every_announce_s() -> None:
    p = ServicePolicy(ServiceConfig("s", FORM, announce_s=1.0))
    first = p.tick(5.0)
    assert [w.epoch for w in published(first)] == [0] and "ready" in logs(first)
    assert published(first)[0] == p.weights and p.weights.leaders == (0, 1, 2)
    assert published(p.tick(5.9)) == []
    assert published(p.tick(6.0)) == [p.weights]  # the same frame again, for late agents
    assert published(p.tick(6.5)) == []


def test_a_reported_cut_is_an_epoch_without_the_link_and_a_restore_brings_the_design_back() -> None:
    p = policy()
    w0 = p.weights
    link = positive_link(w0)
    p.on_fault(Fault("cut", (link,)), 1.0)
    (w1,) = published(p.tick(1.0))
    assert w1.epoch == 1 and link not in links(w1)
    p.on_fault(Fault("restore", (link,)), 2.0)
    (w2,) = published(p.tick(2.0))
    assert w2.epoch == 2 and w2.edges == w0.edges  # the first design, not a new solve


def test_a_link_is_dead_when_both_ends_report_it_stale_for_stale_after() -> None:
    p = policy(stale_after=0.5)
    i, j = positive_link(p.weights)
    p.on_health(health(i, stale=[j]), 1.0)
    assert published(p.tick(2.0)) == []  # one end only: it may be the receiver's fault
    p.on_health(health(j, stale=[i]), 2.0)
    assert published(p.tick(2.4)) == []  # both, but not for 0.5 s yet
    p.on_health(health(i, stale=[j]), 2.5)
    (w1,) = published(p.tick(2.5))
    assert w1.epoch == 1 and (i, j) not in links(w1)
    assert p.hold.hold[(i, j)] == p.cfg.hold_down


def test_a_stale_dead_link_comes_back_after_its_hold_down_and_the_hold_doubles() -> None:
    p = policy(stale_after=0.5, hold_down=3.0, new_link_grace=0.0)
    i, j = positive_link(p.weights)

    def kill(t: float) -> Weights:
        p.on_health(health(i, stale=[j]), t)
        p.on_health(health(j, stale=[i]), t)
        (w,) = published(p.tick(t + 0.5))
        return w

    w1 = kill(1.0)
    assert (i, j) not in links(w1)
    p.on_health(health(i, fresh=[j]), 2.0)  # agents keep hearing their former neighbours
    p.on_health(health(j, fresh=[i]), 2.0)
    assert published(p.tick(4.9)) == []  # fresh for 2.9 s < 3 s
    (w2,) = published(p.tick(5.0))
    assert (i, j) in links(w2) and "both ends fresh for 3 s" in p.swarm.epoch.reason
    kill(6.0)
    assert p.hold.hold[(i, j)] == 6.0  # died again: twice as long before it may come back


def test_a_link_an_epoch_adds_is_not_judged_stale_within_its_grace() -> None:
    """A heal's new link, stale at both ends right after the switch (its ends have not heard
    each other yet), was judged dead 0.5 s after it and cost two more epochs."""
    p = policy(stale_after=0.5, new_link_grace=2.0)
    p.on_fault(Fault("cut", (positive_link(p.weights),)), 1.0)
    (w1,) = published(p.tick(1.0))
    added = sorted(links(w1) - set(p.swarm.first.design.edges))
    assert added, "the heal of a positive link adds links here"
    a, b = added[0]
    for t in np.arange(1.0, 2.95, 0.1):  # stale on both ends for the whole grace
        p.on_health(health(a, epoch=1, stale=[b]), t)
        p.on_health(health(b, epoch=1, stale=[a]), t)
        assert published(p.tick(t)) == [], t
    # after the grace the link is judged as any other: dead stale_after later
    for t in (3.0, 3.3, 3.5):
        p.on_health(health(a, epoch=1, stale=[b]), t)
        p.on_health(health(b, epoch=1, stale=[a]), t)
    out = published(p.tick(3.5))
    assert len(out) == 1 and (a, b) not in links(out[0])


def test_link_watch_grace_holds_only_its_links_and_ends() -> None:
    w = LinkWatch(stale_after=0.5)
    w.grace({(1, 2)}, until=10.0)
    for t in (9.0, 9.6):
        w.report(1, {2: True, 3: True}, t)
        w.report(2, {1: True}, t)
        w.report(3, {1: True}, t)
    assert w.dead(9.6) == {(1, 3)}  # (1, 3) has no grace
    for t in (10.0, 10.5):
        w.report(1, {2: True}, t)
        w.report(2, {1: True}, t)
    assert (1, 2) in w.dead(10.5) and w.grace_until == {}


def test_a_token_that_goes_designs_the_agent_out_and_one_that_comes_back_in() -> None:
    p = policy()
    for i in range(6):
        p.on_token(i, True, 0.5)
    assert published(p.tick(0.5)) == []  # every agent was in already
    p.on_token(4, False, 1.0)
    (w1,) = published(p.tick(1.0))
    assert all(4 not in e for e in links(w1)) and p.swarm.epoch.agents == (0, 1, 2, 3, 5)
    p.on_token(4, True, 2.0)
    (w2,) = published(p.tick(2.0))
    assert any(4 in e for e in links(w2))
    p.on_token(17, False, 3.0)  # not an agent of this swarm: nothing
    assert published(p.tick(3.0)) == []


def test_a_lost_leader_gets_a_follower_promoted() -> None:
    p = policy()
    for i in range(6):
        p.on_token(i, True, 0.0)
    p.on_token(0, False, 1.0)
    (w1,) = published(p.tick(1.0))
    promoted = set(w1.leaders) - {1, 2}
    assert 0 not in w1.leaders and len(promoted) == 1 and promoted <= {3, 4, 5}
    assert "promoted" in logs([Log(p.swarm.epoch.reason)])


def test_a_client_designer_tells_a_router_restart_from_agents_leaving() -> None:
    p = policy(client=True)
    for i in range(6):
        p.on_token(i, True, 0.0)
    assert not p.watching_router
    # the router goes: every token goes with it
    for i in range(6):
        p.on_token(i, False, 1.0)
    assert p.watching_router
    p.on_router(False)
    acts = p.tick(1.0 + TOKEN_GRACE_S)
    assert published(acts) == [] and "lost the router" in logs(acts)
    # it comes back; every agent but 5 re-declares its token
    p.on_router(True)
    for i in range(5):
        p.on_token(i, True, 2.0)
    assert published(p.tick(2.0)) == []
    acts = p.tick(2.0 + LIVELINESS_S)
    (w,) = published(acts)
    assert "agents [5] did not come back" in logs(acts) and all(5 not in e for e in links(w))
    # with the router up, a token that goes is an agent gone, after the grace
    p.on_token(4, False, 5.0)
    assert published(p.tick(5.0)) == []
    (w,) = published(p.tick(5.0 + TOKEN_GRACE_S))
    assert all(4 not in e for e in links(w))


def test_after_a_stop_on_ctl_departures_are_no_deaths_and_the_service_stops() -> None:
    """Issue 24, wire point 9: the designer read the tokens of agents leaving after a stop as
    deaths and published an epoch promoting a leader while all exited."""
    p = policy()
    for i in range(6):
        p.on_token(i, True, 0.0)
    p.on_ctl(Control("stop", 1.0), 1.0)
    for i in range(6):
        p.on_token(i, False, 1.1)
        p.on_health(health(i, stale=[(i + 1) % 6]), 1.1)
    p.on_fault(Fault("cut", (positive_link(p.weights),)), 1.2)
    acts = p.tick(5.0)
    assert published(acts) == [] and [a for a in acts if isinstance(a, Stop)]
    assert "stop on ctl" in logs(acts) and p.swarm.epoch.number == 0
    assert published(p.tick(10.0)) == []  # no re-announcement either
    with pytest.raises(DesignError, match="stopped"):
        p.adopt(p.swarm.epoch.design, 10.0)


def test_once_the_agents_reach_the_runs_last_step_departures_are_no_deaths() -> None:
    """swarm-200 on a busy machine: agents finishing their spare steps while the designer still
    ran read as deaths (five re-designs in the run's last 8 s). The median step of the live
    agents decides, not one report; the service goes on (a designer that exits is restarted)."""
    p = policy(last_step=100)
    for i in range(6):
        p.on_token(i, True, 0.0)
    p.on_health(health(0, step=100), 1.0)  # one agent (or one forged report) is not the swarm
    p.on_token(5, False, 1.0)
    assert len(published(p.tick(1.0))) == 1 and not p.stopped  # still a death: designed out
    for i in range(1, 5):
        p.on_health(health(i, epoch=1, step=99 + i), 2.0)
    assert p.stopped
    for i in range(5):
        p.on_token(i, False, 2.1)
    acts = p.tick(5.0)
    assert published(acts) == [] and "the run's last step (100)" in logs(acts)
    assert not [a for a in acts if isinstance(a, Stop)]  # the orchestrator stops it, no restart


def test_an_agent_that_leaves_after_reporting_the_last_step_finished_the_run() -> None:
    """A paced start spreads async agents' steps: the first to finish leaves before the
    median reaches the last step (swarm-200: six re-designs then, and no convergence)."""
    p = policy(last_step=100)
    for i in range(6):
        p.on_token(i, True, 0.0)
    p.on_health(health(3, step=100), 1.0)  # mid-run (the others at 0): not the run's end
    p.on_token(3, False, 1.0)
    assert len(published(p.tick(1.0))) == 1 and not p.stopped
    p.on_token(3, True, 2.0)
    p.tick(2.0)
    for i in range(6):
        p.on_health(health(i, epoch=2, step=92 + i), 3.0)  # median 94.5 < 100, agent 5 at 97
    p.on_health(health(5, epoch=2, step=100), 3.5)
    p.on_token(5, False, 4.0)
    acts = p.tick(4.0)
    assert published(acts) == [] and "agent 5 finished the run's last step (100)" in logs(acts)
    p.on_token(4, False, 4.5)  # the rest leave: no deaths
    assert published(p.tick(5.0)) == []


def test_a_foreign_epoch_on_weights_makes_the_count_go_on_above_it() -> None:
    p = policy()
    p.on_weights_seen(p.weights, 1.0)  # our own frame, heard back: nothing
    assert published(p.tick(1.0)) == []
    forged = Weights(7, 6, 2, ((3, 4, 5.0),), (0, 1, 2), p.weights.positions)
    p.on_weights_seen(forged, 2.0)
    acts = p.tick(2.0)
    (w,) = published(acts)
    assert w.epoch == 8 and links(w) == set(p.swarm.first.design.edges)
    assert "foreign epoch 7 on weights: re-publishing epoch 0 as 8" in logs(acts)
    p.on_weights_seen(Weights(5, 6, 2, (), (), p.weights.positions), 3.0)  # older: ignored
    assert published(p.tick(3.0)) == []


def test_a_designer_restarted_by_hand_resumes_above_the_swarms_epoch_without_the_dead() -> None:
    p = policy()
    for i in (0, 1, 2, 3, 4):  # agent 5 died before this designer came: no token
        p.on_token(i, True, 0.0)
        p.on_health(health(i, epoch=3), 0.1)
    assert published(p.tick(0.5)) == []  # the liveliness history may not have come yet
    acts = p.tick(LIVELINESS_S)
    (w,) = published(acts)
    assert w.epoch == 4 and all(5 not in e for e in links(w))
    assert "fly epoch 3, newer than ours: resuming above it without agents [5]" in logs(acts)


def test_resuming_above_with_every_agent_up_republishes_the_design_above() -> None:
    p = policy()
    for i in range(6):
        p.on_token(i, True, 0.0)
        p.on_health(health(i, epoch=2), 0.1)
    (w,) = published(p.tick(LIVELINESS_S))
    assert w.epoch == 3 and links(w) == set(p.swarm.first.design.edges)


def test_a_restarted_designer_given_the_swarms_frame_publishes_no_copy_of_it() -> None:
    """Issue 29: a restarted designer published an epoch identical to the last one (every
    agent switched for nothing). With the frame the swarm flies it goes on with that epoch:
    the same frame is announced, and the next epoch comes only for what changed."""
    first = policy()
    first.on_fault(Fault("cut", (positive_link(first.weights),)), 1.0)
    (flown,) = published(first.tick(1.0))  # epoch 1, a heal
    again = ServicePolicy(ServiceConfig("s", FORM, resume=flown, dead_links=tuple(
        first.swarm.dead_links), announce_s=1e9))
    acts = again.tick(0.0)
    assert published(acts) == [flown] and again.weights.encode() == flown.encode()
    assert "epoch 1 (resumed)" in logs(acts)
    for i in range(6):
        again.on_token(i, True, 0.1)
        again.on_health(health(i, epoch=1), 0.1)
    assert published(again.tick(0.2)) == [] and published(again.tick(LIVELINESS_S)) == []
    # a cut the frame uses, known at the restart: the next epoch, without it
    cut = positive_link(flown)
    told = ServicePolicy(ServiceConfig("s", FORM, resume=flown, dead_links=(cut,)))
    acts = told.tick(0.0)
    assert [w.epoch for w in published(acts)] == [1, 2] and cut not in links(published(acts)[1])
    # an agent gone meanwhile: designed out in epoch 2
    gone = ServicePolicy(ServiceConfig("s", FORM, resume=flown, gone_agents=(4,)))
    w2 = published(gone.tick(0.0))[-1]
    assert w2.epoch == 2 and all(4 not in e for e in links(w2))


def test_a_frame_to_resume_that_is_no_valid_stress_is_designed_above_not_announced() -> None:
    """The frame `rigidswarm run` hands over is the last one it heard: a forged one (no trust)
    is no valid stress, and this designer must not make it its own."""
    real = policy().weights
    forged = Weights(real.epoch + 1, 6, 2, ((3, 4, 5.0), (0, 1, 1.0)), (0, 1, 2), real.positions)
    p = ServicePolicy(ServiceConfig("s", FORM, resume=forged))
    acts = p.tick(0.0)
    (w,) = published(acts)
    assert w.epoch == forged.epoch + 1 and links(w) == links(real)
    assert "the frame to resume (epoch 1) is no valid stress over its agents [0, 1, 3, 4]" \
        in logs(acts) and "designing above it" in logs(acts)


def test_a_resumed_epoch_heals_as_a_designed_one_and_keeps_its_promoted_leaders() -> None:
    first = policy()
    for i in range(6):
        first.on_token(i, True, 0.0)
    first.on_token(0, False, 1.0)
    (flown,) = published(first.tick(1.0))  # 0 gone, a follower promoted
    again = ServicePolicy(ServiceConfig("s", FORM, resume=flown, gone_agents=(0,)))
    assert published(again.tick(0.0)) == [flown]
    assert again.swarm.epoch.agents == (1, 2, 3, 4, 5) and set(again.swarm.leaders) >= set(flown.leaders)
    again.on_fault(Fault("cut", (positive_link(flown),)), 1.0)
    (w,) = published(again.tick(1.0))
    assert w.epoch == flown.epoch + 1 and set(w.leaders) == set(flown.leaders)
    assert positive_link(flown) not in links(w)


def test_the_sync_switch_step_is_the_median_of_the_reported_steps_plus_the_margin() -> None:
    p = policy(sync_margin_steps=5)
    for i, step in enumerate((100, 101, 99, 100, 102, 10**6)):  # agent 5's report is forged
        p.on_health(health(i, step=step), 1.0)
    p.on_fault(Fault("cut", (positive_link(p.weights),)), 1.0)
    (w,) = published(p.tick(1.0))
    assert w.switch_step == 100 + 1 + 5  # median(99..102, 1e6) = 100.5 -> 100
    assert policy().weights.switch_step is None


def test_the_announced_t_start_is_the_median_of_the_agents_maneuver_origins() -> None:
    p = policy(announce_s=1.0)
    for i, t0 in enumerate((1000.0, 1002.0, 1001.0)):
        p.on_health(health(i, t_start=t0), 1.0)
    p.on_health(health(0, t_start=5.0), 1.1)  # an agent's first origin counts, not a later one
    assert p.weights.t_start == 1001.0
    assert published(p.tick(2.0))[0].t_start == 1001.0


def test_design_queries_are_counted_when_refused_and_adopted_as_the_next_epoch() -> None:
    p = policy()
    p.on_design_reply(DesignReply("q", ok=False, error="bad"))
    p.on_design_reply(DesignReply("r", ok=True, design={}))
    assert p.bad == 1 and "design query refused (1 so far): bad" in logs(p.tick(0.1))
    made = design_request(FORM.positions * 2.0 + 3.0, (), "p1", {"gamma": 0.2})  # affine image
    assert p.adopt(made, 1.0) == 1
    (w,) = published(p.tick(1.0))
    assert w.epoch == 1 and links(w) == set(made.edges) and w.leaders == (0, 1, 2)
    other = design_request(load_formation("random:6:2:seed=3").positions, (), "p1", {})
    with pytest.raises(DesignError, match="no valid stress"):
        p.adopt(other, 2.0)
    assert p.swarm.epoch.number == 1
    p.on_bad()
    assert p.bad == 2


def test_too_few_agents_left_keeps_the_epoch_and_says_why() -> None:
    p = policy()
    for i in range(6):
        p.on_token(i, True, 0.0)
    for i in (3, 4, 5):
        p.on_token(i, False, 1.0)
    acts = p.tick(1.0)
    assert published(acts) == [] and "only 3 agents remain" in logs(acts)
    assert "keeping epoch 0" in logs(acts) and p.swarm.refusal == ""


def test_disabled_redesign_logs_and_keeps_the_epoch() -> None:
    p = policy(redesign=False)
    p.on_fault(Fault("cut", (positive_link(p.weights),)), 1.0)
    acts = p.tick(1.0)
    assert published(acts) == [] and "re-design disabled, keeping epoch 0" in logs(acts)


def test_a_restarted_designer_told_of_agents_gone_designs_without_them() -> None:
    p = policy(gone_agents=(4,), first_epoch=3)
    assert p.weights.epoch == 3 and all(4 not in e for e in links(p.weights))
    hexagon = load_formation("polygon:6", leaders=[0, 2, 4])
    q = ServicePolicy(ServiceConfig("h", hexagon, gone_agents=(0, 1, 2, 3)))
    acts = q.tick(0.0)
    assert "no design holds the others: designing over every agent" in logs(acts)
    assert q.swarm.epoch.agents == tuple(range(6))


def test_a_link_beyond_the_radio_range_where_the_swarm_is_dies_and_comes_back() -> None:
    """Within a range (γ auto), the designed links longer than R where the reports put the
    swarm die before the radios drop them, and come back after a hold-down within R."""
    hexagon = load_formation("polygon:6")  # unit circumradius: sides 1, diagonals 1.73 and 2
    p = policy(formation=hexagon, params=DesignParams(max_range=2.1), hold_down=1.0,
               new_link_grace=0.0)
    diameters = {(0, 3), (1, 4), (2, 5)}
    assert diameters <= links(p.weights)  # 2.0 long, within R = 2.1
    for i in range(6):  # the swarm at 1.1x scale: the diameters are 2.2 long
        p.on_health(health(i, position=tuple(1.1 * hexagon.positions[i])), 1.0)
    (w,) = published(p.tick(1.0))
    assert w.epoch == 1 and "beyond the range R = 2.1" in p.swarm.epoch.reason
    assert not diameters & links(w)
    for i in range(6):  # back at scale 1 and heard fresh: they return after the hold-down
        p.on_health(health(i, position=tuple(hexagon.positions[i]),
                           fresh=[j for j in range(6) if j != i]), 2.0)
    assert published(p.tick(2.9)) == []
    (w2,) = published(p.tick(3.0))
    assert w2.epoch == 2 and not p.swarm.dead_links and "both ends fresh" in p.swarm.epoch.reason


def test_every_action_is_a_small_frozen_value() -> None:
    made = design_request(FORM.positions, FORM.leaders, "p1", {})
    frame = weights_message(ServiceConfig("s", FORM), Epoch(0, made, tuple(range(6)), (), "x"),
                            None)
    for a in [*ServicePolicy(ServiceConfig("s", FORM)).tick(1.0), Stop("x"), Publish(frame)]:
        with pytest.raises(AttributeError):
            a.text = "changed"  # type: ignore[union-attr]
