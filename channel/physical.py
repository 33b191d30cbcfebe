"""The physical acoustic link model (``channel.model = "acoustic"``; pure: numpy, no zenoh).

Every node (the leader UUV_0 and the followers) is a half-duplex modem on one shared medium.
Time is continuous (s, from the run's start); step k begins at k T.

- **Sending.** A broadcast made at step k goes on air at k T under ``aloha`` (plus a uniform
  jitter in [0, jitter_s] from the sender's own generator), or at the start of the sender's next
  slot under ``tdma`` (slots of ``slot_s`` in the order leader, followers by id). A modem sends
  one frame at a time: a frame still waiting for the air when its sender makes a newer one is
  replaced by it (``superseded``: a prediction is worth only its newest version); a frame made
  while the previous one is on air waits for its end. It occupies the medium for its airtime,
  preamble + 8 bytes / bit rate (channel.acoustics.airtime_s); its bytes are the compact frame's
  (uuvsim.compact) or, with ``channel.packet = "float64"``, the float64 packet's.
- **Propagation.** To every other follower within ``range_limit_m`` (range at step k: a
  vehicle moves millimetres while a frame travels), it arrives after range / c (Mackenzie, at
  the mean depth of the two ends) and is received over [t_tx + r / c, t_tx + r / c + airtime],
  at the level SL - TL(r) (+ log-normal fading); the packet reaches the receiver at the step
  its last bit arrives in, rounded up: due = ceil(t_end / T), delay = due - the packet's stamp
  (k in lockstep; a late packet of a real-time run goes on air when the channel has it).
- **Fate** of the copy on a link of the graph, decided when it is due (every transmission that
  could overlap it is known by then: it went on air before the copy's end): ``lost`` by the
  link (beyond the range limit, an outage, the scenario's Bernoulli loss, the Gilbert-Elliott
  burst state, or bit errors: packet error 1 - (1 - BER(Eb/N0))^bits at the SNR over the band
  minus the implementation loss); ``half-duplex`` if the receiver was transmitting at any time
  during the reception; ``collided`` if another reception (from any node within range, on the
  graph or not, lost or not: its energy is there) overlaps it at the receiver, unless
  ``collisions = "capture"`` and it is ``capture_db`` above every overlapping one; ``late`` if
  its delay exceeds T_max; else ``delivered``.

Every draw comes from per-link generators (channel.core.link_rng) in a fixed number per packet
(fading on every link, then burst, bit errors and loss on the graph's links) and per
node (jitter), so the run is a pure function of (scenario, seed), whatever the order the
packets of a step are submitted in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from channel import acoustics
from channel.core import Channel, link_rng
from leader.path import ReferencePath
from uuvsim import seeds
from uuvsim.codec import Delivery, LinkEvent, Packet
from uuvsim.compact import size as compact_size
from uuvsim.scenario import LEADER_ID, Scenario

#: Tolerance (s) when a time falls on a step boundary.
TIME_EPS = 1e-9


@dataclass
class _Transmission:
    sender: int
    sent_step: int
    start: float
    end: float
    receptions: list[_Reception] = field(default_factory=list)


@dataclass
class _Reception:
    sender: int
    receiver: int
    sent_step: int
    start: float
    end: float
    #: Received level (dB re 1 uPa) with fading, SNR (dB) after the implementation loss.
    level_db: float
    snr_db: float
    range_m: float
    #: The graph has the link sender -> receiver (else the copy only interferes).
    edge: bool
    #: Within the range limit: the receiver hears it (and it interferes).
    audible: bool
    lost: bool
    due: int
    #: What the receiver gets if the copy arrives: only graph links carry one, until the
    #: copy's fate is settled.
    packet: Packet | None = None

    @property
    def pending(self) -> bool:
        """A copy on a graph link whose fate is not settled yet."""
        return self.packet is not None


class PhysicalChannel(Channel):
    """Range-dependent delay, airtime, SNR-driven loss, bursts, half-duplex, collisions, MAC."""

    def __init__(self, scenario: Scenario):
        super().__init__(scenario)
        self.cfg = cfg = scenario.channel.acoustic
        self.dt = scenario.dt_s
        self.path = ReferencePath(scenario.leader)
        self.edges = set(scenario.fleet.edges)
        receivers = scenario.follower_ids   # the virtual leader hears nobody
        links = [(j, i) for j in self.nodes for i in receivers if i != j]
        self.rngs = {(j, i): link_rng(scenario, j, i) for j, i in links}
        self.node_rngs = {j: seeds.rng(scenario.seed, seeds.NODES, j) for j in self.nodes}
        self.bursts = {e: acoustics.GilbertElliott(cfg.burst_p, cfg.burst_r, cfg.burst_loss_good,
                                                   cfg.burst_loss_bad)
                       for e in links if e in self.edges}
        self.noise_db = (acoustics.noise_psd_db(cfg.frequency_khz, cfg.shipping, cfg.wind_m_s)
                         + 10.0 * math.log10(cfg.bandwidth_hz))
        # TDMA slots fit a frame with one correction of eta (most have none; one that needs
        # more overruns its slot, and the overrun is on the medium like any other)
        longest = compact_size(scenario.controller.horizon, scenario.controller.relay_leader,
                               corrections=1)
        self.slot_s = cfg.slot_s or (acoustics.airtime_s(longest, cfg.bit_rate, cfg.preamble_s)
                                     + cfg.guard_s)
        self.frame_s = self.slot_s * len(self.nodes)
        self._positions: dict[int, np.ndarray] = {}
        self._step = -1
        #: The newest transmission of each node; every reception not yet settled or still able
        #: to overlap one that is not; every transmission that may overlap one of those.
        self._last: dict[int, _Transmission] = {}
        self._receptions: list[_Reception] = []
        self._transmissions: list[_Transmission] = []

    @property
    def in_flight(self) -> int:
        return sum(1 for r in self._receptions if r.pending)

    def set_positions(self, k: int, positions: dict[int, np.ndarray]) -> None:
        missing = [i for i in self.scenario.follower_ids if i not in positions]
        if missing:
            raise ValueError(f"step {k}: no position of followers {missing}")
        self._positions = {i: np.asarray(p, dtype=float)[:3] for i, p in positions.items()}
        self._positions[LEADER_ID] = self.path.sample(k * self.dt)[0][:3]
        self._step = k

    def slot_start(self, node: int, t: float) -> float:
        """The start of ``node``'s next TDMA slot at or after time ``t`` (s)."""
        offset = self.nodes.index(node) * self.slot_s
        n = math.ceil((t - offset) / self.frame_s - TIME_EPS)
        return max(n, 0) * self.frame_s + offset

    def submit(self, k: int, packet: Packet) -> None:
        """Hands the broadcast ``packet`` of its sender to its modem at step k (module
        docstring): in lockstep its own step; in real time a late one at the step it arrived
        in, while its delay still counts from its stamp."""
        if self._step != k:
            raise ValueError(f"submit at step {k}: set_positions({k}, ...) first")
        cfg, j = self.cfg, packet.sender
        received, n_bytes = self.carry(packet)
        airtime = acoustics.airtime_s(n_bytes, cfg.bit_rate, cfg.preamble_s)
        t_made = k * self.dt
        start = t_made
        if cfg.mac == "aloha" and cfg.jitter_s > 0:
            start += cfg.jitter_s * self.node_rngs[j].random()
        last = self._last.get(j)
        if last is not None and last.start > t_made + TIME_EPS:   # not on air yet: replaced
            self._supersede(last, k)
        # one frame at a time: after the end of the node's frame on air, if any
        start = max([start, *(t.end for t in self._transmissions if t.sender == j)])
        if cfg.mac == "tdma":
            start = self.slot_start(j, start)
        tx = _Transmission(j, packet.sent_step, start, start + airtime)
        self._last[j] = tx
        self._transmissions.append(tx)
        self._count(transmissions=1, bytes_sent=n_bytes)
        bits = 8 * n_bytes
        tx.receptions = [self._reception(k, tx, i, received, bits)
                         for i in self.scenario.follower_ids if i != j]
        self._receptions.extend(tx.receptions)

    def _reception(self, k: int, tx: _Transmission, i: int, received: Packet,
                   bits: int) -> _Reception:
        cfg, j = self.cfg, tx.sender
        rng = self.rngs[(j, i)]
        a, b = self._positions[j], self._positions[i]
        r = float(np.linalg.norm(a - b))
        fade = cfg.fading_sigma_db * rng.standard_normal()
        level = (cfg.source_level_db
                 - acoustics.transmission_loss_db(r, cfg.frequency_khz, cfg.spreading) + fade)
        snr = level - self.noise_db - cfg.implementation_loss_db
        c = acoustics.sound_speed(cfg.temperature_c, cfg.salinity_ppt,
                                  max(0.0, (a[2] + b[2]) / 2.0))
        start = tx.start + r / c
        end = start + (tx.end - tx.start)
        due = max(k + 1, math.ceil(end / self.dt - TIME_EPS))
        audible = r <= cfg.range_limit_m
        edge = (j, i) in self.edges
        lost = not audible
        if edge:
            self._count(sent=1)
            burst = self.bursts[(j, i)].lost(rng)
            ber = acoustics.bit_error_rate(
                acoustics.eb_n0_from_snr(10.0 ** (snr / 10.0), cfg.bandwidth_hz, cfg.bit_rate),
                cfg.modulation)
            bit_errors = rng.random() < acoustics.packet_error_rate(ber, bits)
            dropped = rng.random() < self.loss
            lost = lost or burst or bit_errors or dropped or self.down(k, j, i)
        return _Reception(j, i, tx.sent_step, start, end, level, snr, r, edge, audible, lost,
                          due, received if edge else None)

    def _supersede(self, tx: _Transmission, k: int) -> None:
        """Takes ``tx`` off the air before it started: its copies never happen."""
        gone = set(map(id, tx.receptions))
        self._receptions = [r for r in self._receptions if id(r) not in gone]
        self._transmissions.remove(tx)
        for r in tx.receptions:
            if r.edge:
                self._settle(r.sender, r.receiver, r.sent_step, "superseded", k, r.range_m,
                             r.snr_db)

    def _overlaps(self, r: _Reception) -> tuple[bool, bool]:
        """(the receiver transmitted during r, another reception collides with r)."""
        deaf = any(t.sender == r.receiver and t.start < r.end and t.end > r.start
                   for t in self._transmissions)
        others = [o.level_db for o in self._receptions
                  if o is not r and o.receiver == r.receiver and o.audible
                  and o.start < r.end and o.end > r.start]
        if not others:
            return deaf, False
        if self.cfg.collisions == "capture":
            return deaf, r.level_db - max(others) < self.cfg.capture_db
        return deaf, True

    def deliver(self, k: int) -> tuple[dict[int, list[Packet]], list[Delivery], list[LinkEvent]]:
        """The packets due at step k per receiver, what was delivered, and every event settled
        since the last call."""
        due = sorted((r for r in self._receptions if r.pending and r.due <= k),
                     key=lambda r: (r.due, r.sender, r.receiver, r.sent_step))
        out: dict[int, list[Packet]] = {}
        deliveries = []
        for r in due:
            deaf, collided = self._overlaps(r)
            outcome = ("lost" if r.lost else "half-duplex" if deaf else "collided" if collided
                       else "late" if k - r.sent_step > self.t_max else "delivered")
            self._settle(r.sender, r.receiver, r.sent_step, outcome, k, r.range_m, r.snr_db)
            if outcome == "delivered":
                out.setdefault(r.receiver, []).append(r.packet)
                deliveries.append(Delivery(r.sender, r.receiver, k - r.sent_step))
            r.packet = None   # settled
        self._prune(k * self.dt)
        return out, deliveries, self.take_events()

    def _prune(self, now: float) -> None:
        """Forgets receptions and transmissions that can no longer overlap an unsettled copy:
        those that ended before the earliest unsettled copy starts and before ``now`` (every
        later transmission goes on air after it)."""
        horizon = min([now, *(r.start for r in self._receptions if r.pending)])
        self._receptions = [r for r in self._receptions if r.pending or r.end > horizon]
        self._transmissions = [t for t in self._transmissions
                               if t.end > horizon or t is self._last.get(t.sender)]
