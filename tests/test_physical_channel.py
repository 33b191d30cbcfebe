"""The physical link model (channel.physical): range, airtime, half-duplex, collisions, MAC,
late packets, bursts, and draws that do not depend on the order packets are submitted in."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from channel import acoustics
from channel.model import make
from channel.physical import PhysicalChannel, _Frame
from uuvsim import compact, model, scenario
from uuvsim.codec import Packet
from uuvsim.path import ReferencePath

N = 15


def _scenario(**acoustic):
    settings = {f"channel.acoustic.{k}": v for k, v in acoustic.items()}
    return scenario.load("smoke-acoustic", settings)


#: A plan whose every move is wide (100 units of dnu_max / 126 up and down, the yaw rate's 60):
#: its compact frame is 38 + 69 = 107 bytes, 0.198 s at 4800 bit/s (uuvsim.compact).
_UNITS = np.array([100, 100, 100, 100, 60])
_NU = (np.arange(N) % 2)[:, None] * _UNITS * (
    np.asarray(scenario.load("smoke-acoustic").controller.dnu_max) / compact.DELTA_STEPS)
_ETA = np.zeros((N + 1, 5))
for _s in range(N):
    _ETA[_s + 1] = model.euler_eta(_ETA[_s], _NU[_s], 0.2)
FRAME_BYTES = 107


def _packet(sender, step, interval=1):
    """A plan of wide moves; with ``interval`` > 1 a held plan whose velocity is constant (its
    frame: 38 bytes, 0.083 s; under reservation one slot)."""
    if interval > 1:
        return Packet(sender, step, interval, np.zeros((N + 1, 5)), np.zeros((N, 5)))
    return Packet(sender, step, interval, _ETA, _NU)


def _leader_at(sc, k):
    return ReferencePath(sc.leader).sample(k * sc.dt_s)[0][:3]


def _near(sc, k, ranges: dict[int, float]) -> dict[int, np.ndarray]:
    """Followers placed ``ranges[i]`` metres east of the leader at step k."""
    p0 = _leader_at(sc, k)
    return {i: p0 + np.array([0.0, r, 0.0]) for i, r in ranges.items()}


def _step(ch, k, positions, senders, interval=1) -> list:
    """deliver(k), then the broadcasts of ``senders`` at step k (each announcing its next in
    ``interval`` steps); returns deliver's events."""
    events = ch.deliver(k)[2]
    ch.set_positions(k, positions)
    for j in senders:
        ch.submit(k, _packet(j, k, interval))
    return events


def _run(ch, sc, steps, schedule, ranges=None, interval=1):
    """Runs ``steps`` steps; ``schedule(k)`` gives the senders of step k. All events."""
    ranges = ranges or {1: 10.0, 2: 20.0, 3: 30.0}
    events = []
    for k in range(steps):
        events += _step(ch, k, _near(sc, k, ranges), schedule(k), interval)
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
    airtime = acoustics.airtime_s(FRAME_BYTES, cfg.bit_rate, cfg.preamble_s)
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
    assert ch.totals().bytes_sent == FRAME_BYTES and ch.totals().transmissions == 1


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
    per = acoustics.packet_error_rate(ber, 8 * FRAME_BYTES)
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
    # the longest frame with one correction of eta (120 bytes), and the guard
    assert slot == pytest.approx(acoustics.airtime_s(120, 4800, 0.02) + 0.01)
    # follower 2 is the third node (leader, 1, 2, 3): its slot starts at 2 slots in the frame
    assert ch.slot_start(2, 0.0) == pytest.approx(2 * slot)
    assert ch.slot_start(2, 2 * slot + 1e-3) == pytest.approx(2 * slot + 4 * slot)
    events = _run(ch, sc, 200, lambda k: (0, 1, 2, 3) if k % 5 == 0 else ())
    # no two nodes on air at once; a trigger that just missed its slot waits up to a frame
    # (4 x 0.23 s) and may then be late (0.92 + 0.198 s > T_max = 1 s)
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
    ({"channel.acoustic.csma_backoff": "random"}, "csma_backoff: only"),
    ({"channel.acoustic.mac": "csma", "channel.acoustic.csma_backoff": "fixed"}, "csma_backoff"),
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


# --- medium access: reservation and csma -----------------------------------------------------

def _claims_of(ch, node, sender):
    return sorted(x for x, (who, _) in ch._claims[node].items() if who == sender)


