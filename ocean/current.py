"""Ocean current fields (pure core of the ocean process): a sum of components of position and time.

Every component gives, at NED position p (m) and time t (s), the current v_c (NED, m/s) and its
rate of change along a path through p with velocity p_dot, v_c' = dv/dt + (grad v) p_dot (m/s^2):
what the plant needs for nu_c' (Fossen 2011 section 8.3; :func:`uuvsim.model.derivative`). The
formulas are analytic and run on Python floats (the plant samples the field at every RK4 stage).

The Gauss-Markov component is drawn once per run, at the control period, with the exact
Ornstein-Uhlenbeck update, and interpolated linearly in between: the field is a pure function of
(scenario, seed, p, t), the same whatever the number of plant sub-steps, and anyone holding the
scenario (the recording) can evaluate it again.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from uuvsim.scenario import (
    Current,
    DepthProfileCurrent,
    DoubleGyreCurrent,
    GaussMarkovCurrent,
    TidalCurrent,
    UniformCurrent,
    VortexCurrent,
)

Vec = tuple[float, float, float]
_ZERO: Vec = (0.0, 0.0, 0.0)
#: Floor of (water_depth - z) / water_depth where the power law's gradient is taken: the 1/7 law
#: has an infinite shear at the seabed.
POWER_LAW_FLOOR = 1e-3
#: Below this r^2 / r_c^2 the Lamb-Oseen profile is evaluated by its series (no 0/0 at r = 0).
VORTEX_SERIES_BELOW = 1e-4


def ou_sequence(mean: np.ndarray, sigma: np.ndarray, mu: float, x0: np.ndarray, dt: float,
                steps: int, rng: np.random.Generator) -> np.ndarray:
    """x_0 .. x_steps of the Ornstein-Uhlenbeck process dx = -mu (x - mean) dt + sigma dW.

    The exact discrete update x+ = m + e^(-mu dt) (x - m) + sigma sqrt((1 - e^(-2 mu dt)) /
    (2 mu)) eps, eps ~ N(0, 1): its law at every sample time is the continuous process's, for
    any dt (unlike the Euler step x+ = (1 - mu dt) x + ... of UUV Simulator). Shape (steps + 1,
    len(mean)).
    """
    mean, sigma, x0 = (np.asarray(a, dtype=float) for a in (mean, sigma, x0))
    decay = math.exp(-mu * dt)
    spread = sigma * math.sqrt((1.0 - math.exp(-2.0 * mu * dt)) / (2.0 * mu))
    eps = rng.standard_normal((steps, len(mean)))
    out = np.empty((steps + 1, len(mean)))
    out[0] = x0
    for k in range(steps):
        out[k + 1] = mean + decay * (out[k] - mean) + spread * eps[k]
    return out


def _heading(direction_deg: float) -> tuple[float, float]:
    """(north, east) unit vector of a direction in degrees clockwise from north."""
    b = math.radians(direction_deg)
    return math.cos(b), math.sin(b)


class Uniform:
    def __init__(self, c: UniformCurrent):
        self.v: Vec = tuple(c.velocity)

    def sample(self, p, t, p_dot) -> tuple[Vec, Vec]:
        return self.v, _ZERO


class GaussMarkov:
    """The OU process of :class:`GaussMarkovCurrent`, sampled every ``dt`` s and interpolated."""

    def __init__(self, c: GaussMarkovCurrent, dt: float, steps: int, rng: np.random.Generator):
        self.polar = c.coordinates == "polar"
        self.dt = dt
        x0 = c.initial if c.initial is not None else c.mean
        self.x = ou_sequence(np.array(c.mean), np.array(c.sigma), c.mu, np.array(x0), dt,
                             steps, rng).tolist()

    def state(self, t: float) -> tuple[list[float], list[float]]:
        """The OU state at t and its rate (linear between samples; held after the last)."""
        last = len(self.x) - 2
        k = min(max(int(t / self.dt), 0), last)
        frac = min(max(t / self.dt - k, 0.0), 1.0)
        a, b = self.x[k], self.x[k + 1]
        if t > (last + 1) * self.dt:
            return b, [0.0, 0.0]
        return ([a[n] + frac * (b[n] - a[n]) for n in range(2)],
                [(b[n] - a[n]) / self.dt for n in range(2)])

    def sample(self, p, t, p_dot) -> tuple[Vec, Vec]:
        x, rate = self.state(t)
        if not self.polar:
            return (x[0], x[1], 0.0), (rate[0], rate[1], 0.0)
        speed, speed_dot = (x[0], rate[0]) if x[0] > 0.0 else (0.0, 0.0)
        cn, ce = _heading(x[1])
        turn = math.radians(rate[1]) * speed
        return ((speed * cn, speed * ce, 0.0),
                (speed_dot * cn - turn * ce, speed_dot * ce + turn * cn, 0.0))


class DepthProfile:
    def __init__(self, c: DepthProfileCurrent):
        self.c = c
        self.n, self.e = _heading(c.direction_deg)

    def speed(self, z: float) -> tuple[float, float]:
        """Speed (m/s) at depth z (m) and its derivative d/dz (1/s)."""
        c = self.c
        if c.profile == "table":
            rows = c.table
            if z <= rows[0][0]:
                return rows[0][1], 0.0
            for (z0, s0), (z1, s1) in zip(rows, rows[1:], strict=False):
                if z <= z1:
                    slope = (s1 - s0) / (z1 - z0)
                    return s0 + slope * (z - z0), slope
            return rows[-1][1], 0.0
        if z < 0.0:
            return c.surface_speed, 0.0
        if z >= c.water_depth:
            return 0.0, 0.0
        if c.profile == "linear":
            slope = (c.bottom_speed - c.surface_speed) / c.water_depth
            return c.surface_speed + slope * z, slope
        h = (c.water_depth - z) / c.water_depth
        grad = -c.surface_speed * c.exponent * max(h, POWER_LAW_FLOOR) ** (c.exponent - 1.0)
        return c.surface_speed * h ** c.exponent, grad / c.water_depth

    def sample(self, p, t, p_dot) -> tuple[Vec, Vec]:
        s, ds = self.speed(p[2])
        rate = ds * p_dot[2]
        return (s * self.n, s * self.e, 0.0), (rate * self.n, rate * self.e, 0.0)


class Tidal:
    def __init__(self, c: TidalCurrent):
        self.n, self.e = _heading(c.direction_deg)
        self.terms = [(h.amplitude, h.omega, math.radians(h.phase_deg)) for h in c.harmonics]

    def sample(self, p, t, p_dot) -> tuple[Vec, Vec]:
        s = sum(a * math.cos(w * t + ph) for a, w, ph in self.terms)
        ds = sum(-a * w * math.sin(w * t + ph) for a, w, ph in self.terms)
        return (s * self.n, s * self.e, 0.0), (ds * self.n, ds * self.e, 0.0)


class Vortex:
    """Lamb-Oseen: v = g(r^2) (-d_e, d_n), g(s) = Gamma / (2 pi) (1 - exp(-s / r_c^2)) / s."""

    def __init__(self, c: VortexCurrent):
        self.c = c
        self.k = c.circulation / (2.0 * math.pi)
        self.rc2 = c.core_radius ** 2

    def profile(self, s: float) -> tuple[float, float]:
        """g(s) and dg/ds at s = r^2 (m^2)."""
        x = s / self.rc2
        if x < VORTEX_SERIES_BELOW:
            return (self.k / self.rc2 * (1.0 - x / 2.0 + x * x / 6.0),
                    self.k / self.rc2 ** 2 * (-0.5 + x / 3.0))
        ex = math.exp(-x)
        return self.k * (1.0 - ex) / s, self.k * (ex / (self.rc2 * s) - (1.0 - ex) / (s * s))

    def sample(self, p, t, p_dot) -> tuple[Vec, Vec]:
        c = self.c
        dn = p[0] - (c.center[0] + c.drift[0] * t)
        de = p[1] - (c.center[1] + c.drift[1] * t)
        dn_dot, de_dot = p_dot[0] - c.drift[0], p_dot[1] - c.drift[1]
        g, g_s = self.profile(dn * dn + de * de)
        s_dot = 2.0 * (dn * dn_dot + de * de_dot)
        return ((-g * de, g * dn, 0.0),
                (-g_s * s_dot * de - g * de_dot, g_s * s_dot * dn + g * dn_dot, 0.0))


class DoubleGyre:
    """The double gyre of :class:`DoubleGyreCurrent`, with its analytic derivatives."""

    def __init__(self, c: DoubleGyreCurrent):
        self.c = c
        self.w = 2.0 * math.pi / c.period_s

    def sample(self, p, t, p_dot) -> tuple[Vec, Vec]:
        c = self.c
        x, y = (p[1] - c.origin[1]) / c.length, (p[0] - c.origin[0]) / c.length
        if not (0.0 <= x <= 2.0 and 0.0 <= y <= 1.0):
            return _ZERO, _ZERO
        x_dot, y_dot = p_dot[1] / c.length, p_dot[0] / c.length
        pi, u = math.pi, c.speed
        a = c.epsilon * math.sin(self.w * t)
        a_t = c.epsilon * self.w * math.cos(self.w * t)
        f = a * x * x + (1.0 - 2.0 * a) * x
        fx = 2.0 * a * x + 1.0 - 2.0 * a
        f_t, fx_t = a_t * (x * x - 2.0 * x), a_t * (2.0 * x - 2.0)
        sf, cf = math.sin(pi * f), math.cos(pi * f)
        sy, cy = math.sin(pi * y), math.cos(pi * y)
        v_e = -u * sf * cy
        v_n = u * cf * sy * fx
        ve_x, ve_y, ve_t = -u * pi * cf * fx * cy, u * pi * sf * sy, -u * pi * cf * f_t * cy
        vn_x = u * sy * (-pi * sf * fx * fx + cf * 2.0 * a)
        vn_y = u * pi * cf * cy * fx
        vn_t = u * sy * (-pi * sf * f_t * fx + cf * fx_t)
        return ((v_n, v_e, 0.0),
                (vn_x * x_dot + vn_y * y_dot + vn_t, ve_x * x_dot + ve_y * y_dot + ve_t, 0.0))


def component(c: Current, dt: float, steps: int, rng: np.random.Generator):
    """The evaluator of one scenario component."""
    if isinstance(c, GaussMarkovCurrent):
        return GaussMarkov(c, dt, steps, rng)
    kinds = {UniformCurrent: Uniform, DepthProfileCurrent: DepthProfile, TidalCurrent: Tidal,
             VortexCurrent: Vortex, DoubleGyreCurrent: DoubleGyre}
    return kinds[type(c)](c)


class CurrentField:
    """The sum of a scenario's current components.

    ``rng_for(n)`` gives component n its own generator, so adding a component never changes the
    draws of another.
    """

    def __init__(self, components: Sequence[Current], dt: float, steps: int,
                 rng_for: Callable[[int], np.random.Generator]):
        self.parts = [component(c, dt, steps, rng_for(n)) for n, c in enumerate(components)]

    def sample(self, p, t: float, p_dot=_ZERO) -> tuple[Vec, Vec]:
        """(v_c, v_c') at NED position p (m), time t (s), along p_dot (m/s): see the module."""
        if len(self.parts) == 1:
            return self.parts[0].sample(p, t, p_dot)
        vn = ve = vd = rn = re = rd = 0.0
        for part in self.parts:
            v, r = part.sample(p, t, p_dot)
            vn, ve, vd = vn + v[0], ve + v[1], vd + v[2]
            rn, re, rd = rn + r[0], re + r[1], rd + r[2]
        return (vn, ve, vd), (rn, re, rd)

    def velocity(self, p, t: float) -> Vec:
        """v_c (NED, m/s) at position p (m) and time t (s)."""
        return self.sample(p, t)[0]

    def in_plant(self, t0: float):
        """The callable :func:`uuvsim.model.rk4_step` samples over a step that starts at t0 (s)."""
        def current(t, p, p_dot):
            return self.sample(p, t0 + t, p_dot)
        return current
