"""The acoustic channel core: bounded delays, routing, loss, seeded per link."""

import dataclasses

import numpy as np

from channel.core import AcousticChannel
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
    got = _run(AcousticChannel(smoke), 200, (0, 1, 2, 3))
    assert {(s, r) for _, s, r, _ in got} == set(smoke.fleet.edges)
    delays = [d for *_, d in got]
    assert min(delays) == 1 and max(delays) == smoke.channel.t_max
    assert len(set(delays)) == smoke.channel.t_max       # all of 1..T_max occur


def test_same_seed_same_delays_whatever_the_order(smoke):
    a = _run(AcousticChannel(smoke), 100, (0, 1, 2, 3))
    b = _run(AcousticChannel(smoke), 100, (3, 2, 1, 0))
    assert a == b
    c = _run(AcousticChannel(dataclasses.replace(smoke, seed=1)), 100, (0, 1, 2, 3))
    assert a != c


def test_a_silent_link_does_not_change_the_others(smoke):
    with_3 = _run(AcousticChannel(smoke), 100, (0, 1, 2, 3))
    without_3 = _run(AcousticChannel(smoke), 100, (0, 1, 2))
    assert [g for g in with_3 if g[1] != 3] == without_3


def test_loss(smoke):
    lossy = dataclasses.replace(smoke, channel=dataclasses.replace(smoke.channel, loss=0.3))
    ch = AcousticChannel(lossy)
    _run(ch, 400, (0, 1, 2, 3))
    t = ch.totals()
    assert 0.25 < t["dropped"] / t["sent"] < 0.35
