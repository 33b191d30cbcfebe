"""The run's random streams (uuvsim.seeds): one purpose number per use."""

from __future__ import annotations

from uuvsim import seeds


def test_every_purpose_has_a_number_of_its_own():
    purposes = {name: value for name, value in vars(seeds).items()
                if name.isupper() and isinstance(value, int)}
    assert len(purposes) >= 7
    assert len(set(purposes.values())) == len(purposes), purposes


def test_a_purpose_and_its_ids_give_one_stream():
    a = seeds.rng(0, seeds.CURRENT, 1).random(4)
    assert (a == seeds.rng(0, seeds.CURRENT, 1).random(4)).all()
    assert (a != seeds.rng(0, seeds.LINKS, 1, 0).random(4)).all()
