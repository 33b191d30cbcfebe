"""The DRMPC step: triggers, broadcasts, fall-backs."""

import dataclasses

import numpy as np
import pytest

from uuvsim import scenario
from uuvsim.path import ReferencePath, leader_packet
from vehicle import outer
from vehicle.controller import DrmpcController, in_own_frame


def _drive(controller, smoke, steps):
    path = ReferencePath(smoke.leader)
    eta = np.array([-10.0, 48.0, 0.0, 0.0, 0.0])
    nu = np.zeros(5)
    outs = []
    for k in range(steps):
        packets = [leader_packet(path, k - 1, 15, 0.2)] if k >= 1 else []
        outs.append(controller.step(k, eta, nu, packets))
    return outs


def test_holds_still_and_stays_silent_before_the_first_packet(smoke):
    out = _drive(DrmpcController(smoke, 1), smoke, 1)[0]
    assert out.packet is None and not out.triggered
    np.testing.assert_allclose(out.nu_ref, 0.0)


def test_triggers_broadcast_their_plan(smoke):
    c = DrmpcController(smoke, 1)
    outs = _drive(c, smoke, 12)
    triggers = [k for k, o in enumerate(outs) if o.triggered]
    assert triggers and triggers[0] == 1
    for a, b in zip(triggers, triggers[1:], strict=False):
        assert b - a == outs[a].interval          # the next trigger is H* later
    p = outs[triggers[0]].packet
    assert p.sender == 1 and p.sent_step == 1 and p.eta.shape == (16, 5)
    assert c.counters["broadcasts"] == len(triggers)


def test_outer_failure_falls_back_to_the_shifted_plan(smoke, monkeypatch):
    c = DrmpcController(smoke, 1)
    outs = _drive(c, smoke, 3)
    plan = c.plan_nu.copy()
    step = c.plan_step

    def fail(self, interval, *args, **kwargs):
        self.last_status[interval] = "gauss-newton: QP failed"
        return outer.OuterSolution(interval, np.inf, np.empty((0, 5)), np.empty((0, 5)),
                                   np.empty((0, 5)), ok=False)

    monkeypatch.setattr(outer.OuterNmpc, "solve", fail)
    k = c.next_trigger
    path = ReferencePath(smoke.leader)
    out = c.step(k, np.array([-10.0, 48.0, 0.0, 0.0, 0.0]), np.zeros(5),
                 [leader_packet(path, k - 1, 15, 0.2)])
    assert out.triggered and out.fallback and out.interval == 1
    assert c.counters["outer_fallbacks"] == 1
    age = k - step
    np.testing.assert_allclose(out.packet.nu[: 15 - age], plan[age:])   # eq. 30's candidate
    np.testing.assert_allclose(out.packet.nu[15 - age:], np.tile(plan[-1], (age, 1)))
    assert len(outs) == 3


def test_in_own_frame():
    eta_i = np.array([0, 0, 0, 0, 0.0])
    eta_j = np.array([[0, 0, 0, 0, np.pi]])
    nu_j = np.array([[0.5, 0, 0, 0, 0]])
    np.testing.assert_allclose(in_own_frame(eta_j, nu_j, eta_i)[0], [-0.5, 0, 0, 0, 0],
                               atol=1e-12)


def test_the_tube_resets_when_the_nominal_velocity_drifts_too_far(smoke):
    """The inner QP runs from nu_bar, reset to the measurement beyond tuning.tube_reset (m/s, rad/s)
    and kept within it."""
    from vehicle import controller as ctl

    eta, nu = np.array([0.0, 50.0, 0.0, 0.0, 0.0]), np.zeros(5)
    tube = smoke.controller.tuning.tube_reset
    for offset, reset in ((tube + 0.1, True), (tube - 0.1, False)):
        c = ctl.DrmpcController(smoke, 1)
        c.step(0, eta, nu, [])
        c.nu_bar = nu + np.array([offset, 0, 0, 0, 0])
        seen = []

        def spy(nu_bar, *args, solve=c.inner.solve, seen=seen):
            seen.append(nu_bar.copy())
            return solve(nu_bar, *args)

        c.inner.solve = spy
        c.step(1, eta, nu, [])
        assert seen[0][0] == pytest.approx(0.0 if reset else offset), (offset, reset)


