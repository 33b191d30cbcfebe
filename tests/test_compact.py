"""The compact modem frame (uuvsim.compact): size, ranges, and how well a receiver rebuilds."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uuvsim import compact, model, scenario
from uuvsim.codec import Packet
from uuvsim.path import ReferencePath, leader_packet

DT, N = 0.2, 15
DNU_MAX = np.array([0.1, 0.08, 0.08, np.pi / 36, np.pi / 18])
NU_MAX = np.array([1.5, 0.6, 0.6, np.pi / 18, np.pi / 9])


def _plan(rng, sender=2, sent_step=1234, interval=3) -> Packet:
    """A prediction as the outer NMPC makes it: |nu| <= nu_max, steps within dnu_max, eta by f1."""
    nu = np.empty((N, 5))
    nu[0] = rng.uniform(-NU_MAX, NU_MAX)
    for s in range(1, N):
        nu[s] = np.clip(nu[s - 1] + rng.uniform(-DNU_MAX, DNU_MAX), -NU_MAX, NU_MAX)
    eta = np.empty((N + 1, 5))
    eta[0] = [rng.uniform(-500, 500), rng.uniform(-500, 500), rng.uniform(0, 100),
              rng.uniform(-0.3, 0.3), rng.uniform(-20, 20)]
    for s in range(N):
        eta[s + 1] = model.euler_eta(eta[s], nu[s], DT)
    return Packet(sender, sent_step, interval, eta, nu)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_a_plan_comes_back_within_half_a_unit(seed):
    codec = compact.CompactCodec(N, DT, DNU_MAX)
    p = _plan(np.random.default_rng(seed))
    frame = codec.encode(p)
    # 38 bytes and the moves: at most 8 bits each (random plans use most of them), 10 a
    # correction
    assert compact.size(N) == 38 + 70 == 108
    assert compact.size(N, moves=0) <= len(frame) <= compact.size(N, corrections=N)
    q = codec.decode(frame, p.sent_step + 4)
    assert (q.sender, q.sent_step, q.interval, q.leader) == (p.sender, p.sent_step, p.interval,
                                                             None)
    # error feedback: every nu(s) within half a unit, not a growing sum of roundings
    assert np.all(np.abs(q.nu[0] - p.nu[0]) <= compact.VELOCITY_LSB / 2 + 1e-12)
    assert np.all(np.abs(q.nu - p.nu) <= DNU_MAX / compact.DELTA_STEPS / 2 + 1e-12)
    # eta rebuilt by f1 and corrected wherever it drifts: never further off than the threshold
    # (plus half a unit of the correction)
    assert np.abs(q.eta[:, :3] - p.eta[:, :3]).max() <= (compact.CORRECTION_THRESHOLD_M
                                                         + compact.CORRECTION_LSB_M)
    assert np.abs(q.eta[:, 3:] - p.eta[:, 3:]).max() <= (compact.CORRECTION_THRESHOLD_RAD
                                                         + compact.CORRECTION_LSB_RAD)


def test_a_stamp_across_the_wrap_of_its_16_bits():
    codec = compact.CompactCodec(N, DT, DNU_MAX)
    p = _plan(np.random.default_rng(1), sent_step=65530)
    assert codec.decode(codec.encode(p), 65541).sent_step == 65530
    assert codec.decode(codec.encode(p), 65530).sent_step == 65530


def test_the_leader_reference_and_a_relayed_one():
    sc = scenario.load("sim2")
    path = ReferencePath(sc.leader)
    codec = compact.CompactCodec(N, DT, sc.controller.dnu_max)
    worst, corrected = 0.0, 0
    for k in list(range(0, 7500, 97)) + list(range(3915, 3930)):   # and across the corner
        lp = leader_packet(path, k, N, DT)
        frame = codec.encode(lp)
        corrected += bool(frame[4] & 0x04)   # the flags byte: bit 2, corrections follow
        q = codec.decode(frame, k + 2)
        worst = max(worst, np.abs(q.eta - lp.eta).max())
    # the path is not f1 of its own nu: near the spiral's end (t = 785.4 s = step 3927) its
    # pitch jumps by 0.149 rad, which only a correction carries
    assert worst <= compact.CORRECTION_THRESHOLD_M + compact.CORRECTION_LSB_M
    assert corrected >= 10
    follower = _plan(np.random.default_rng(2), sent_step=200)
    lp = leader_packet(path, 198, N, DT)
    relayed = Packet(follower.sender, 200, 3, follower.eta, follower.nu, leader=lp)
    frame = codec.encode(relayed)
    assert len(frame) == len(codec.encode(follower)) + len(codec.encode(lp))
    q = codec.decode(frame, 205)
    assert q.leader is not None and q.leader.sent_step == lp.sent_step and q.leader.sender == 0


def _settled_plan(interval: int, moves: np.ndarray) -> Packet:
    """A plan held over ``interval`` steps whose later moves are ``moves`` (units of
    dnu_max / 126, one row per step H..N-1), eta by f1 so that no correction is needed."""
    lsb = DNU_MAX / compact.DELTA_STEPS
    dnu = np.zeros((N - 1, 5))
    dnu[interval - 1:] = moves * lsb
    nu = np.vstack([[0.5, 0.0, 0.0, 0.0, 0.01], np.zeros((N - 1, 5))])
    nu[0] = np.rint(nu[0] / compact.VELOCITY_LSB) * compact.VELOCITY_LSB
    nu[1:] = nu[0] + np.cumsum(dnu, axis=0)
    eta = np.zeros((N + 1, 5))
    eta[0] = [12.0, -3.0, 20.0, 0.0, 1.0]
    for s in range(N):
        eta[s + 1] = model.euler_eta(eta[s], nu[s], DT)
    return Packet(3, 400, interval, eta, nu)


def test_held_moves_are_left_out_and_small_moves_take_few_bits():
    codec = compact.CompactCodec(N, DT, DNU_MAX)
    still = _settled_plan(5, np.zeros((N - 5, 5), dtype=int))
    assert len(codec.encode(still)) == compact.size(N, moves=0) == 38
    rng = np.random.default_rng(7)
    small = _settled_plan(5, rng.integers(-1, 2, size=(N - 5, 5)))   # within +-1 unit: 2 bits
    frame = codec.encode(small)
    widths = [compact._width(col) for col in (small.nu[5:] - small.nu[4:-1]).T]
    assert max(widths) <= 2
    assert len(frame) <= compact.size(N, moves=N - 5, width=2) == 38 + 13
    q = codec.decode(frame, 402)
    # lossless: the receiver has the plan's nu exactly (its moves are whole units)
    np.testing.assert_allclose(q.nu, small.nu, atol=1e-12)
    np.testing.assert_allclose(q.eta, small.eta, atol=compact.CORRECTION_THRESHOLD_M)
    # a plan not held (a move inside its interval) sends every move
    moved = _settled_plan(5, np.zeros((N - 5, 5), dtype=int))
    nu = moved.nu.copy()
    nu[2:, 0] += 3 * DNU_MAX[0] / compact.DELTA_STEPS
    open_loop = Packet(3, 400, 5, moved.eta, nu)
    assert len(codec.encode(open_loop)) > 38
    np.testing.assert_allclose(codec.decode(codec.encode(open_loop), 400).nu, nu, atol=1e-9)


@pytest.mark.parametrize("widths", [[0, 0, 0, 0, 0], [1, 2, 3, 8, 0], [8, 8, 8, 8, 8]])
def test_moves_pack_and_unpack(widths):
    rng = np.random.default_rng(sum(widths))
    moves = np.stack([rng.integers(-(1 << (w - 1)), 1 << (w - 1), size=9) if w
                      else np.zeros(9, dtype=int) for w in widths], axis=1)
    raw = compact._pack(moves, widths)
    assert len(raw) == (9 * sum(widths) + 7) // 8
    back, at = compact._unpack(raw, 0, 9, widths)
    assert at == len(raw)
    np.testing.assert_array_equal(back, moves)


def test_what_does_not_fit_is_refused():
    codec = compact.CompactCodec(N, DT, DNU_MAX)
    p = _plan(np.random.default_rng(3))
    fast = p.nu.copy()
    fast[:, 0] = 4.0                                   # above NU_LIMIT
    with pytest.raises(compact.CompactError, match="nu"):
        codec.encode(Packet(p.sender, p.sent_step, p.interval, p.eta, fast))
    jump = p.nu.copy()
    jump[5:, 0] += 0.5                                 # a step of 0.5 m/s: beyond dnu_max
    with pytest.raises(compact.CompactError, match=r"nu\(5\) - nu\(4\)"):
        codec.encode(Packet(p.sender, p.sent_step, p.interval, p.eta, jump))
    with pytest.raises(compact.CompactError, match="too short"):
        codec.decode(codec.encode(p)[:-1], 2000)
    with pytest.raises(compact.CompactError, match="left over"):
        codec.decode(codec.encode(p) + b"\0", 2000)
    bad = bytearray(codec.encode(p))
    bad[4] |= 0x80
    with pytest.raises(compact.CompactError, match="unknown bits"):
        codec.decode(bytes(bad), 2000)
    bad = bytearray(codec.encode(p))
    bad[37] = 0xF0                                     # the fifth move width: 15 bits
    with pytest.raises(compact.CompactError, match="at most 8 bits"):
        codec.decode(bytes(bad), 2000)


def test_the_float64_packet_size():
    p = _plan(np.random.default_rng(4))
    assert compact.float64_bytes(p) == 5 + 8 * (16 + 15) * 5 == 1245
