"""Physics of an underwater acoustic link (pure: math and numpy, no zenoh): the pieces of the
physical link model (channel.physical), each a textbook formula with its source.

Units: temperature in degrees C, salinity in ppt, depth and range in metres, frequency in kHz,
levels in dB re 1 uPa (noise spectral levels in dB re 1 uPa^2/Hz), bit rates in bit/s, times in
seconds.

- sound speed: Mackenzie (1981), J. Acoust. Soc. Am. 70(3), valid 2-30 C, 25-40 ppt, 0-8000 m;
- absorption: Thorp (1967), in dB/km, f in kHz (the form of Berkhovskikh & Lysanov);
- transmission loss: k 10 log10(d) + (d / 1 km) alpha(f) (k = 1 cylindrical, 2 spherical,
  1.5 "practical");
- ambient noise: the four Wenz components as Stojanovic (2007) writes them (turbulence,
  shipping with activity s in [0, 1], wind at w m/s, thermal), summed in power;
- SNR over a band B: SL - TL - (N(f) + 10 log10(B)) (passive sonar equation, noise flat over
  the band at its centre frequency);
- bit errors: BPSK 0.5 erfc(sqrt(Eb/N0)), non-coherent BFSK 0.5 exp(-Eb / (2 N0)), with
  Eb/N0 = SNR B / R; packet error 1 - (1 - BER)^bits;
- airtime: preamble + 8 bytes / bit rate;
- burst loss: a two-state Gilbert-Elliott chain per link, seeded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np


def sound_speed(temperature_c: float, salinity_ppt: float, depth_m: float) -> float:
    """c (m/s) by Mackenzie's nine-term equation."""
    t, s, d = temperature_c, salinity_ppt - 35.0, depth_m
    return (1448.96 + 4.591 * t - 5.304e-2 * t ** 2 + 2.374e-4 * t ** 3 + 1.340 * s
            + 1.630e-2 * d + 1.675e-7 * d ** 2 - 1.025e-2 * t * s - 7.139e-13 * t * d ** 3)


def thorp_db_per_km(f_khz: float) -> float:
    """Absorption alpha(f) (dB/km) by Thorp's formula, f in kHz (valid above a few hundred Hz)."""
    f2 = f_khz * f_khz
    return 0.11 * f2 / (1 + f2) + 44.0 * f2 / (4100.0 + f2) + 2.75e-4 * f2 + 0.003


def transmission_loss_db(range_m: float, f_khz: float, spreading: float = 1.5) -> float:
    """TL (dB) = k 10 log10(d / 1 m) + (d / 1 km) alpha(f); no spreading within a metre."""
    d = max(range_m, 1.0)
    return spreading * 10.0 * math.log10(d) + d / 1000.0 * thorp_db_per_km(f_khz)


def noise_psd_db(f_khz: float, shipping: float = 0.5, wind_m_s: float = 0.0) -> float:
    """Ambient noise spectral level N(f) (dB re 1 uPa^2/Hz): the Wenz components summed."""
    if not 0.0 <= shipping <= 1.0:
        raise ValueError(f"shipping activity must be in [0, 1], got {shipping}")
    if wind_m_s < 0:
        raise ValueError(f"wind speed must be >= 0, got {wind_m_s}")
    lf = math.log10(f_khz)
    turbulence = 17.0 - 30.0 * lf
    ships = 40.0 + 20.0 * (shipping - 0.5) + 26.0 * lf - 60.0 * math.log10(f_khz + 0.03)
    wind = 50.0 + 7.5 * math.sqrt(wind_m_s) + 20.0 * lf - 40.0 * math.log10(f_khz + 0.4)
    thermal = -15.0 + 20.0 * lf
    return 10.0 * math.log10(sum(10.0 ** (n / 10.0) for n in (turbulence, ships, wind, thermal)))


def snr_db(source_level_db: float, range_m: float, f_khz: float, bandwidth_hz: float,
           spreading: float = 1.5, shipping: float = 0.5, wind_m_s: float = 0.0) -> float:
    """SNR (dB) at the receiver over the band: SL - TL - (N(f) + 10 log10 B)."""
    noise = noise_psd_db(f_khz, shipping, wind_m_s) + 10.0 * math.log10(bandwidth_hz)
    return source_level_db - transmission_loss_db(range_m, f_khz, spreading) - noise


Modulation = Literal["bpsk", "fsk"]


def bit_error_rate(eb_n0: float, modulation: Modulation) -> float:
    """BER at Eb/N0 (a ratio, not dB): coherent BPSK or non-coherent binary FSK."""
    if eb_n0 < 0:
        raise ValueError(f"Eb/N0 must be >= 0, got {eb_n0}")
    if modulation == "bpsk":
        return 0.5 * math.erfc(math.sqrt(eb_n0))
    if modulation == "fsk":
        return 0.5 * math.exp(-eb_n0 / 2.0)
    raise ValueError(f"unknown modulation {modulation!r} (bpsk or fsk)")


def eb_n0_from_snr(snr: float, bandwidth_hz: float, bit_rate: float) -> float:
    """Eb/N0 (ratio) from the SNR over the band (ratio): SNR B / R."""
    return snr * bandwidth_hz / bit_rate


def packet_error_rate(ber: float, bits: int) -> float:
    """1 - (1 - BER)^bits: the packet is lost when any bit is."""
    return -math.expm1(bits * math.log1p(-ber)) if ber < 1.0 else 1.0


def airtime_s(n_bytes: int, bit_rate: float, preamble_s: float) -> float:
    """How long a packet of ``n_bytes`` occupies the medium: its preamble and its bits."""
    if n_bytes < 0 or bit_rate <= 0 or preamble_s < 0:
        raise ValueError("need n_bytes >= 0, bit_rate > 0, preamble_s >= 0")
    return preamble_s + 8.0 * n_bytes / bit_rate


@dataclass
class GilbertElliott:
    """Burst loss of one link: GOOD and BAD states, a packet lost with ``loss_good`` or
    ``loss_bad``; per packet the state moves GOOD -> BAD with ``p`` and BAD -> GOOD with ``r``.
    Draws come from the link's own generator, so links are independent and reproducible."""

    p: float
    r: float
    loss_good: float = 0.0
    loss_bad: float = 1.0
    bad: bool = False

    def __post_init__(self) -> None:
        for name in ("p", "r", "loss_good", "loss_bad"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be a probability, got {value}")
        if self.p + self.r == 0:
            raise ValueError("p + r must be positive (else the chain never moves)")

    @property
    def stationary_loss(self) -> float:
        """The long-run share of packets lost: pi_G loss_good + pi_B loss_bad."""
        pi_bad = self.p / (self.p + self.r)
        return (1.0 - pi_bad) * self.loss_good + pi_bad * self.loss_bad

    def lost(self, rng: np.random.Generator) -> bool:
        """Moves the chain one packet on and says whether that packet is lost."""
        move = rng.random()
        self.bad = (move >= self.r) if self.bad else (move < self.p)
        return bool(rng.random() < (self.loss_bad if self.bad else self.loss_good))
