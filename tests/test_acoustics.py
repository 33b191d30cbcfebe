"""The physics of channel/acoustics.py against published values and hand computations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from channel import acoustics as ac


def test_mackenzie_sound_speed():
    # ~1490 m/s at 10 C, 35 ppt, the surface (issue 11); 1471 at 5 C (typical values); arlpy's
    # documented soundspeed() at its defaults (27 C, 35 ppt, 10 m) is 1539.1 m/s
    assert ac.sound_speed(10.0, 35.0, 0.0) == pytest.approx(1489.8, abs=0.2)
    assert ac.sound_speed(5.0, 35.0, 0.0) == pytest.approx(1471, abs=1.0)
    assert ac.sound_speed(27.0, 35.0, 10.0) == pytest.approx(1539.1, abs=0.05)
    depths = [0.0, 100.0, 1000.0, 4000.0]
    speeds = [ac.sound_speed(10.0, 35.0, d) for d in depths]
    assert speeds == sorted(speeds) and speeds[-1] - speeds[0] > 60    # rises with depth
    assert ac.sound_speed(10.0, 36.0, 0.0) > ac.sound_speed(10.0, 35.0, 0.0)


@pytest.mark.parametrize(("f_khz", "alpha"), [(12.0, 1.6), (25.0, 6.1), (50.0, 17.5)])
def test_thorp_absorption(f_khz, alpha):
    assert ac.thorp_db_per_km(f_khz) == pytest.approx(alpha, abs=0.1)


def test_transmission_loss_is_spreading_plus_absorption():
    tl = ac.transmission_loss_db(1000.0, 25.0, spreading=1.5)
    assert tl == pytest.approx(15.0 * 3 + ac.thorp_db_per_km(25.0))
    assert ac.transmission_loss_db(2000.0, 25.0) > tl
    # within a metre, no spreading (the reference distance); absorption over the metre only
    assert ac.transmission_loss_db(0.2, 25.0) == pytest.approx(ac.thorp_db_per_km(25.0) / 1e3)


def test_noise_and_snr_by_hand():
    # 25 kHz, shipping 0.5, wind 5 m/s: the wind term dominates,
    # 50 + 7.5 sqrt(5) + 20 log 25 - 40 log 25.4 = 38.54 dB; turbulence (-24.9 dB), shipping
    # (-7.5) and thermal (13.0) add 0.01 dB
    n = ac.noise_psd_db(25.0, shipping=0.5, wind_m_s=5.0)
    assert n == pytest.approx(38.55, abs=0.02)
    # 180 dB source, 1 km, k = 1.5, a 5 kHz band: 180 - 51.11 - (38.55 + 36.99) = 53.35 dB
    # (the note's "~53 dB at 1 km" for a plain sonar equation)
    assert ac.snr_db(180.0, 1000.0, 25.0, 5000.0, wind_m_s=5.0) == pytest.approx(53.35, abs=0.05)
    assert ac.noise_psd_db(25.0, wind_m_s=10.0) > n > ac.noise_psd_db(25.0, wind_m_s=0.0)
    with pytest.raises(ValueError, match="shipping"):
        ac.noise_psd_db(25.0, shipping=1.5)


def test_bit_error_rates():
    # the textbook point: BPSK needs Eb/N0 = 9.6 dB for a BER of 1e-5
    assert ac.bit_error_rate(10 ** 0.96, "bpsk") == pytest.approx(1e-5, rel=0.1)
    for db in (0.0, 4.0, 8.0):
        x = 10 ** (db / 10)
        assert ac.bit_error_rate(x, "bpsk") == 0.5 * math.erfc(math.sqrt(x))
        assert ac.bit_error_rate(x, "fsk") == 0.5 * math.exp(-x / 2)
        assert ac.bit_error_rate(x, "fsk") > ac.bit_error_rate(x, "bpsk")   # 3 dB and more
    assert ac.bit_error_rate(0.0, "bpsk") == 0.5
    with pytest.raises(ValueError, match="unknown modulation"):
        ac.bit_error_rate(1.0, "qam")


def test_packet_error_rate():
    assert ac.packet_error_rate(1e-3, 800) == pytest.approx(1 - (1 - 1e-3) ** 800)
    assert ac.packet_error_rate(0.0, 800) == 0.0 and ac.packet_error_rate(1.0, 8) == 1.0
    assert ac.packet_error_rate(1e-12, 8000) == pytest.approx(8e-9, rel=1e-3)   # no cancellation


def test_airtime():
    # 45 bytes at 2400 bit/s with a 50 ms preamble: 0.2 s on the medium
    assert ac.airtime_s(45, 2400.0, 0.05) == pytest.approx(0.05 + 0.15)
    with pytest.raises(ValueError):
        ac.airtime_s(10, 0.0, 0.05)


@pytest.mark.parametrize(("p", "r", "good", "bad"), [(0.05, 0.3, 0.0, 1.0), (0.2, 0.2, 0.01, 0.6)])
def test_gilbert_elliott_long_run_loss_is_its_stationary_value(p, r, good, bad):
    chain = ac.GilbertElliott(p, r, good, bad)
    rng = np.random.default_rng(7)
    n = 200_000
    lost = sum(chain.lost(rng) for _ in range(n))
    # binomial-like standard error, inflated for the chain's correlation (bursts of 1/r)
    se = math.sqrt(chain.stationary_loss * (1 - chain.stationary_loss) / n) * math.sqrt(2 / r)
    assert abs(lost / n - chain.stationary_loss) < 5 * se


def test_gilbert_elliott_losses_come_in_bursts():
    chain = ac.GilbertElliott(0.02, 0.2, 0.0, 1.0)
    rng = np.random.default_rng(3)
    runs, run = [], 0
    for _ in range(100_000):
        if chain.lost(rng):
            run += 1
        elif run:
            runs.append(run)
            run = 0
    assert np.mean(runs) == pytest.approx(1 / 0.2, rel=0.1)     # mean burst 1 / r packets
