"""The acoustic channel between the UUVs (pure core of the channel process).

A packet broadcast by UUV_j at step k reaches each UUV_i with an edge j -> i at step k + d,
1 <= min_delay <= d <= T_max (paper: delays are bounded integer multiples of T), unless it is
lost (Bernoulli), or falls into a scheduled outage of its link or of one of its ends. Every
link has its own generator seeded from (scenario seed, j, i) and draws the loss and the delay of
every packet, so a run does not depend on the order packets are submitted in, nor on which
other links carry traffic. A packet older than T_max on arrival is dropped as stale. The
receiver keeps only the newest packet per sender (vehicle.neighbours).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uuvsim.codec import Delivery, Packet
from uuvsim.scenario import Scenario

SEED_LINKS = 3


@dataclass
class LinkStats:
    sent: int = 0
    delivered: int = 0
    dropped: int = 0
    stale: int = 0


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


class AcousticChannel:
    """Routing by the scenario's directed graph, with per-link delay and loss."""

    def __init__(self, scenario: Scenario, delay_model=None):
        cfg = scenario.channel
        self.t_max = cfg.t_max
        self.loss = cfg.loss
        self.delay_model = delay_model or UniformDelay(cfg.min_delay, cfg.t_max)
        self.listeners = {j: scenario.listeners(j) for j in (0, *scenario.follower_ids)}
        self.rngs = {(j, i): np.random.Generator(np.random.PCG64(
            np.random.SeedSequence([scenario.seed, SEED_LINKS, j, i])))
            for j, i in scenario.fleet.edges}
        self.stats = {edge: LinkStats() for edge in scenario.fleet.edges}
        self._flight: list[_InFlight] = []
        dt = scenario.dt_s
        #: (first step, end step, link or None, node or None) of every scheduled outage.
        self.outages = [(f.step(dt), f.end_step(dt), f.link, None if f.link else f.target)
                        for f in scenario.faults if f.action == "outage"]

    def down(self, k: int, j: int, i: int) -> bool:
        """Whether the link j -> i is in an outage at step k."""
        return any(start <= k < end and (link == (j, i) or node in (j, i))
                   for start, end, link, node in self.outages)

    @property
    def in_flight(self) -> int:
        return len(self._flight)

    def submit(self, k: int, packet: Packet) -> int:
        """Sends ``packet`` (broadcast by its sender at step k) on every outgoing link.

        Returns how many copies were lost.
        """
        lost = 0
        for i in self.listeners.get(packet.sender, ()):
            rng = self.rngs[(packet.sender, i)]
            stats = self.stats[(packet.sender, i)]
            stats.sent += 1
            u = rng.random()
            d = self.delay_model.draw(rng)
            if u < self.loss or self.down(k, packet.sender, i):
                stats.dropped += 1
                lost += 1
                continue
            self._flight.append(_InFlight(k + d, packet.sender, i, k, d, packet))
        return lost

    def deliver(self, k: int) -> tuple[dict[int, list[Packet]], list[Delivery], int]:
        """The packets due at step k per receiver, what was delivered, and how many were stale."""
        due = sorted(f for f in self._flight if f.due <= k)
        self._flight = [f for f in self._flight if f.due > k]
        out: dict[int, list[Packet]] = {}
        deliveries, stale = [], 0
        for f in due:
            stats = self.stats[(f.sender, f.receiver)]
            if k - f.sent_step > self.t_max:
                stats.stale += 1
                stale += 1
                continue
            stats.delivered += 1
            out.setdefault(f.receiver, []).append(f.packet)
            deliveries.append(Delivery(f.sender, f.receiver, k - f.sent_step))
        return out, deliveries, stale

    def totals(self) -> dict[str, int]:
        return {"sent": sum(s.sent for s in self.stats.values()),
                "delivered": sum(s.delivered for s in self.stats.values()),
                "dropped": sum(s.dropped + s.stale for s in self.stats.values())}
