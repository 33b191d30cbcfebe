"""``[channel]`` and ``[channel.acoustic]``: the channel's model and the modem."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from uuvsim.scenario.base import (
    ScenarioError,
    positive_int,
)


@dataclass(frozen=True)
class AcousticConfig:
    """The physical link model (``[channel.acoustic]``, channel.physical; docs/architecture.md
    section 3). Defaults: a 25 kHz, 5 kHz-band modem at 4800 bit/s (DESERT's sample set-up) in
    temperate coastal water."""

    #: Water temperature (C) and salinity (ppt) for Mackenzie's sound speed (depth: the mean of
    #: the two ends of a link).
    temperature_c: float = 10.0
    salinity_ppt: float = 35.0
    #: Carrier frequency (kHz), band (Hz), bit rate (bit/s), preamble before the bits (s).
    frequency_khz: float = 25.0
    bandwidth_hz: float = 5000.0
    bit_rate: float = 4800.0
    preamble_s: float = 0.02
    #: Source level (dB re 1 uPa at 1 m) and spreading factor k (1.5: "practical").
    source_level_db: float = 170.0
    spreading: float = 1.5
    #: Wenz noise: shipping activity in [0, 1], wind speed (m/s).
    shipping: float = 0.5
    wind_m_s: float = 5.0
    #: Subtracted from the sonar-equation SNR for what AWGN leaves out (multipath, Doppler,
    #: synchronisation); DESERT uses 10 dB.
    implementation_loss_db: float = 10.0
    modulation: Literal["bpsk", "fsk"] = "bpsk"
    #: Log-normal fading: the received level varies by N(0, sigma^2) dB per packet and link
    #: (0: none).
    fading_sigma_db: float = 0.0
    #: Nothing is heard (nor interferes) beyond this range (m).
    range_limit_m: float = 1000.0
    #: Gilbert-Elliott burst loss per link (per packet: GOOD -> BAD with p, BAD -> GOOD with r;
    #: loss in each state). The defaults never leave GOOD.
    burst_p: float = 0.0
    burst_r: float = 1.0
    burst_loss_good: float = 0.0
    burst_loss_bad: float = 1.0
    #: Two receptions overlapping at a receiver: both lost ("destroy"), or the stronger kept
    #: when it is at least ``capture_db`` above every other ("capture").
    collisions: Literal["destroy", "capture"] = "destroy"
    capture_db: float = 6.0
    #: Medium access (channel.physical): "aloha" sends at the trigger (plus a uniform jitter in
    #: [0, jitter_s] s, per node); "tdma" gives every node (leader first, then followers by id)
    #: a slot of ``slot_s`` (0: the airtime of the longest compact frame with one correction,
    #: plus ``guard_s``) in a repeating frame, and a packet waits for its node's next slot;
    #: "reservation" (self-organising, as AIS): time in slots of ``slot_s`` (0: the airtime of
    #: a settled plan's frame with its reservation, plus ``guard_s``), every frame reserves
    #: the slots of its sender's next one, every node keeps a map of the reservations it heard;
    #: "csma": a node sends when it hears the medium free at its own position, after a
    #: deferral of slots of ``slot_s`` by ``csma_backoff``.
    mac: Literal["aloha", "tdma", "reservation", "csma"] = "aloha"
    #: CSMA's deferral: "ordered", once the medium went quiet at it, every node waits
    #: ``guard_s`` and its place in the fleet's order after the last sender it decoded, in
    #: slots of ``slot_s`` (0: channel.physical.CSMA_ORDERED_SLOT_S); "random", a random number
    #: of slots (0: channel.physical.CSMA_SLOT_S), binary exponential after a busy sense.
    csma_backoff: Literal["ordered", "random"] = "ordered"
    jitter_s: float = 0.0
    slot_s: float = 0.0
    guard_s: float = 0.01

    def check(self, where: str) -> None:
        if not 2.0 <= self.temperature_c <= 30.0 or not 25.0 <= self.salinity_ppt <= 40.0:
            raise ScenarioError(f"{where}: Mackenzie's equation holds for 2-30 C and 25-40 ppt, "
                                f"got {self.temperature_c} C, {self.salinity_ppt} ppt")
        for name in ("frequency_khz", "bandwidth_hz", "bit_rate", "range_limit_m",
                     "spreading"):
            if getattr(self, name) <= 0:
                raise ScenarioError(f"{where}.{name}: must be positive")
        for name in ("preamble_s", "fading_sigma_db", "jitter_s", "slot_s", "guard_s",
                     "wind_m_s", "implementation_loss_db", "capture_db"):
            if getattr(self, name) < 0:
                raise ScenarioError(f"{where}.{name}: must be >= 0")
        for name in ("shipping", "burst_p", "burst_r", "burst_loss_good", "burst_loss_bad"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ScenarioError(f"{where}.{name}: must be in [0, 1]")
        if self.burst_p + self.burst_r == 0:
            raise ScenarioError(f"{where}: burst_p + burst_r must be positive (the chain "
                                f"would never move)")
        if self.jitter_s and self.mac != "aloha":
            raise ScenarioError(f"{where}.jitter_s: only for mac = \"aloha\"")
        if self.csma_backoff != "ordered" and self.mac != "csma":
            raise ScenarioError(f"{where}.csma_backoff: only for mac = \"csma\"")
        if self.slot_s and self.mac == "aloha":
            raise ScenarioError(f"{where}.slot_s: only for a slotted mac (tdma, reservation, "
                                f"csma)")


@dataclass(frozen=True)
class ChannelConfig:
    """The acoustic channel (docs/architecture.md section 3)."""

    #: T_max: the longest delay in control periods (Assumption 1; paper section 4: 5).
    t_max: int
    #: "uniform": delays drawn uniformly from min_delay..t_max steps per packet and link (the
    #: paper's model); "acoustic": delays, losses and collisions from the physical link model
    #: of ``acoustic`` (a packet later than t_max steps is dropped as late).
    model: Literal["uniform", "acoustic"] = "uniform"
    min_delay: int = 1
    #: Bernoulli loss probability per packet and link (either model: on top of the physics).
    loss: float = 0.0
    #: The physical link model; filled with its defaults when ``model = "acoustic"``.
    acoustic: AcousticConfig | None = None
    #: What a packet is on the medium: "float64", the prediction as computed (the uniform
    #: model's default), or "compact", the quantised modem frame of uuvsim.compact (the
    #: acoustic model's default: its length sets the airtime). Either model takes either.
    packet: Literal["float64", "compact"] | None = None

    def __post_init__(self) -> None:
        if self.model == "acoustic" and self.acoustic is None:
            object.__setattr__(self, "acoustic", AcousticConfig())
        if self.packet is None:
            object.__setattr__(self, "packet",
                               "compact" if self.model == "acoustic" else "float64")

    def check(self, where: str) -> None:
        positive_int(self.t_max, f"{where}.t_max")
        if self.model == "uniform" and self.acoustic is not None:
            raise ScenarioError(f"{where}.acoustic: only for model = \"acoustic\" (the "
                                f"uniform model would ignore it)")
        if self.model == "acoustic":
            if self.min_delay != 1:
                raise ScenarioError(f"{where}.min_delay: only for model = \"uniform\" (the "
                                    f"acoustic model's delays come from range and airtime)")
            self.acoustic.check(f"{where}.acoustic")
        if self.min_delay == 0:
            raise ScenarioError(f"{where}.min_delay: 0 is not supported: every controller "
                                f"computes step k at the same time, so a packet sent at step k "
                                f"is heard at step k + 1 at the earliest (docs/choices.md)")
        positive_int(self.min_delay, f"{where}.min_delay")
        if self.min_delay > self.t_max:
            raise ScenarioError(f"{where}.min_delay: must not exceed t_max ({self.t_max})")
        if not 0.0 <= self.loss < 1.0:
            raise ScenarioError(f"{where}.loss: must be in [0, 1)")


# --- ocean currents (ocean.current) ---------------------------------------------------------
# Directions are in degrees clockwise from north, the way the current flows towards (Fossen's
# beta_c): 90 is a current flowing east. Velocities are NED (m/s).
