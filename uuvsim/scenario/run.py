"""The whole scenario of a run: every subsystem's table, checked together."""

from __future__ import annotations

from dataclasses import dataclass, field

from uuvsim.scenario.base import (
    ScenarioError,
)
from uuvsim.scenario.channel import ChannelConfig
from uuvsim.scenario.controller import ControllerConfig
from uuvsim.scenario.faults import Fault
from uuvsim.scenario.fleet import FleetConfig, Follower, check_fleet
from uuvsim.scenario.leader import LeaderConfig, check_leader
from uuvsim.scenario.ocean import OceanConfig
from uuvsim.scenario.plant import PlantConfig


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    seed: int
    #: T, the control period (s).
    dt_s: float
    duration_s: float
    controller: ControllerConfig
    plant: PlantConfig
    channel: ChannelConfig
    leader: LeaderConfig
    fleet: FleetConfig
    faults: tuple[Fault, ...] = ()
    ocean: OceanConfig = field(default_factory=OceanConfig)

    @property
    def steps(self) -> int:
        """Number of control periods in the run."""
        return int(round(self.duration_s / self.dt_s))

    @property
    def follower_ids(self) -> tuple[int, ...]:
        return tuple(f.id for f in self.fleet.followers)

    def follower(self, i: int) -> Follower:
        for f in self.fleet.followers:
            if f.id == i:
                return f
        raise KeyError(f"no follower {i} in scenario {self.name!r}")

    def neighbours(self, i: int) -> tuple[int, ...]:
        """N_i = {j : j -> i}: the nodes UUV_i hears, sorted (paper section 2.2)."""
        return tuple(sorted(j for j, k in self.fleet.edges if k == i))

    def listeners(self, j: int) -> tuple[int, ...]:
        """The nodes that hear UUV_j, sorted."""
        return tuple(sorted(k for s, k in self.fleet.edges if s == j))

    def check(self, where: str = "scenario") -> None:
        if self.dt_s <= 0:
            raise ScenarioError(f"dt_s: the control period must be positive, got {self.dt_s}")
        if self.duration_s <= 0:
            raise ScenarioError(f"duration_s: must be positive, got {self.duration_s}")
        if self.seed < 0:
            raise ScenarioError(f"seed: must be >= 0, got {self.seed}")
        self.controller.check("controller")
        self.plant.check("plant")
        self.channel.check("channel")
        self.ocean.check("ocean")
        check_leader(self.leader)
        check_fleet(self.fleet)
        for n, fault in enumerate(self.faults):
            fault.check(f"faults[{n}]", self)