def test_a_reservation_is_honoured_by_every_node_that_heard_it():
    sc = _scenario(mac="reservation")
    ch = make(sc)
    # every node talks every 5 steps (the leader's broadcast_every, the followers' H_max), the
    # followers each in a step of their own
    events = _run(ch, sc, 400, lambda k: [j for j in (0, 1, 2, 3) if k % 5 == j], interval=5)
    # each node heard the others' reservations: a claim of every other node in its map (the
    # virtual leader's modem listens for its map too)
    for i in (0, 1, 2, 3):
        for j in {0, 1, 2, 3} - {i}:
            assert _claims_of(ch, i, j), (i, j)
    # and chose around them: once the maps are built, no two frames overlap anywhere
    frames = sorted((t.start, t.end) for t in ch._transmissions)
    assert all(b[0] >= a[1] - 1e-9 for a, b in zip(frames, frames[1:], strict=False))
    steady = [e.outcome for e in events if e.sent_step >= 100]
    assert steady and set(steady) == {"delivered"}
    # a frame takes whole slots: eight to H_max periods by default, and its guard fits
    assert ch.slot_s == pytest.approx(5 * sc.dt_s / 8)
    assert ch.slots_for(acoustics.airtime_s(38 + 2, 4800, 0.02)) == 1
    assert ch.slots_for(acoustics.airtime_s(FRAME_BYTES + 2, 4800, 0.02)) == 2
    assert ch.totals().bytes_sent == ch.totals().transmissions * (38 + 2)


def test_a_node_that_heard_nothing_of_a_reservation_may_collide_with_it():
    # follower 3 is 1200 m from followers 1 and the leader (beyond the 1000 m range limit):
    # a hidden terminal. Follower 2 sits between and hears both.
    sc = _scenario(mac="reservation")
    ch = make(sc)
    ranges = {1: 10.0, 2: 600.0, 3: 1200.0}
    events = _run(ch, sc, 600, lambda k: (0, 1, 3) if k % 5 == 0 else (), ranges, interval=5)
    # 3 never heard 1 (nor 1 heard 3): neither has a claim of the other
    assert not _claims_of(ch, 3, 1) and not _claims_of(ch, 1, 3)
    # so their frames overlap in time, and at 2, which hears both, they collide
    at_2 = _outcomes(events, (0, 2)) + _outcomes(events, (1, 2))
    assert "collided" in at_2
    # where every node hears every other, the same traffic has no collision once the maps hold
    ch = make(sc)
    events = _run(ch, sc, 600, lambda k: (0, 1, 3) if k % 5 == 0 else (), interval=5)
    assert "collided" not in [e.outcome for e in events if e.sent_step >= 200]


def _sense_at(ch, node, t):
    """Hands ``node`` a frame that senses the medium at ``t`` (s) and lets it sense once."""
    frame = _Frame(node, _packet(node, 0), FRAME_BYTES, 0.198, t)
    ch._waiting[node] = frame
    ch._sense(0, frame)
    return frame


def test_csma_defers_on_a_busy_medium_only_after_the_propagation_delay():
    sc = _scenario(mac="csma")
    ch = make(sc)
    cfg = sc.channel.acoustic
    ch.set_positions(0, _near(sc, 0, {1: 10.0, 2: 750.0, 3: 30.0}))
    ch._launch(0, 0, _packet(0, 0), FRAME_BYTES, 0.0, 0.198)     # the leader on air at t = 0
    c = acoustics.sound_speed(cfg.temperature_c, cfg.salinity_ppt, 5.0)
    delay = 750.0 / c                                             # ~0.5 s to follower 2
    # before the sound arrives, 2 hears a free medium and sends (and will collide)
    _sense_at(ch, 2, 0.5 * delay)
    assert ch._last[2].start == pytest.approx(0.5 * delay) and 2 not in ch._waiting
    assert ch.totals().backoffs == 0
    # once it has arrived, 3 (30 m: 20 ms) hears it busy and backs off past its end
    frame = _sense_at(ch, 3, 0.1)
    assert ch.totals().backoffs == 1 and 3 in ch._waiting
    assert frame.time >= 0.198 + 30.0 / c - 1e-9


#: Followers within a few metres of the leader: sound takes at most 6 ms between any two, under
#: half of CSMA's ordered slot (15 ms).
_CLOSE = {1: 3.0, 2: 6.0, 3: 9.0}


@pytest.mark.parametrize(("backoff", "bit_rate"), [("ordered", 2400.0), ("random", 4800.0)])
def test_csma_backoff_never_makes_a_frame_later_than_t_max_without_counting_it(backoff,
                                                                               bit_rate):
    sc = _scenario(mac="csma", csma_backoff=backoff, bit_rate=bit_rate)
    ch = make(sc)
    # everyone at once every 6 steps (none replaces its own waiting frame): four frames (of
    # 0.198 s at 4800 bit/s, 0.377 s at 2400) and their deferrals do not all fit in T_max = 1 s
    ranges = _CLOSE if backoff == "ordered" else None
    events = _run(ch, sc, 600, lambda k: (0, 1, 2, 3) if k % 6 == 0 else (), ranges)
    t = ch.totals()
    assert t.backoffs > 0 and t.late > 0 and t.superseded == 0
    # every copy sent is settled or still in flight, and nothing is delivered late
    assert t.sent == t.delivered + t.dropped + ch.in_flight
    assert all(e.delay <= sc.channel.t_max for e in events if e.outcome == "delivered")
    # and every frame that went on air ended within T_max steps of its stamp
    assert all(x.end <= (x.sent_step + sc.channel.t_max) * sc.dt_s + 1e-9
               for x in ch._transmissions)


