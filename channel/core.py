"""The acoustic channel between the UUVs (pure core of the channel process).

Two link models share the routing, the outages, the packet format and the counting here
(``channel.model``, docs/architecture.md section 3):

- :class:`UniformChannel`, the paper's: a packet broadcast by UUV_j at step k reaches each UUV_i
  with an edge j -> i at step k + d, 1 <= min_delay <= d <= T_max (delays are bounded integer
  multiples of T), unless it is lost (Bernoulli) or falls into a scheduled outage of its link
  or of one of its ends. Every link has its own generator seeded from (scenario seed, j, i)
  and draws the loss and the delay of every packet, so a run does not depend on the order
  packets are submitted in, nor on which other links carry traffic. A packet older than T_max
  on arrival is dropped as stale.
- :class:`channel.physical.PhysicalChannel`: range, airtime, SNR, collisions, half-duplex and
  a MAC (``model = "acoustic"``).

:func:`make` builds the scenario's. Per step the runner calls ``set_positions(k, ...)`` (the
physical model needs them), ``submit(k, packet)`` for every broadcast of step k, then
``deliver(k + 1)``. The receiver keeps only the newest packet per sender (vehicle.neighbours).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from uuvsim import seeds
from uuvsim.codec import OUTCOME_FIELDS, ChannelTotals, Delivery, LinkEvent, Packet
from uuvsim.compact import CompactCodec, float64_bytes
from uuvsim.scenario import LEADER_ID, Scenario


@dataclass(order=True)
class _InFlight:
    due: int
    sender: int
    receiver: int
    sent_step: int
    delay: int = field(compare=False)
    packet: Packet = field(compare=False)


class UniformDelay:
    """d ~ U{min_delay..t_max} per packet (paper section 4: random, bounded delays)."""

    def __init__(self, min_delay: int, t_max: int):
        self.min_delay, self.t_max = min_delay, t_max

    def draw(self, rng: np.random.Generator) -> int:
        return int(rng.integers(self.min_delay, self.t_max + 1))


def link_rng(scenario: Scenario, j: int, i: int) -> np.random.Generator:
    """The generator of the link j -> i: its own stream, seeded from (seed, j, i)."""
    return seeds.rng(scenario.seed, seeds.LINKS, j, i)


class Channel:
    """What both link models share: the graph, the outages, the packet format, the counts."""

    def __init__(self, scenario: Scenario):
        cfg = scenario.channel
        self.scenario = scenario
        self.t_max = cfg.t_max
        self.loss = cfg.loss
        self.nodes = (LEADER_ID, *scenario.follower_ids)
        self.listeners = {j: scenario.listeners(j) for j in self.nodes}
        self.codec = (CompactCodec(scenario.controller.horizon, scenario.dt_s,
                                   scenario.controller.dnu_max)
                      if cfg.packet == "compact" else None)
        self._counts = {f.name: f.default for f in dataclasses.fields(ChannelTotals)}
        self._events: list[LinkEvent] = []
        dt = scenario.dt_s
        #: (first step, end step, link or None, node or None) of every scheduled outage.
        self.outages = [(f.step(dt), f.end_step(dt), f.link, None if f.link else f.target)
                        for f in scenario.faults if f.action == "outage"]

    def down(self, k: int, j: int, i: int) -> bool:
        """Whether the link j -> i is in an outage at step k."""
        return any(start <= k < end and (link == (j, i) or node in (j, i))
                   for start, end, link, node in self.outages)

    def set_positions(self, k: int, positions: dict[int, np.ndarray]) -> None:
        """The followers' NED positions (m) at step k; the uniform model does not need them."""

    def carry(self, packet: Packet) -> tuple[Packet, int]:
        """What the receivers of ``packet`` get, and the length (bytes) of what goes on the
        medium: the packet itself (float64), or what they rebuild from its compact frame. The
        frame is decoded once, here: every receiver rebuilds the same packet (its 16-bit stamp
        resolves alike within 65536 steps of the sending), and the rebuilt error is counted."""
        if self.codec is None:
            return packet, float64_bytes(packet)
        raw = self.codec.encode(packet)
        rebuilt = self.codec.decode(raw, packet.sent_step)
        for a, b in ((packet, rebuilt), (packet.leader, rebuilt.leader)):
            if a is not None:
                off = np.abs(b.eta - a.eta)
                c = self._counts
                c["rebuilt_error_m"] = max(c["rebuilt_error_m"], float(off[:, :3].max()))
                c["rebuilt_error_rad"] = max(c["rebuilt_error_rad"], float(off[:, 3:].max()))
        return rebuilt, len(raw)

    def _count(self, **add: int) -> None:
        for name, n in add.items():
            self._counts[name] += n

    def _settle(self, sender: int, receiver: int, sent_step: int, outcome: str, step: int,
                range_m: float | None = None, snr_db: float | None = None) -> None:
        """Counts the fate of one packet copy and keeps its event for the next report."""
        delay = step - sent_step if outcome == "delivered" else 0
        self._counts[OUTCOME_FIELDS[outcome]] += 1
        if outcome == "delivered":
            self._counts["delay_sum"] += delay
            self._counts["delay_max"] = max(self._counts["delay_max"], delay)
        self._events.append(LinkEvent(sender, receiver, sent_step, outcome, delay,
                                      None if range_m is None else float(range_m),
                                      None if snr_db is None else float(snr_db)))

    def take_events(self) -> list[LinkEvent]:
        """The events settled since the last call, in the order they were settled."""
        out, self._events = self._events, []
        return out

    def totals(self) -> ChannelTotals:
        return ChannelTotals(**self._counts)


