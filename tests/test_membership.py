"""The membership rules both runners follow (uuvsim.membership)."""

from __future__ import annotations

from uuvsim import membership, topics
from uuvsim.membership import Members


def test_a_vehicle_that_leaves_takes_part_again_only_from_its_join_step():
    m = Members([1, 2, 3])
    assert m.at(0) == {1, 2, 3}
    assert m.leave(2) and not m.leave(2)          # its departure is announced once
    assert not m.leave(9)                         # not of this run
    assert m.at(10) == {1, 3}
    step = membership.join_step(10)
    assert step == 10 + topics.JOIN_MARGIN
    m.join(2, step)
    assert not m.member(2, step - 1) and m.member(2, step)
    # one that left before it took part again is about to join: its departure counts
    m.join(3, 40)
    assert m.leave(3) and not m.member(3, 50)

