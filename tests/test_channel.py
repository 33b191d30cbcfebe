"""The uniform (paper) channel: bounded delays, routing, loss, seeded per link."""

import dataclasses

import numpy as np

from channel.core import UniformChannel
from supervisor.results.summary import channel_section
from uuvsim.codec import Packet


def _packet(sender, step):
    return Packet(sender, step, 1, np.zeros((16, 5)), np.zeros((15, 5)))


def _run(channel, steps, senders):
    got = []
    for k in range(steps):
        inbox, deliveries, _ = channel.deliver(k)
        got += [(k, d.sender, d.receiver, d.delay) for d in deliveries]
        for j in senders:
            channel.submit(k, _packet(j, k))
    return got


def test_delays_are_bounded_and_routed_by_the_graph(smoke):
    got = _run(UniformChannel(smoke), 200, (0, 1, 2, 3))
    assert {(s, r) for _, s, r, _ in got} == set(smoke.fleet.edges)
    delays = [d for *_, d in got]
    assert min(delays) == 1 and max(delays) == smoke.channel.t_max
    assert len(set(delays)) == smoke.channel.t_max       # all of 1..T_max occur


def test_same_seed_same_delays_whatever_the_order(smoke):
    a = _run(UniformChannel(smoke), 100, (0, 1, 2, 3))
    b = _run(UniformChannel(smoke), 100, (3, 2, 1, 0))
    assert a == b
    c = _run(UniformChannel(dataclasses.replace(smoke, seed=1)), 100, (0, 1, 2, 3))
    assert a != c


def test_a_silent_link_does_not_change_the_others(smoke):
    with_3 = _run(UniformChannel(smoke), 100, (0, 1, 2, 3))
    without_3 = _run(UniformChannel(smoke), 100, (0, 1, 2))
    assert [g for g in with_3 if g[1] != 3] == without_3


def test_loss(smoke):
    lossy = dataclasses.replace(smoke, channel=dataclasses.replace(smoke.channel, loss=0.3))
    ch = UniformChannel(lossy)
    _run(ch, 400, (0, 1, 2, 3))
    t = ch.totals()
    assert 0.25 < t.dropped / t.sent < 0.35
    assert t.lost == t.dropped and t.collided == t.late == 0
    section = channel_section(t)
    assert section["lost"] == t.lost and section["delivered"] == t.delivered
    assert 1 <= section["mean_delay_steps"] <= smoke.channel.t_max
    assert section["mean_packet_bytes"] == 5 + 8 * (16 + 15) * 5


def test_every_copy_gets_one_event(smoke):
    ch = UniformChannel(smoke)
    events = []
    for k in range(60):
        events += ch.deliver(k)[2]
        for j in (0, 1, 2, 3):
            ch.submit(k, _packet(j, k))
    t = ch.totals()
    assert len(events) == t.sent - ch.in_flight
    assert sum(e.outcome == "delivered" for e in events) == t.delivered
    assert all(e.range_m is None for e in events)       # the uniform model knows no ranges


def test_a_late_broadcast_keeps_the_delay_of_its_stamp(smoke):
    # real time hands a late packet over at a later step: its delay counts from its own step
    early, late = UniformChannel(smoke), UniformChannel(smoke)
    early.submit(3, _packet(0, 3))
    late.submit(6, _packet(0, 3))
    assert [(f.due, f.sent_step) for f in early._flight] == [
        (f.due, f.sent_step) for f in late._flight]
