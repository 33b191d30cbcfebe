"""``[ocean]``: the current components (``[[ocean.currents]]``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from uuvsim.scenario.base import (
    ScenarioError,
    Vec2,
    Vec3,
)

#: Periods (s) of the principal tidal constituents (Schureman 1958 / IHO): lunar and solar
#: semidiurnal, larger lunar elliptic, lunisolar and lunar diurnal.
TIDAL_PERIODS_S = {"M2": 44714.164, "S2": 43200.0, "N2": 45570.054, "K1": 86164.091,
                   "O1": 92949.630}


@dataclass(frozen=True)
class UniformCurrent:
    """A current that is the same everywhere and always: ``velocity`` (NED, m/s)."""

    kind: Literal["uniform"]
    velocity: Vec3

    def check(self, where: str) -> None:
        pass


@dataclass(frozen=True)
class GaussMarkovCurrent:
    """An Ornstein-Uhlenbeck process x' = -mu (x - mean) + sigma w (w white), uniform in space.

    ``coordinates = "polar"``: x = (speed m/s, direction deg); ``"ned"``: x = (north, east) m/s.
    ``sigma`` per component (units / sqrt(s)), ``mu`` the reversion rate (1/s); the stationary
    standard deviation is sigma / sqrt(2 mu). ``initial`` defaults to the mean. A negative
    polar speed is read as zero.
    """

    kind: Literal["gauss-markov"]
    mean: Vec2
    sigma: Vec2
    mu: float
    coordinates: Literal["polar", "ned"] = "polar"
    initial: Vec2 | None = None

    def check(self, where: str) -> None:
        if self.mu <= 0:
            raise ScenarioError(f"{where}.mu: the reversion rate must be positive, got {self.mu}")
        if any(x < 0 for x in self.sigma):
            raise ScenarioError(f"{where}.sigma: must be >= 0")
        if self.coordinates == "polar" and self.mean[0] < 0:
            raise ScenarioError(f"{where}.mean: the mean speed must be >= 0")


@dataclass(frozen=True)
class DepthProfileCurrent:
    """A horizontal current whose speed depends on depth z (m, down), along ``direction_deg``.

    ``power``: surface_speed ((water_depth - z) / water_depth)^exponent (1/7: the seabed boundary
    layer law); ``linear``: from surface_speed at z = 0 to bottom_speed at water_depth; ``table``:
    piecewise linear in ``table = [[depth, speed], ...]`` (depths increasing), held beyond its
    ends. Above the surface the surface speed; below the seabed (power, linear) none.
    """

    kind: Literal["depth-profile"]
    direction_deg: float
    profile: Literal["power", "linear", "table"] = "power"
    surface_speed: float = 0.0
    bottom_speed: float = 0.0
    water_depth: float = 0.0
    exponent: float = 1.0 / 7.0
    table: tuple[Vec2, ...] = ()

    def check(self, where: str) -> None:
        if self.profile == "table":
            if len(self.table) < 2:
                raise ScenarioError(f"{where}.table: needs at least two [depth, speed] rows")
            depths = [d for d, _ in self.table]
            if any(b <= a for a, b in zip(depths, depths[1:], strict=False)):
                raise ScenarioError(f"{where}.table: depths must increase")
            if self.surface_speed or self.bottom_speed or self.water_depth:
                raise ScenarioError(f"{where}: a table profile takes only direction_deg and "
                                    f"table")
            return
        if self.table:
            raise ScenarioError(f"{where}.table: only for profile = \"table\"")
        if self.water_depth <= 0:
            raise ScenarioError(f"{where}.water_depth: must be positive")
        if self.profile == "power" and (self.exponent <= 0 or self.bottom_speed):
            raise ScenarioError(f"{where}: a power profile needs exponent > 0 and no "
                                f"bottom_speed")


@dataclass(frozen=True)
class Harmonic:
    """One tidal constituent: ``amplitude`` (m/s) cos(2 pi t / period + phase). Give either a
    ``constituent`` name (M2, S2, N2, K1, O1) or ``period_s``."""

    amplitude: float
    constituent: str = ""
    period_s: float = 0.0
    phase_deg: float = 0.0

    @property
    def omega(self) -> float:
        """Angular frequency (rad/s)."""
        period = TIDAL_PERIODS_S[self.constituent] if self.constituent else self.period_s
        return 2.0 * math.pi / period

    def check(self, where: str) -> None:
        if bool(self.constituent) == bool(self.period_s):
            raise ScenarioError(f"{where}: give either constituent or period_s")
        if self.constituent and self.constituent not in TIDAL_PERIODS_S:
            raise ScenarioError(f"{where}.constituent: must be one of "
                                f"{list(TIDAL_PERIODS_S)}, got {self.constituent!r}")
        if self.period_s < 0:
            raise ScenarioError(f"{where}.period_s: must be positive")


@dataclass(frozen=True)
class TidalCurrent:
    """A tidal stream along ``direction_deg``: the sum of its harmonics (m/s), everywhere."""

    kind: Literal["tidal"]
    direction_deg: float
    harmonics: tuple[Harmonic, ...]

    def check(self, where: str) -> None:
        if not self.harmonics:
            raise ScenarioError(f"{where}.harmonics: at least one harmonic is needed")
        for n, h in enumerate(self.harmonics):
            h.check(f"{where}.harmonics[{n}]")


@dataclass(frozen=True)
class VortexCurrent:
    """A Lamb-Oseen eddy, v_theta = Gamma / (2 pi r) (1 - exp(-r^2 / r_c^2)), at all depths.

    ``center`` (north, east; m) at t = 0, moving with ``drift`` (m/s); ``circulation`` Gamma
    (m^2/s), positive turning north towards east (clockwise seen from above, a positive yaw);
    ``core_radius`` r_c (m). The peak speed is 0.63817 Gamma / (2 pi r_c) at r = 1.12091 r_c.
    """

    kind: Literal["vortex"]
    center: Vec2
    circulation: float
    core_radius: float
    drift: Vec2 = (0.0, 0.0)

    def check(self, where: str) -> None:
        if self.core_radius <= 0:
            raise ScenarioError(f"{where}.core_radius: must be positive")


@dataclass(frozen=True)
class DoubleGyreCurrent:
    """The time-periodic double gyre of Shadden, Lekien & Marsden (2005), at all depths.

    Stream function psi = A sin(pi f(x, t)) sin(pi y), f = a x^2 + b x, a = epsilon sin(w t),
    b = 1 - 2 epsilon sin(w t), on x in [0, 2], y in [0, 1]; here x = (east - origin east) / L,
    y = (north - origin north) / L with L = ``length`` (m), ``speed`` = pi A the peak speed
    (m/s), w = 2 pi / ``period_s``. Outside the domain there is no current.
    """

    kind: Literal["double-gyre"]
    length: float
    speed: float
    period_s: float
    origin: Vec2 = (0.0, 0.0)
    epsilon: float = 0.25

    def check(self, where: str) -> None:
        for name in ("length", "period_s"):
            if getattr(self, name) <= 0:
                raise ScenarioError(f"{where}.{name}: must be positive")
        if not 0.0 <= self.epsilon < 0.5:
            raise ScenarioError(f"{where}.epsilon: must be in [0, 0.5)")


Current = (UniformCurrent | GaussMarkovCurrent | DepthProfileCurrent | TidalCurrent
           | VortexCurrent | DoubleGyreCurrent)


@dataclass(frozen=True)
class OceanConfig:
    """The ocean around the fleet: a sum of current components (``[[ocean.currents]]``)."""

    currents: tuple[Current, ...] = ()

    def check(self, where: str) -> None:
        for n, c in enumerate(self.currents):
            c.check(f"{where}.currents[{n}]")
