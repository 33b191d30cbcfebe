"""``[leader]``: the virtual leader's path segments and broadcasts."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from uuvsim.scenario.base import (
    JOINT_TOLERANCE_M,
    ScenarioError,
    Vec2,
    Vec3,
    positive_int,
)
from uuvsim.segment import segment_position


@dataclass(frozen=True)
class Segment:
    """One piece of the leader's path, valid until ``until_s`` (s, absolute sim time).

    ``helix``: x = cx + radius sin(omega t + phase), y = cy + radius cos(omega t + phase),
    z = z0 + z_rate t (paper eqs. 41, 43, 45). ``line``: p = start + velocity (t - t_start)
    (eqs. 44, 46), with t_start the end of the previous segment (0 for the first). The formulas
    are uuvsim.segment's: the schema holds the data and its checks.
    """

    kind: Literal["helix", "line"]
    until_s: float
    center: Vec2 = (0.0, 0.0)
    radius: float = 0.0
    omega: float = 0.0
    phase: float = 0.0
    z0: float = 0.0
    z_rate: float = 0.0
    start: Vec3 = (0.0, 0.0, 0.0)
    velocity: Vec3 = (0.0, 0.0, 0.0)

    def check(self, where: str) -> None:
        if self.kind == "helix" and (self.radius <= 0 or self.omega == 0):
            raise ScenarioError(f"{where}: a helix needs radius > 0 and omega != 0")
        if self.kind == "line" and math.hypot(*self.velocity) == 0:
            raise ScenarioError(f"{where}.velocity: a line needs a non-zero velocity")


@dataclass(frozen=True)
class LeaderConfig:
    """The virtual leader UUV_0 and its reference path; beyond the last segment it goes on."""

    segments: tuple[Segment, ...]
    #: UUV_0 broadcasts its reference every this many steps (1: every step, as the paper's
    #: virtual leader; on a shared acoustic medium a leader that talks every step blocks it).
    broadcast_every: int = 1


def check_leader(leader: LeaderConfig) -> None:
    positive_int(leader.broadcast_every, "leader.broadcast_every")
    if not leader.segments:
        raise ScenarioError("leader.segments: the path needs at least one segment")
    previous = 0.0
    for n, seg in enumerate(leader.segments):
        seg.check(f"leader.segments[{n}]")
        if seg.until_s <= previous:
            raise ScenarioError(f"leader.segments[{n}].until_s: must be after {previous}")
        if n > 0:
            before = leader.segments[n - 1]
            end = segment_position(before, previous, start_time(leader.segments, n - 1))
            gap = math.dist(end, segment_position(seg, previous, previous))
            if gap > JOINT_TOLERANCE_M:
                raise ScenarioError(f"leader.segments[{n}]: starts {gap:.3g} m away from where "
                                    f"segment {n - 1} ends at t = {previous} s (the path must "
                                    f"be continuous)")
        previous = seg.until_s


def start_time(segments, n: int) -> float:
    return 0.0 if n == 0 else segments[n - 1].until_s
