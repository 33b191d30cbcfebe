"""Where a segment of the leader's path is, and how fast it goes (pure: the formulas of paper
eqs. 41, 43-46 on a scenario's ``Segment``). The schema checks its joints with them and
uuvsim.path samples the path with them; they import no scenario module, so that both can."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from uuvsim.scenario import Segment


def segment_position(seg: Segment, t: float, t_start: float) -> tuple[float, float, float]:
    """NED position (m) on ``seg`` at absolute time ``t`` (s); ``t_start`` is where the segment
    begins. ``helix``: x = cx + radius sin(omega t + phase), y = cy + radius cos(omega t +
    phase), z = z0 + z_rate t (paper eqs. 41, 43, 45); ``line``: p = start + velocity (t -
    t_start) (eqs. 44, 46)."""
    if seg.kind == "helix":
        a = seg.omega * t + seg.phase
        return (seg.center[0] + seg.radius * math.sin(a),
                seg.center[1] + seg.radius * math.cos(a), seg.z0 + seg.z_rate * t)
    dt = t - t_start
    return tuple(p + v * dt for p, v in zip(seg.start, seg.velocity, strict=True))


def segment_velocity(seg: Segment, t: float) -> tuple[float, float, float]:
    """NED velocity (m/s) on ``seg`` at absolute time ``t`` (s)."""
    if seg.kind == "helix":
        a = seg.omega * t + seg.phase
        rw = seg.radius * seg.omega
        return (rw * math.cos(a), -rw * math.sin(a), seg.z_rate)
    return seg.velocity
