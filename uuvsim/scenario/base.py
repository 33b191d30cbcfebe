"""The scenario's shared vocabulary: its error, the leader's id, vector types, the solvers."""

from __future__ import annotations

import typing
from typing import Literal

Vec5 = tuple[float, float, float, float, float]
Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
#: Node id of the virtual leader UUV_0 (paper section 4).
LEADER_ID = 0
#: Largest gap (m) allowed where two segments of the leader's path join.
JOINT_TOLERANCE_M = 1e-6


#: The outer NMPC solvers (``controller.solver``, ``--solver``).
Solver = Literal["gauss-newton", "ipopt"]
SOLVERS: tuple[str, ...] = typing.get_args(Solver)


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file and the key."""


def positive_int(value: int, where: str) -> None:
    if value < 1:
        raise ScenarioError(f"{where}: must be >= 1, got {value}")