def test_csma_ordered_nodes_in_range_go_in_turn_and_the_order_rotates():
    sc = _scenario(mac="csma")
    ch = make(sc)
    assert ch.slot_s == pytest.approx(0.015)
    # everyone at once every 6 steps: four frames of 0.198 s fit in T_max = 1 s one after another
    starts: dict[int, list[tuple[float, int]]] = {}
    launch = ch._launch

    def record(k, j, received, *args, **kwargs):
        starts.setdefault(received.sent_step, []).append((args[1], j))
        launch(k, j, received, *args, **kwargs)

    ch._launch = record
    events = _run(ch, sc, 600, lambda k: (0, 1, 2, 3) if k % 6 == 0 else (), _CLOSE)
    # no two frames overlap: every copy is delivered, none collides, none is late
    assert events and {e.outcome for e in events} == {"delivered"}
    frames = sorted((t.start, t.end) for t in ch._transmissions)
    assert all(b[0] >= a[1] - 1e-9 for a, b in zip(frames, frames[1:], strict=False))
    # places rotate (the next after the last sender first), so every node goes first in some
    # step (with a fixed order node 0 would always be first)
    first = {k: min(v)[1] for k, v in starts.items()}
    assert set(first.values()) == set(ch.nodes)


def test_csma_ordered_a_place_counts_from_the_last_end_of_sound_after_its_sender():
    sc = _scenario(mac="csma")
    ch = make(sc)
    cfg = sc.channel.acoustic
    ch.set_positions(0, _near(sc, 0, _CLOSE))
    ch._launch(0, 0, _packet(0, 0), FRAME_BYTES, 0.0, 0.198)     # the leader on air at t = 0
    c = acoustics.sound_speed(cfg.temperature_c, cfg.salinity_ppt, 5.0)
    quiet = {i: 0.198 + r / c for i, r in _CLOSE.items()}        # its sound gone from i
    # followers 2 and 3 sense while the leader's sound is there: busy, and each senses again
    # once it has passed
    two, three = _sense_at(ch, 2, 0.1), _sense_at(ch, 3, 0.1)
    assert ch.totals().backoffs == 2
    assert two.time == pytest.approx(quiet[2]) and three.time == pytest.approx(quiet[3])
    # then they take their places after the leader, the last sender, a guard after its sound:
    # 1 is next (place 0), 2 one slot on, 3 two
    for frame in (two, three):
        ch._sense(0, frame)
    guard = cfg.guard_s
    assert two.time == pytest.approx(quiet[2] + guard + ch.slot_s)
    assert three.time == pytest.approx(quiet[3] + guard + 2 * ch.slot_s)
    assert ch._last_sender[2] == ch._last_sender[3] == 0
    # 2 goes first and 3 hears it (3 m away: 2 ms) before its own place comes
    ch._sense(0, two)
    assert ch._last[2].start == pytest.approx(quiet[2] + guard + ch.slot_s)
    assert 2 not in ch._waiting
    ch._sense(0, three)
    assert 3 in ch._waiting and three.attempts == 2


def test_csma_ordered_a_slot_under_twice_the_sounds_time_lets_nodes_collide():
    # followers 10, 20 and 30 m from the leader: sound takes up to 20 ms between two, more than
    # half a 15 ms slot, so a node's place can come before it hears the one before it
    sc = _scenario(mac="csma")
    events = _run(make(sc), sc, 600, lambda k: (0, 1, 2, 3) if k % 6 == 0 else ())
    assert "collided" in {e.outcome for e in events}
    # a slot long enough for that spread orders them again
    sc = _scenario(mac="csma", slot_s=0.045)
    events = _run(make(sc), sc, 600, lambda k: (0, 1, 2, 3) if k % 6 == 0 else ())
    assert "collided" not in {e.outcome for e in events}


def test_the_medium_counts_offered_load_and_busy_time():
    sc = _scenario()
    ch = make(sc)
    _run(ch, sc, 51, lambda k: (0,) if k % 5 == 0 else ())   # 11 frames, deliver(50) last
    t = ch.totals()
    assert t.elapsed_s == pytest.approx(49 * sc.dt_s + sc.dt_s)
    assert t.offered_s == pytest.approx(11 * acoustics.airtime_s(FRAME_BYTES, 4800, 0.02))
    assert t.busy_s == pytest.approx(10 * acoustics.airtime_s(FRAME_BYTES, 4800, 0.02))
