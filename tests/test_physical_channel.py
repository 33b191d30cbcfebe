"""The physical link model (channel.physical): range, airtime, half-duplex, collisions, MAC,
late packets, bursts, and draws that do not depend on the order packets are submitted in."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from channel import acoustics
from channel.core import make
from channel.physical import PhysicalChannel
from leader.path import ReferencePath
from uuvsim import compact, scenario
from uuvsim.codec import Packet

N = 15


def _scenario(**acoustic):
    settings = {f"channel.acoustic.{k}": v for k, v in acoustic.items()}
    return scenario.load("smoke-acoustic", settings)


def _packet(sender, step):
    return Packet(sender, step, 1, np.zeros((N + 1, 5)), np.zeros((N, 5)))


def _leader_at(sc, k):
    return ReferencePath(sc.leader).sample(k * sc.dt_s)[0][:3]


def _near(sc, k, ranges: dict[int, float]) -> dict[int, np.ndarray]:
    """Followers placed ``ranges[i]`` metres east of the leader at step k."""
    p0 = _leader_at(sc, k)
    return {i: p0 + np.array([0.0, r, 0.0]) for i, r in ranges.items()}


def _step(ch, k, positions, senders) -> list:
    """deliver(k), then the broadcasts of ``senders`` at step k; returns deliver's events."""
    events = ch.deliver(k)[2]
    ch.set_positions(k, positions)
    for j in senders:
        ch.submit(k, _packet(j, k))
    return events


def _run(ch, sc, steps, schedule, ranges=None):
    """Runs ``steps`` steps; ``schedule(k)`` gives the senders of step k. All events."""
    ranges = ranges or {1: 10.0, 2: 20.0, 3: 30.0}
    events = []
    for k in range(steps):
        events += _step(ch, k, _near(sc, k, ranges), schedule(k))
    return events


def _outcomes(events, link):
    return [e.outcome for e in events if (e.sender, e.receiver) == link]


def test_the_model_is_chosen_by_the_scenario():
    assert isinstance(make(_scenario()), PhysicalChannel)
    assert not isinstance(make(scenario.load("smoke")), PhysicalChannel)


def test_a_packet_occupies_the_medium_for_its_airtime_and_arrives_with_its_last_bit():
    sc = _scenario()
    ch = make(sc)
    cfg = sc.channel.acoustic
    ch.set_positions(0, _near(sc, 0, {1: 300.0, 2: 20.0, 3: 30.0}))
    ch.submit(0, _packet(0, 0))
    tx = ch._last[0]
    airtime = acoustics.airtime_s(compact.size(N), cfg.bit_rate, cfg.preamble_s)
    assert airtime == pytest.approx(0.02 + 107 * 8 / 4800)
    assert tx.end - tx.start == pytest.approx(airtime)
    c = acoustics.sound_speed(cfg.temperature_c, cfg.salinity_ppt, _leader_at(sc, 0)[2])
    end = 300.0 / c + airtime           # 0.2 s + 0.198 s: the last bit in step 1 -> due at 2
    events = []
    for k in range(1, 4):
        events += ch.deliver(k)[2]
        if k == 1:
            assert not events
    (e,) = [e for e in events if e.receiver == 1]
    assert e.outcome == "delivered" and e.delay == math.ceil(end / sc.dt_s) == 2
    assert e.range_m == pytest.approx(300.0)
    assert ch.totals().bytes_sent == 107 and ch.totals().transmissions == 1


def test_a_link_beyond_the_range_limit_delivers_nothing():
    sc = _scenario(range_limit_m=500.0)
    events = _run(make(sc), sc, 60, lambda k: (0,) if k % 5 == 0 else (),
                  {1: 600.0, 2: 400.0, 3: 30.0})
    assert set(_outcomes(events, (0, 1))) == {"lost"}
    assert set(_outcomes(events, (0, 2))) == {"delivered"}


def test_weak_signal_loses_packets_by_bit_errors():
    # a 130 dB source: SNR ~5.5 dB at 300 m (packet error ~0.9), ~14 dB at 100 m (none)
    sc = _scenario(source_level_db=130.0)
    cfg = sc.channel.acoustic
    events = _run(make(sc), sc, 1000, lambda k: (0,) if k % 5 == 0 else (),
                  {1: 300.0, 2: 100.0, 3: 30.0})
    far, near = _outcomes(events, (0, 1)), _outcomes(events, (0, 2))
    (snr,) = {round(e.snr_db, 6) for e in events if (e.sender, e.receiver) == (0, 1)}
    ber = acoustics.bit_error_rate(acoustics.eb_n0_from_snr(
        10 ** (snr / 10), cfg.bandwidth_hz, cfg.bit_rate), "bpsk")
    per = acoustics.packet_error_rate(ber, 8 * compact.size(N))
    assert 0.5 < per < 0.99
    assert far.count("lost") / len(far) == pytest.approx(per, abs=0.06)
    assert near.count("delivered") == len(near) == 200


