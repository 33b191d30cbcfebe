"""The physical acoustic link model (``channel.model = "acoustic"``; pure: numpy, no zenoh).

Every node (the leader UUV_0 and the followers) is a half-duplex modem on one shared medium.
Time is continuous (s, from the run's start); step k begins at k T.

- **Sending.** A broadcast made at step k goes on air by the medium access ``mac``:

  - ``aloha``: at k T (plus a uniform jitter in [0, jitter_s] from the sender's own generator);
  - ``tdma``: at the start of the sender's next slot (slots of ``slot_s`` in the order leader,
    followers by id);
  - ``reservation`` (self-organising TDMA, as AIS's, ITU-R M.1371): time in slots of
    ``slot_s`` from t = 0 (by default as many as fit a settled plan's frame into H_max
    control periods; :data:`SETTLED_MOVE_BITS`); a frame takes as many slots as its airtime
    plus the guard needs, and carries :data:`RESERVATION_BYTES` more: the slots of its
    sender's next frame, chosen when it goes on air among the runs free in the sender's slot
    map from the step of its next broadcast on (k + its interval: H* for a follower,
    ``broadcast_every`` for the leader) that would still end by T_max steps after that
    frame's stamp: one of the first :data:`RESERVATION_CANDIDATES` free, at random; where
    every such run is claimed, the least recently claimed. A node's slot map holds only what
    its own modem decoded: the reservations of the frames it received (a frame the graph
    does not carry to it too: any modem decodes any frame it hears; the virtual leader's
    modem listens for its map). A frame is sent in its reservation where the map still has
    it free, else in a run chosen the same way (``rescheduled``), as is a node's first frame;
  - ``csma``: the node senses the medium at its own position: busy while any other frame's
    sound is there, from its start + range / c to its end + range / c (a frame is heard only
    once its sound has arrived), and sends when it hears it free; ``csma_backoff`` decides when
    it senses:

    - ``ordered`` (the default; the broadcast-recognising access of Chlamtac, Franta and Levin,
      1979, with the alternating priorities of Kleinrock and Scholl's mini-slotted access,
      1980): once the medium has gone quiet at the node (the end of the last sound it heard,
      or of its own frame) every node has a place in the fleet's order after the sender of
      the last frame it decoded (or sent): p = (its index - that sender's index - 1) mod N, N
      nodes, leader first, followers by id (the next after the last sender first, the sender
      itself last, so that every node is first in turn). It senses ``guard_s`` + (p + m N)
      slots after that end (slots of ``slot_s``, by default :data:`CSMA_ORDERED_SLOT_S`; m
      the first cycle at or after the frame is made). Busy: once the sound it hears has
      passed (``backoffs``), it takes its place after that end; free, but some sound ended
      since it took its place: its place after that end. Nodes that decoded the same last
      frame thus go in turn, a slot apart: none chooses another's time, and each hears the one
      before it before its own place comes, where a slot is longer than twice the sound's time
      between them (a test shows the collisions of a shorter one). Nothing is drawn;
    - ``random``: a random 0..2^F - 1 slots after the frame is made (or its previous frame
      ends; slots of ``slot_s``, by default :data:`CSMA_SLOT_S`; F =
      :data:`CSMA_FIRST_EXPONENT`); busy: once the sound it hears has passed, it waits a random
      0..2^(n + B) - 1 slots (n the busy senses so far, B = :data:`CSMA_BUSY_EXPONENT`, n + B
      at most :data:`CSMA_MAX_EXPONENT`; ``backoffs``) and senses again.

    With either, a frame whose next sense would end later than T_max steps after its stamp is
    dropped, each of its copies ``late``.

  The medium accesses of ``reservation`` and ``csma`` run in time order, event by event, over
  the step just gone at the next ``deliver`` (every frame that can start before a time is known
  by then). A modem sends one frame at a time: a frame still waiting for the air when its
  sender makes a newer one is replaced by it (``superseded``: a prediction is worth only its
  newest version); a frame made while the previous one is on air waits for its end. It
  occupies the medium for its airtime, preamble + 8 bytes / bit rate
  (channel.acoustics.airtime_s); its bytes are the compact frame's (uuvsim.compact) or, with
  ``channel.packet = "float64"``, the float64 packet's.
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
packets of a step are submitted in; the medium accesses ``reservation`` and ``csma`` draw from
generators of their own (uuvsim.seeds.MAC), so they leave every other draw as it was.

The summary's channel section gives the offered load (the airtime handed to the modems per
second of the run: the sum over nodes of airtime x frames per second) and the airtime use (the
share of the time a frame was on air somewhere).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from channel import acoustics
from channel.access import (
    CSMA_FIRST_EXPONENT,
    CSMA_ORDERED_SLOT_S,
    CSMA_SLOT_S,
    RESERVATION_BYTES,
    SETTLED_MOVE_BITS,
    TIME_EPS,
    MediumAccess,
    _Frame,
)
from channel.core import Channel, link_rng
from uuvsim import seeds
from uuvsim.codec import Delivery, LinkEvent, Packet
from uuvsim.compact import size as compact_size
from uuvsim.path import ReferencePath
from uuvsim.scenario import LEADER_ID, Scenario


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
    #: ``reservation``: the slots (first, count) the frame reserves, whether the receiver's
    #: slot map has taken the copy in yet, and for a copy the graph does not carry the chance
    #: that its bits are in error (the graph's copies drew theirs: ``lost``).
    reserved: tuple[int, int] | None = None
    heard: bool = True
    error_rate: float = 0.0

    @property
    def pending(self) -> bool:
        """A copy on a graph link whose fate is not settled yet."""
        return self.packet is not None


class PhysicalChannel(MediumAccess, Channel):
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
        c = scenario.controller
        if cfg.slot_s:
            self.slot_s = cfg.slot_s
        elif cfg.mac == "tdma":
            # TDMA slots fit the longest frame with one correction (most have none; one that
            # needs more overruns its slot, and the overrun is on the medium like any other)
            longest = compact_size(c.horizon, c.relay_leader, corrections=1)
            self.slot_s = acoustics.airtime_s(longest, cfg.bit_rate, cfg.preamble_s) + cfg.guard_s
        elif cfg.mac == "csma":
            self.slot_s = CSMA_ORDERED_SLOT_S if cfg.csma_backoff == "ordered" else CSMA_SLOT_S
        else:   # reservation (and aloha, which has no slots)
            # as many slots as fit a settled plan's frame into H_max control periods (a whole
            # number per broadcast interval of a settled fleet)
            settled = compact_size(c.horizon, c.relay_leader, moves=c.horizon - c.h_max,
                                   width=SETTLED_MOVE_BITS) + RESERVATION_BYTES
            need = acoustics.airtime_s(settled, cfg.bit_rate, cfg.preamble_s) + cfg.guard_s
            period = c.h_max * scenario.dt_s
            self.slot_s = period / max(1, math.floor(period / need + TIME_EPS))
        self.frame_s = self.slot_s * len(self.nodes)
        self._ordered = cfg.mac == "csma" and cfg.csma_backoff == "ordered"
        self._positions: dict[int, np.ndarray] = {}
        self._step = -1
        #: The newest transmission of each node; every reception not yet settled or still able
        #: to overlap one that is not; every transmission that may overlap one of those.
        self._last: dict[int, _Transmission] = {}
        self._receptions: list[_Reception] = []
        self._transmissions: list[_Transmission] = []
        #: The time (s) up to which the medium's busy time is counted.
        self._busy_mark = 0.0
        #: reservation and csma: each node's frame waiting for the air, and their generators;
        #: reservation: each node's slot map (slot -> (the node that claimed it, when the claim
        #: was heard)) and its own reservation for its next frame (first slot, count).
        self._waiting: dict[int, _Frame] = {}
        self.mac_rngs = {j: seeds.rng(scenario.seed, seeds.MAC, j) for j in self.nodes}
        self._heard_rngs: dict[tuple[int, int], np.random.Generator] = {}
        self._claims: dict[int, dict[int, tuple[int, float]]] = {j: {} for j in self.nodes}
        self._reserved: dict[int, tuple[int, int]] = {}
        #: csma ordered: each node's last end of sound (s; its own frames' too), the sender of
        #: the last frame it decoded (or sent; -1: none yet), and the sounds it hears after
        #: that (every frame on air so far: its end, and the copy at it, None for its own).
        self._quiet: dict[int, float] = {j: 0.0 for j in self.nodes}
        self._last_sender: dict[int, int] = {j: -1 for j in self.nodes}
        self._ends: dict[int, list[tuple[float, int, _Reception | None]]] = {
            j: [] for j in self.nodes}

    @property
    def in_flight(self) -> int:
        """Copies on the graph's links not settled yet (those of waiting frames included)."""
        waiting = sum(len(self.listeners[f.sender]) for f in self._waiting.values())
        return sum(1 for r in self._receptions if r.pending) + waiting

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
        if cfg.mac == "reservation":
            n_bytes += RESERVATION_BYTES
        airtime = acoustics.airtime_s(n_bytes, cfg.bit_rate, cfg.preamble_s)
        self._count(offered_s=airtime)
        t_made = k * self.dt
        if cfg.mac in ("reservation", "csma"):
            waiting = self._waiting.pop(j, None)
            if waiting is not None:   # replaced: the newer frame may take its slots
                self._drop(waiting, "superseded", k)
                if cfg.mac == "reservation":
                    self._reserved[j] = (waiting.slot, waiting.slots)
            frame = _Frame(j, received, n_bytes, airtime, self._free_at(j, t_made))
            if self._ordered:
                frame.quiet = self._quiet_at(j, frame.time)
                frame.time = self._place(j, frame.quiet, frame.time)
            elif cfg.mac == "csma":
                first = int(self.mac_rngs[j].integers(2 ** CSMA_FIRST_EXPONENT))
                frame.time += first * self.slot_s
            else:
                frame.slots = self.slots_for(airtime)
                frame.slot = self._first_slot(frame)
                frame.time = frame.slot * self.slot_s
            self._waiting[j] = frame
            return
        start = t_made
        if cfg.mac == "aloha" and cfg.jitter_s > 0:
            start += cfg.jitter_s * self.node_rngs[j].random()
        last = self._last.get(j)
        if last is not None and last.start > t_made + TIME_EPS:   # not on air yet: replaced
            self._supersede(last, k)
        start = self._free_at(j, start)
        if cfg.mac == "tdma":
            start = self.slot_start(j, start)
        self._launch(k, j, received, n_bytes, start, airtime)

    def _free_at(self, j: int, t: float) -> float:
        """The first time at or after ``t`` that ``j``'s modem is not sending (one frame at a
        time: after the end of its frame on air, if any)."""
        return max([t, *(x.end for x in self._transmissions if x.sender == j)])

    def _launch(self, k: int, j: int, received: Packet, n_bytes: int, start: float,
                airtime: float, reserved: tuple[int, int] | None = None) -> None:
        """Puts a frame of ``j`` on air at ``start`` (s): its copies to every follower, and to
        the virtual leader's modem for its slot map (``reservation``) or its carrier sense
        (``csma``)."""
        tx = _Transmission(j, received.sent_step, start, start + airtime)
        self._last[j] = tx
        self._transmissions.append(tx)
        self._count(transmissions=1, bytes_sent=n_bytes)
        bits = 8 * n_bytes
        listeners = [i for i in self.nodes if i != j   # the leader's modem: its map, its sense
                     and (i != LEADER_ID or self.cfg.mac in ("reservation", "csma"))]
        tx.receptions = [self._reception(k, tx, i, received, bits, reserved) for i in listeners]
        self._receptions.extend(tx.receptions)
        if self._ordered:
            self._ends[j].append((tx.end, j, None))
            for r in tx.receptions:
                if r.audible:
                    self._ends[r.receiver].append((r.end, j, r))

    def _reception(self, k: int, tx: _Transmission, i: int, received: Packet, bits: int,
                   reserved: tuple[int, int] | None) -> _Reception:
        cfg, j = self.cfg, tx.sender
        rng = self.rngs[(j, i)] if i != LEADER_ID else self._heard_rng(j, i)
        a, b = self._positions[j], self._positions[i]
        r = float(np.linalg.norm(a - b))
        fade = cfg.fading_sigma_db * rng.standard_normal()
        level = (cfg.source_level_db
                 - acoustics.transmission_loss_db(r, cfg.frequency_khz, cfg.spreading) + fade)
        snr = level - self.noise_db - cfg.implementation_loss_db
        start = tx.start + self._travel_s(a, b)
        end = start + (tx.end - tx.start)
        due = max(k + 1, math.ceil(end / self.dt - TIME_EPS))
        audible = r <= cfg.range_limit_m
        edge = (j, i) in self.edges
        lost = not audible
        mapped = reserved is not None
        error_rate = 0.0   # needed for the graph's copies, and for the others a map takes in
        if edge or mapped or self._ordered:
            ber = acoustics.bit_error_rate(
                acoustics.eb_n0_from_snr(10.0 ** (snr / 10.0), cfg.bandwidth_hz, cfg.bit_rate),
                cfg.modulation)
            error_rate = acoustics.packet_error_rate(ber, bits)
        if edge:
            self._count(sent=1)
            burst = self.bursts[(j, i)].lost(rng)
            bit_errors = rng.random() < error_rate
            dropped = rng.random() < self.loss
            lost = lost or burst or bit_errors or dropped or self.down(k, j, i)
        elif self.down(k, j, i):
            lost = True
        return _Reception(j, i, tx.sent_step, start, end, level, snr, r, edge, audible, lost,
                          due, received if edge else None, reserved, heard=not mapped,
                          error_rate=error_rate)

    def _travel_s(self, a: np.ndarray, b: np.ndarray) -> float:
        """How long sound takes from position a to b (m, NED): range / c, Mackenzie's c at the
        mean depth of the two."""
        cfg = self.cfg
        c = acoustics.sound_speed(cfg.temperature_c, cfg.salinity_ppt,
                                  max(0.0, (a[2] + b[2]) / 2.0))
        return float(np.linalg.norm(a - b)) / c

    def _heard_rng(self, j: int, i: int) -> np.random.Generator:
        """The generator of what ``i``'s modem decodes of ``j``'s frames off the graph (its
        slot map; and the virtual leader's fading)."""
        rng = self._heard_rngs.get((j, i))
        if rng is None:
            rng = self._heard_rngs[(j, i)] = seeds.rng(self.scenario.seed, seeds.MAC, j, i)
        return rng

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
        # sound that only touches r (within TIME_EPS: a frame that starts as another's tail
        # passes, along a line) does not overlap it
        deaf = any(t.sender == r.receiver and t.start < r.end - TIME_EPS
                   and t.end > r.start + TIME_EPS for t in self._transmissions)
        others = [o.level_db for o in self._receptions
                  if o is not r and o.receiver == r.receiver and o.audible
                  and o.start < r.end - TIME_EPS and o.end > r.start + TIME_EPS]
        if not others:
            return deaf, False
        if self.cfg.collisions == "capture":
            return deaf, r.level_db - max(others) < self.cfg.capture_db
        return deaf, True

    def deliver(self, k: int) -> tuple[dict[int, list[Packet]], list[Delivery], list[LinkEvent]]:
        """The packets due at step k per receiver, what was delivered, and every event settled
        since the last call."""
        now = k * self.dt
        if self.cfg.mac in ("reservation", "csma"):
            self._run_access(max(k - 1, 0), now)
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
        self._count_busy(now)
        self._prune(now)
        return out, deliveries, self.take_events()

    def _count_busy(self, now: float) -> None:
        """Adds the time up to ``now`` that some frame was on air (every frame that starts
        before ``now`` is known by the time of deliver)."""
        spans = sorted((max(t.start, self._busy_mark), min(t.end, now))
                       for t in self._transmissions if t.end > self._busy_mark and t.start < now)
        busy, reach = 0.0, self._busy_mark
        for a, b in spans:
            a = max(a, reach)
            if b > a:
                busy, reach = busy + b - a, b
        self._count(busy_s=busy)
        self._busy_mark = max(self._busy_mark, now)
        self._counts["elapsed_s"] = self._busy_mark

    def _prune(self, now: float) -> None:
        """Forgets receptions and transmissions that can no longer overlap an unsettled copy:
        those that ended before the earliest unsettled copy starts and before ``now`` (every
        later transmission goes on air after it). A copy a slot map has not taken in yet is
        unsettled too."""
        horizon = min([now, *(r.start for r in self._receptions
                              if r.pending or not r.heard)])
        self._receptions = [r for r in self._receptions
                            if r.pending or not r.heard or r.end > horizon]
        self._transmissions = [t for t in self._transmissions
                               if t.end > horizon or t is self._last.get(t.sender)]