@pytest.mark.parametrize("relay", [False, True])
def test_the_leader_packet_is_relayed_down_a_chain(relay):
    """chain-turns: follower 1 hears the leader, 2 hears only 1. With relay_leader, 1's packets
    carry the leader's own, and 2 takes eta_0 from it; without, 2 ignores it."""
    from uuvsim import scenario

    sc = scenario.load("chain-turns", {"controller.relay_leader": relay})
    path = ReferencePath(sc.leader)
    first, second = DrmpcController(sc, 1), DrmpcController(sc, 2)
    eta1, eta2, nu = np.array([-5.0, 2.0, 0, 0, 0]), np.array([-5.0, 9.0, 0, 0, 0]), np.zeros(5)
    from_leader = leader_packet(path, 0, sc.controller.horizon, sc.dt_s)
    out = first.step(1, eta1, nu, [from_leader])
    assert out.triggered
    assert (out.packet.leader is from_leader) == relay
    assert out.packet.leader is None or out.packet.leader.sent_step == 0   # the leader's stamp
    second.step(3, eta2, nu, [out.packet])
    assert (0 in second.table.newest) == relay
    ref = second.leader_reference(3, 0.0)
    if relay:      # the leader's own reference, aged by its own stamp (3 steps)
        np.testing.assert_allclose(ref[0, :3], from_leader.eta[3, :3])
    else:          # UUV1's prediction minus its offset
        np.testing.assert_allclose(ref[0, :3], out.packet.eta[2, :3] - sc.follower(1).offset[:3])


@pytest.mark.parametrize("mode", ["extrapolate", "hold", "path"])
def test_a_lost_link_is_flown_by_the_chosen_behaviour(smoke, mode):
    """Issue 24, item 4: UUV1 heard the leader's packet of step 0 and then nothing. While the
    packet is fresh (age <= its interval + T_max) nothing is lost; after, ``lost_link`` is in
    force: "extrapolate" rolls the old prediction on, "hold" holds its last pose, "path"
    takes the scenario's leader path."""
    sc = scenario.with_overrides(smoke)
    sc = dataclasses.replace(sc, controller=dataclasses.replace(sc.controller, lost_link=mode))
    c = DrmpcController(sc, 1)
    path = ReferencePath(sc.leader)
    packet = leader_packet(path, 0, sc.controller.horizon, sc.dt_s, sc.leader.broadcast_every)
    assert not c.step(1, np.zeros(5), np.zeros(5), [packet]).lost_link
    fresh_until = packet.interval + sc.channel.t_max
    assert not c.lost_link(fresh_until)
    k = fresh_until + 30          # half a horizon beyond the packet's own
    assert c.lost_link(k)
    ref = c.leader_reference(k, 0.0)
    truth = np.array([path.sample((k + s) * sc.dt_s)[0]
                      for s in range(sc.controller.horizon + 1)])
    if mode == "path":
        np.testing.assert_allclose(ref, truth)
    elif mode == "hold":
        np.testing.assert_allclose(ref, np.tile(packet.eta[-1], (len(ref), 1)))
    else:
        assert np.all(np.diff(ref[:, 0]) != 0.0)          # still rolling on
    out = c.step(k, np.zeros(5), np.zeros(5), [])
    assert out.lost_link


@pytest.mark.parametrize("phase", ["aligned", "staggered"])
def test_the_staggered_phase_puts_follower_is_first_trigger_at_i_mod_h_max(smoke, phase):
    """Issue 24, item 3: with the leader's packet at hand from step 1, follower i first
    triggers at step 1 (aligned) or at step max(1, i mod H_max) (staggered). Smoke's
    followers 1 and 2 hear the leader."""
    sc = dataclasses.replace(smoke, controller=dataclasses.replace(smoke.controller,
                                                                   phase=phase))
    h_max = sc.controller.h_max
    for i in (1, 2):
        outs = _drive(DrmpcController(sc, i), sc, h_max + 2)
        first = next(k for k, o in enumerate(outs) if o.triggered)
        assert first == (max(1, i % h_max) if phase == "staggered" else 1), i
