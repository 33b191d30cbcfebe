"""``[[faults]]``: kills, restarts, hangs and channel outages at a time."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from uuvsim.scenario.base import (
    LEADER_ID,
    ScenarioError,
)

if TYPE_CHECKING:
    from uuvsim.scenario.run import Scenario


@dataclass(frozen=True)
class Fault:
    """A fault scheduled at ``at_s`` (s, sim time).

    ``kill`` / ``restart`` / ``stop`` (SIGSTOP: hung) / ``cont`` act on follower ``target``;
    ``outage`` silences the channel for ``duration_s`` on one ``link`` [j, i] or on every link
    to and from node ``target`` (0 is the leader).
    """

    at_s: float
    action: Literal["kill", "restart", "stop", "cont", "outage"]
    target: int = -1
    link: tuple[int, int] | None = None
    duration_s: float = 0.0

    def step(self, dt: float) -> int:
        return int(round(self.at_s / dt))

    def end_step(self, dt: float) -> int:
        return int(round((self.at_s + self.duration_s) / dt))

    def check(self, where: str, scenario: Scenario) -> None:
        if not 0.0 <= self.at_s < scenario.duration_s:
            raise ScenarioError(f"{where}.at_s: must be within the run (0 to "
                                f"{scenario.duration_s} s)")
        if self.action == "outage":
            if (self.link is None) == (self.target < 0):
                raise ScenarioError(f"{where}: an outage names either a link or a target node")
            if self.link is not None and tuple(self.link) not in scenario.fleet.edges:
                raise ScenarioError(f"{where}.link: {list(self.link)} is not an edge of the graph")
            if self.target >= 0 and self.target not in (LEADER_ID, *scenario.follower_ids):
                raise ScenarioError(f"{where}.target: no node {self.target}")
            if self.duration_s <= 0:
                raise ScenarioError(f"{where}.duration_s: an outage needs a positive duration")
        else:
            if self.target not in scenario.follower_ids:
                raise ScenarioError(f"{where}.target: no follower {self.target}")
            if self.link is not None or self.duration_s:
                raise ScenarioError(f"{where}: link and duration_s are for outages only")
