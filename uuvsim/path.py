"""The virtual leader UUV_0: its reference path and the prediction it broadcasts (pure core).

The path is a chain of segments (paper eqs. 41, 43-46; :class:`uuvsim.scenario.Segment`); the
scenario loader has already checked that positions are continuous at every joint. The printed
equations of Simulation 2 are continuous in position but not in velocity: the dive rate stops at
t = 250 pi and the speed changes from 0.5056 to 0.5025 m/s. We keep them as printed; the
followers see a step in the pitch reference there. Beyond the last segment the path goes on
along that segment's formula.

The leader's attitude and velocity follow from the path tangent: psi_0 = atan2(y', x'),
unwrapped (continuous, so the yaw error of a follower never jumps by 2 pi);
theta_0 = atan2(-z', |(x', y')|) (NED: diving is nose down, theta < 0); nu_0 = [speed, 0, 0,
0, psi_0' cos theta_0] so that J(eta_0) nu_0 is the path velocity (eq. 2).
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from uuvsim.codec import Packet
from uuvsim.model import DOF, PSI, THETA, R, U
from uuvsim.scenario import LEADER_ID, LeaderConfig, Segment
from uuvsim.segment import segment_position, segment_velocity


class ReferencePath:
    """eta_0(t) and nu_0(t) of the virtual leader along a chain of segments."""

    def __init__(self, config: LeaderConfig):
        self.segments: tuple[Segment, ...] = config.segments
        self._ends = [s.until_s for s in self.segments]
        self._starts = [0.0] + self._ends[:-1]
        # The yaw at each segment's start, unwrapped to continue the previous segment's yaw.
        self._psi_start: list[float] = []
        for n, seg in enumerate(self.segments):
            raw = _heading(segment_velocity(seg, self._starts[n]))
            if n == 0:
                self._psi_start.append(raw)
            else:
                before = self._psi_at(n - 1, self._starts[n])
                self._psi_start.append(raw + 2 * math.pi * round((before - raw) / (2 * math.pi)))
        #: (step n, dt) -> sample(n dt) for the steps of the last prediction: the next one
        #: starts a step later and shares all its samples but one.
        self._by_step: dict[tuple[int, float], tuple[np.ndarray, np.ndarray]] = {}

    def _index(self, t: float) -> int:
        return min(bisect.bisect_left(self._ends, t), len(self.segments) - 1)

    def _psi_at(self, n: int, t: float) -> float:
        return self._psi_start[n] + _yaw_rate(self.segments[n]) * (t - self._starts[n])

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(eta_0, nu_0) at time ``t`` (s): NED pose (m, rad) and body velocity (m/s, rad/s)."""
        n = self._index(t)
        seg = self.segments[n]
        vel = segment_velocity(seg, t)
        horizontal = math.hypot(vel[0], vel[1])
        eta = np.zeros(DOF)
        eta[:3] = segment_position(seg, t, self._starts[n])
        eta[THETA] = math.atan2(-vel[2], horizontal)
        eta[PSI] = self._psi_at(n, t)
        nu = np.zeros(DOF)
        nu[U] = math.sqrt(horizontal**2 + vel[2] ** 2)
        nu[R] = _yaw_rate(seg) * math.cos(eta[THETA])
        return eta, nu

    def prediction(self, step: int, horizon: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """The leader's broadcast at ``step``: eta_0(s), s = 0..N and nu_0(s), s = 0..N-1."""
        eta = np.empty((horizon + 1, DOF))
        nu = np.empty((horizon, DOF))
        memo = {}
        for s in range(horizon + 1):
            key = (step + s, dt)
            got = self._by_step.get(key)
            if got is None:
                got = self.sample((step + s) * dt)
            memo[key] = got
            eta[s] = got[0]
            if s < horizon:
                nu[s] = got[1]
        self._by_step = memo
        return eta, nu


def _heading(vel) -> float:
    return math.atan2(vel[1], vel[0])


def _yaw_rate(seg: Segment) -> float:
    """psi' along a segment (rad/s): -omega on a helix of our parametrisation, 0 on a line."""
    return -seg.omega if seg.kind == "helix" else 0.0


def leader_packet(path: ReferencePath, step: int, horizon: int, dt: float,
                  every: int = 1) -> Packet | None:
    """The packet UUV_0 broadcasts at ``step``: its reference over the horizon, every
    ``every`` steps (``leader.broadcast_every``; its interval), else None (nothing sent)."""
    if step % every:
        return None
    eta, nu = path.prediction(step, horizon, dt)
    return Packet(sender=LEADER_ID, sent_step=step, interval=every, eta=eta, nu=nu)