def test_a_receiver_that_transmits_during_an_arrival_loses_it():
    sc = _scenario()
    ch = make(sc)
    events = _run(ch, sc, 12, lambda k: (0, 1) if k == 5 else ())
    assert _outcomes(events, (0, 1)) == ["half-duplex"]
    # follower 2 hears the leader and follower 1 at once (1 -> 2 is no link of the graph,
    # but its energy is there): a collision
    assert _outcomes(events, (0, 2)) == ["collided"]
    assert _outcomes(events, (1, 3)) == ["collided"]       # and so does 3


def test_two_overlapping_arrivals_collide_and_capture_keeps_the_stronger():
    ranges = {1: 10.0, 2: 20.0, 3: 150.0}   # 3's frame reaches 1 0.09 s after the leader's
    for collisions, expected in (("destroy", "collided"), ("capture", "delivered")):
        sc = _scenario(collisions=collisions, capture_db=6.0)
        events = _run(make(sc), sc, 12, lambda k: (0, 3) if k == 5 else (), ranges)
        # at follower 1 the leader (10 m) is ~18 dB above follower 3 (140 m)
        assert _outcomes(events, (0, 1)) == [expected], collisions
    # apart in time, nothing collides
    sc = _scenario()
    events = _run(make(sc), sc, 12, lambda k: {3: (0,), 4: (3,)}.get(k, ()), ranges)
    assert _outcomes(events, (0, 1)) == ["delivered"]


def test_a_packet_later_than_t_max_is_dropped_as_late():
    # the float64 packet: 1245 bytes at 4800 bit/s, 2.1 s on air: 11 steps > T_max = 5
    sc = scenario.load("smoke-acoustic", {"channel.packet": "float64"})
    events = _run(make(sc), sc, 30, lambda k: (0,) if k == 0 else ())
    assert _outcomes(events, (0, 1)) == ["late"] and _outcomes(events, (0, 2)) == ["late"]
    assert make(sc).totals().late == 0


def test_tdma_waits_for_the_slot_and_nothing_collides():
    sc = _scenario(mac="tdma")
    ch = make(sc)
    slot = ch.slot_s
    # a frame with one correction of eta (117 bytes), and the guard
    assert slot == pytest.approx(acoustics.airtime_s(117, 4800, 0.02) + 0.01)
    # follower 2 is the third node (leader, 1, 2, 3): its slot starts at 2 slots in the frame
    assert ch.slot_start(2, 0.0) == pytest.approx(2 * slot)
    assert ch.slot_start(2, 2 * slot + 1e-3) == pytest.approx(2 * slot + 4 * slot)
    events = _run(ch, sc, 200, lambda k: (0, 1, 2, 3) if k % 5 == 0 else ())
    # no two nodes on air at once; a trigger that just missed its slot waits up to a frame
    # (4 x 0.225 s) and may then be late (0.9 + 0.198 s > T_max = 1 s)
    outcomes = [e.outcome for e in events]
    assert set(outcomes) <= {"delivered", "late"}
    assert outcomes.count("delivered") > 0.7 * len(outcomes)
    assert max(e.delay for e in events) <= sc.channel.t_max
    # the same traffic under aloha: everything sent at once, everything lost
    events = _run(make(_scenario()), sc, 200, lambda k: (0, 1, 2, 3) if k % 5 == 0 else ())
    assert {e.outcome for e in events} <= {"collided", "half-duplex"}


def test_a_newer_packet_replaces_one_still_waiting_for_its_slot():
    sc = _scenario(mac="tdma", slot_s=0.5)   # frame 2 s: follower 1's slot at 0.5 s
    events = _run(make(sc), sc, 30, lambda k: (1,) if k in (0, 1) else ())
    assert [(e.sent_step, e.outcome) for e in events] == [(0, "superseded"), (1, "delivered")]


