"""Neighbour information (paper section 3.1): newest per sender, aged shift, extrapolation."""

import numpy as np
import pytest

from supervisor.reference import inprocess
from uuvsim import model, scenario
from uuvsim.codec import Packet
from vehicle.neighbours import NeighbourTable, operating_area, shifted


def _straight_packet(sent_step, n=15, speed=0.5, dt=0.2):
    eta = np.zeros((n + 1, 5))
    eta[:, 0] = speed * dt * np.arange(n + 1)
    nu = np.tile([speed, 0, 0, 0, 0], (n, 1))
    return Packet(sender=2, sent_step=sent_step, interval=5, eta=eta, nu=nu)


def test_shift_by_age():
    p = _straight_packet(10)
    eta, nu = shifted(p, 13, 15, 0.2)
    np.testing.assert_allclose(eta[0], p.eta[3])
    np.testing.assert_allclose(eta[12], p.eta[15])
    assert eta.shape == (16, 5) and nu.shape == (16, 5)


def test_extrapolates_with_the_last_velocity_instead_of_zeros():
    p = _straight_packet(0)
    eta, _ = shifted(p, 10, 15, 0.2)           # 10 steps old: the last 10 rows are beyond it
    np.testing.assert_allclose(eta[:, 0], 0.1 * np.arange(10, 26), atol=1e-12)
    eta, _ = shifted(p, 30, 15, 0.2)           # older than the whole horizon
    np.testing.assert_allclose(eta[:, 0], 0.1 * np.arange(30, 46), atol=1e-12)


def test_extrapolation_goes_straight_at_the_last_attitude():
    dt, r, q = 0.2, 0.05, 0.03
    eta = [np.zeros(5)]
    nu_row = np.array([0.5, 0.1, 0, q, r])
    for _ in range(15):
        eta.append(np.array(model.euler_eta(eta[-1], nu_row, dt)))
    p = Packet(sender=1, sent_step=0, interval=5, eta=np.array(eta), nu=np.tile(nu_row, (15, 1)))
    ext, _ = shifted(p, 40, 15, dt)                 # aged through an outage
    np.testing.assert_allclose(ext[:, 3:], np.tile(eta[-1][3:], (16, 1)))  # attitude held
    step = np.diff(ext[:, :3], axis=0)
    np.testing.assert_allclose(step, np.tile(step[0], (15, 1)), atol=1e-12)  # a straight line
    assert np.linalg.norm(step[0]) == pytest.approx(dt * np.hypot(0.5, 0.1))


NU_MAX = (1.5, 0.6, 0.6, 0.17, 0.35)


def _table(senders):
    return NeighbourTable(senders, t_max=5, horizon=15, max_interval=5, nu_max=NU_MAX)


def test_table_keeps_the_newest_packet_per_sender():
    table = _table((0, 2))
    table.receive([_straight_packet(7), _straight_packet(3)], 8)
    table.receive([_straight_packet(5)], 9)
    assert table.newest[2].sent_step == 7
    table.receive([Packet(9, 8, 1, np.zeros((16, 5)), np.zeros((15, 5)))], 10)
    assert 9 not in table.newest
    assert table.rejected == 0


@pytest.mark.parametrize("bad", [
    Packet(2, 7, 5, np.zeros((0, 5)), np.zeros((0, 5))),      # issue 21: empty arrays
    Packet(2, 7, 5, np.zeros((16, 5)), np.zeros((3, 5))),     # a nu plan cut short
    Packet(2, 7, 5, np.zeros((40, 5)), np.zeros((39, 5))),    # another horizon
    Packet(2, 12, 5, np.zeros((16, 5)), np.zeros((15, 5))),   # stamped after its delivery
    Packet(2, 7, 0, np.zeros((16, 5)), np.zeros((15, 5))),    # no interval rule (20) gives
    Packet(2, 7, 10**6, np.zeros((16, 5)), np.zeros((15, 5))),  # "fresh" for ever
    Packet(2, 7, 5, np.zeros((16, 5)), np.full((15, 5), 4.0)),  # faster than any plan
])
def test_a_packet_the_protocol_cannot_produce_is_dropped_and_counted(bad):
    table = _table((2,))
    table.receive([_straight_packet(5)], 10)
    table.receive([bad], 10)
    assert table.rejected == 1 and table.check(bad, 10) is not None
    assert table.newest[2].sent_step == 5                    # what it had
    eta, nu = shifted(table.newest[2], 10, 15, 0.2)          # still usable
    assert eta.shape == (16, 5)


def test_poses_outside_the_operating_area_are_dropped_and_every_honest_one_is_inside():
    """Issue 21: a member's plausible-looking lie (finite, slow) far away is dropped; the
    area is the one the scenario implies, so every pose of an honest run is inside it."""
    sc = scenario.load("smoke")
    area = operating_area(sc)
    table = NeighbourTable((2,), 5, 15, 5, NU_MAX, area)
    honest = _straight_packet(5)
    assert table.check(honest, 10) is None
    far = Packet(2, 7, 5, np.tile([area[1][0] + 1.0, 0.0, 0.0, 0.0, 0.0], (16, 1)),
                 np.zeros((15, 5)))
    assert table.check(far, 10) == "poses outside the operating area"
    run = inprocess.run(scenario.with_overrides(sc, duration_s=20.0))
    assert run["rejected_messages"]["implausible"] == 0


def test_freshness_is_interval_plus_t_max():
    table = _table((2,))
    table.receive([_straight_packet(10)], 11)     # interval 5
    assert table.fresh(2, 20) is not None
    assert table.fresh(2, 21) is None