class UniformChannel(Channel):
    """The paper's channel: routing by the directed graph, per-link uniform delay and loss."""

    def __init__(self, scenario: Scenario, delay_model=None):
        super().__init__(scenario)
        cfg = scenario.channel
        self.delay_model = delay_model or UniformDelay(cfg.min_delay, cfg.t_max)
        self.rngs = {(j, i): link_rng(scenario, j, i) for j, i in scenario.fleet.edges}
        self._flight: list[_InFlight] = []

    @property
    def in_flight(self) -> int:
        return len(self._flight)

    def submit(self, k: int, packet: Packet) -> None:
        """Sends ``packet`` on every outgoing link. k: the step the channel has it (its own
        step in lockstep, later in real time for a late one); the delay counts from its
        stamp, as the paper's bounded delay does."""
        sent = packet.sent_step
        received, n_bytes = self.carry(packet)
        self._count(transmissions=1, bytes_sent=n_bytes)
        for i in self.listeners.get(packet.sender, ()):
            rng = self.rngs[(packet.sender, i)]
            self._count(sent=1)
            u = rng.random()
            d = self.delay_model.draw(rng)
            if u < self.loss or self.down(sent, packet.sender, i):
                self._settle(packet.sender, i, sent, "lost", k)
                continue
            self._flight.append(_InFlight(sent + d, packet.sender, i, sent, d, received))

    def deliver(self, k: int) -> tuple[dict[int, list[Packet]], list[Delivery], list[LinkEvent]]:
        """The packets due at step k per receiver, what was delivered, and every event settled
        since the last call (the losses of the submits before it, then these deliveries)."""
        due = sorted(f for f in self._flight if f.due <= k)
        self._flight = [f for f in self._flight if f.due > k]
        out: dict[int, list[Packet]] = {}
        deliveries = []
        for f in due:
            if k - f.sent_step > self.t_max:
                self._settle(f.sender, f.receiver, f.sent_step, "stale", k)
                continue
            self._settle(f.sender, f.receiver, f.sent_step, "delivered", k)
            out.setdefault(f.receiver, []).append(f.packet)
            deliveries.append(Delivery(f.sender, f.receiver, k - f.sent_step))
        return out, deliveries, self.take_events()