def test_a_frame_made_while_its_node_is_on_air_waits_for_the_end():
    # float64 frames: 2.1 s on air, so the leader is still talking at steps 1 and 2
    sc = scenario.load("smoke-acoustic", {"channel.packet": "float64"})
    ch = make(sc)
    frames = []
    for k in range(3):
        ch.set_positions(k, _near(sc, k, {1: 10.0, 2: 20.0, 3: 30.0}))
        ch.submit(k, _packet(0, k))
        frames.append(ch._last[0])
    assert frames[1].start == frames[0].end                # queued behind the first
    assert frames[2].start == frames[0].end                # and replaced, not queued twice
    assert [(e.sent_step, e.outcome) for e in ch.take_events()] == [(1, "superseded")] * 2


def test_gilbert_elliott_bursts_lose_their_stationary_share():
    sc = _scenario(burst_p=0.05, burst_r=0.2, burst_loss_bad=1.0)
    events = _run(make(sc), sc, 4000, lambda k: (0,) if k % 2 == 0 else ())
    lost = [e.outcome == "lost" for e in events if e.receiver in (1, 2)]
    stationary = 0.05 / (0.05 + 0.2)
    assert np.mean(lost) == pytest.approx(stationary, abs=0.04)
    # and in bursts: a lost copy is followed by another far more often than the mean
    runs = np.array(lost[:2000:2])
    assert np.mean(runs[1:][runs[:-1]]) > 2 * stationary


def test_same_seed_same_draws_whatever_the_order():
    sc = _scenario(fading_sigma_db=6.0, burst_p=0.1, burst_r=0.3, jitter_s=0.05,
                   collisions="capture", range_limit_m=5000.0)
    order = np.random.default_rng(7)

    def run(sc, shuffle):
        ch = make(sc)
        events = []
        for k in range(300):
            events += ch.deliver(k)[2]
            ch.set_positions(k, _near(sc, k, {1: 10.0, 2: 1500.0, 3: 2200.0}))
            senders = [j for j in (0, 1, 2, 3) if (k + j) % 4 == 0 or k % 7 == j]
            if shuffle:
                order.shuffle(senders)
            for j in senders:
                ch.submit(k, _packet(j, k))
        return sorted((e.sender, e.receiver, e.sent_step, e.outcome, e.delay,
                       round(e.snr_db, 9)) for e in events)

    a = run(sc, shuffle=False)
    assert a == run(sc, shuffle=True)
    assert len({o for *_, o, _, _ in a}) >= 4          # the draws did something
    assert run(dataclasses.replace(sc, seed=1), shuffle=False) != a


@pytest.mark.parametrize(("settings", "message"), [
    ({"channel.acoustic.bit_rate": 0.0}, "bit_rate: must be positive"),
    ({"channel.acoustic.jitter_s": 0.1, "channel.acoustic.mac": "tdma"}, "jitter_s: only"),
    ({"channel.acoustic.slot_s": 0.3}, "slot_s: only"),
    ({"channel.acoustic.temperature_c": 40.0}, "Mackenzie"),
    ({"channel.min_delay": 2}, "min_delay: only"),
    ({"channel.acoustic.burst_p": 0.0, "channel.acoustic.burst_r": 0.0}, "never move"),
    ({"controller.nu_max": [4.0, 0.6, 0.6, 0.17, 0.35]}, "compact packet carries"),
])
def test_bad_acoustic_settings_are_refused(settings, message):
    with pytest.raises(scenario.ScenarioError, match=message):
        scenario.load("smoke-acoustic", settings)


def test_an_acoustic_table_under_the_uniform_model_is_refused():
    with pytest.raises(scenario.ScenarioError, match="only for model"):
        scenario.load("smoke-acoustic", {"channel.model": "uniform"})


def test_a_late_broadcast_goes_on_air_when_handed_over_and_ages_from_its_stamp():
    # real time: the channel gets the leader's packet of step 3 only at step 5
    sc = _scenario()
    ch = make(sc)
    events = []
    for k in range(10):
        events += _step(ch, k, _near(sc, k, {1: 10.0, 2: 20.0, 3: 30.0}), ())
        if k == 5:
            ch.submit(5, _packet(0, 3))
            assert ch._last[0].start == pytest.approx(5 * sc.dt_s)
    assert [(e.sent_step, e.outcome, e.delay) for e in events if e.receiver == 1] == [
        (3, "delivered", 4)]   # on air at 1.0 s, last bit at 1.0 + 0.198 + 0.007 s: due 7, age 4
