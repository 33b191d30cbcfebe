"""``[plant]``: the true plants the ocean integrates."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from uuvsim.scenario.base import (
    ScenarioError,
    positive_int,
)


@dataclass(frozen=True)
class PlantConfig:
    """The true plants the ocean integrates."""

    #: Fraction f: every model coefficient is scaled by U[1-f, 1+f] (paper Simulation 2: 0.15).
    perturbation: float = 0.0
    disturbance: Literal["none", "eq42"] = "none"
    #: RK4 sub-steps per control period.
    substeps: int = 4
    #: Thrust applied to a vehicle that sent no command for a step: zero it or hold the last.
    silent_thrust: Literal["zero", "hold"] = "zero"

    def check(self, where: str) -> None:
        if not 0.0 <= self.perturbation < 1.0:
            raise ScenarioError(f"{where}.perturbation: must be in [0, 1)")
        positive_int(self.substeps, f"{where}.substeps")
