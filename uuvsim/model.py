"""The 5-DOF UUV model of paper section 2.1, shared by the plant and every controller.

Frames and vectors (paper eq. 1):

- ``eta = [x, y, z, theta, psi]``: position (m) in the North-East-Down (NED) inertial frame,
  pitch and yaw (rad). Roll is left out, as in the paper.
- ``nu = [u, v, w, q, r]``: surge, sway, heave (m/s) and pitch and yaw rate (rad/s), body frame.
- ``tau = [tau_u, tau_v, tau_w, tau_q, tau_r]``: body-frame forces (N) and moments (N m).

Kinetics ``M nu' + C(nu) nu + D(nu) nu = tau + tau_d`` with ``g(eta) = 0`` (paper eq. 1).

The paper's parameter table is in a reference we do not have. We use the published 3-DOF AUV of
Aguiar & Hespanha, "Trajectory-tracking and path-following of underactuated autonomous vehicles
with parametric modeling uncertainty", IEEE TAC 52(8), 2007: m11 = 215 kg, m22 = 265 kg,
m33 = 80 kg m^2, X_u = 70, X_u|u| = 100, Y_v = 100, Y_v|v| = 200, N_r = 50, N_r|r| = 100, extended
to 5 DOF by body-of-revolution symmetry (heave like sway, pitch like yaw).

Every function here is pure: it returns new values and never modifies its arguments. The scalar
formulas are written once and evaluated either with :mod:`math` on floats (plant, observer) or with
CasADi symbols (the MPC problems), so the plant and the prediction models cannot drift apart.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from types import ModuleType

import numpy as np

#: Names of the elements of eta, nu and tau, in order.
ETA_NAMES = ("x", "y", "z", "theta", "psi")
NU_NAMES = ("u", "v", "w", "q", "r")
TAU_NAMES = ("tau_u", "tau_v", "tau_w", "tau_q", "tau_r")
#: Degrees of freedom: the length of eta, nu and tau.
DOF = 5
#: Index of each element, e.g. ``eta[THETA]``, ``nu[U]``.
X, Y, Z, THETA, PSI = range(DOF)
U, V, W, Q, R = range(DOF)
#: Indices of the position part of eta (used for the formation error, paper eq. 3).
POSITION = slice(0, 3)
#: The attitude part of eta: theta, psi (rad).
ANGLES = slice(3, 5)


@dataclass(frozen=True)
class VehicleParams:
    """Rigid-body-plus-added-mass inertia and damping coefficients of one UUV.

    ``mass``: diagonal of M (kg, kg, kg, kg m^2, kg m^2) for (u, v, w, q, r).
    ``linear_damping``: linear damping coefficients (N s/m or N m s/rad).
    ``quadratic_damping``: quadratic damping coefficients (N s^2/m^2 or N m s^2/rad^2).
    """

    mass: tuple[float, float, float, float, float]
    linear_damping: tuple[float, float, float, float, float]
    quadratic_damping: tuple[float, float, float, float, float]

    def scaled(self, factors: np.ndarray) -> VehicleParams:
        """Parameters multiplied element-wise by ``factors`` (shape (15,): mass, lin, quad)."""
        f = np.asarray(factors, dtype=float)
        if f.shape != (3 * DOF,):
            raise ValueError(f"expected 15 scale factors, got shape {f.shape}")
        return VehicleParams(
            mass=tuple(float(a * b) for a, b in zip(self.mass, f[0:5], strict=True)),
            linear_damping=tuple(
                float(a * b) for a, b in zip(self.linear_damping, f[5:10], strict=True)
            ),
            quadratic_damping=tuple(
                float(a * b) for a, b in zip(self.quadratic_damping, f[10:15], strict=True)
            ),
        )


#: Nominal parameters (Aguiar & Hespanha 2007, extended to 5 DOF; see the module docstring).
NOMINAL = VehicleParams(
    mass=(215.0, 265.0, 265.0, 80.0, 80.0),
    linear_damping=(70.0, 100.0, 100.0, 50.0, 50.0),
    quadratic_damping=(100.0, 200.0, 200.0, 100.0, 100.0),
)


def perturbed(params: VehicleParams, fraction: float, rng: np.random.Generator) -> VehicleParams:
    """Each of the 15 coefficients scaled by an independent draw from U[1 - f, 1 + f].

    This is the "15 % uncertainty in the model parameters" of paper Simulation 2 (f = 0.15);
    ``rng`` is the vehicle's own seeded generator, so every vehicle gets its own plant.
    """
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"perturbation fraction must be in [0, 1), got {fraction}")
    return params.scaled(rng.uniform(1.0 - fraction, 1.0 + fraction, size=3 * DOF))


# --- scalar formulas, evaluated with math (floats) or casadi (symbols) ----------------------


def kinematics(eta, nu, xp: ModuleType = math) -> list:
    """eta' = J(eta) nu (paper eqs. 1-2): NED rates of position (m/s), pitch and yaw (rad/s)."""
    ct, st = xp.cos(eta[THETA]), xp.sin(eta[THETA])
    cp, sp = xp.cos(eta[PSI]), xp.sin(eta[PSI])
    u, v, w, q, r = nu[U], nu[V], nu[W], nu[Q], nu[R]
    return [
        ct * cp * u - sp * v + st * cp * w,
        ct * sp * u + cp * v + st * sp * w,
        -st * u + ct * w,
        q,
        r / ct,
    ]


def body_velocity(eta, rates, xp: ModuleType = math) -> list:
    """nu = J(eta)^-1 eta' (the inverse of :func:`kinematics`): J = blockdiag(R, 1, 1/cos theta)
    with R orthonormal, so nu = [R' (x', y', z'); theta'; psi' cos theta]. ``rates`` may hold
    arrays (one column per sample) with ``xp = numpy``."""
    ct, st = xp.cos(eta[THETA]), xp.sin(eta[THETA])
    cp, sp = xp.cos(eta[PSI]), xp.sin(eta[PSI])
    dx, dy, dz = rates[X], rates[Y], rates[Z]
    return [
        ct * cp * dx + ct * sp * dy - st * dz,
        -sp * dx + cp * dy,
        st * cp * dx + st * sp * dy + ct * dz,
        rates[THETA],
        ct * rates[PSI],
    ]


def coriolis_damping(nu, params: VehicleParams, xp: ModuleType = math) -> list:
    """(C(nu) + D(nu)) nu in the body frame (N, N m).

    C is Fossen's m2c for diagonal M with the roll row and column removed (so nu' C nu = 0);
    D(nu) = diag(d_lin + d_quad |nu|) (docs/architecture.md, "The vehicle model").
    """
    m11, m22, m33, m55, m66 = params.mass
    u, v, w, q, r = nu[U], nu[V], nu[W], nu[Q], nu[R]
    (l1, l2, l3, l4, l5), (d1, d2, d3, d4, d5) = params.linear_damping, params.quadratic_damping
    fabs = xp.fabs
    # C(nu) nu + D(nu) nu, row by row (written out: the plant's RK4 calls this 16 times a step)
    return [
        (m33 * w * q - m22 * v * r) + (l1 + d1 * fabs(u)) * u,
        (m11 * u * r) + (l2 + d2 * fabs(v)) * v,
        (-m11 * u * q) + (l3 + d3 * fabs(w)) * w,
        (-m33 * w * u + m11 * u * w) + (l4 + d4 * fabs(q)) * q,
        (m22 * v * u - m11 * u * v) + (l5 + d5 * fabs(r)) * r,
    ]


def kinetics(nu, tau, params: VehicleParams, tau_d=None, xp: ModuleType = math) -> list:
    """nu' = M^-1 (tau + tau_d - C(nu) nu - D(nu) nu) (paper eq. 1), body frame."""
    cd = coriolis_damping(nu, params, xp)
    if tau_d is None:
        return [(tau[k] - cd[k]) / params.mass[k] for k in range(DOF)]
    return [(tau[k] + tau_d[k] - cd[k]) / params.mass[k] for k in range(DOF)]


# --- numpy conveniences ---------------------------------------------------------------------


def rotation(eta: np.ndarray) -> np.ndarray:
    """J(eta) of paper eq. 2 as a 5x5 matrix (body velocities to NED rates)."""
    ct, st = math.cos(eta[THETA]), math.sin(eta[THETA])
    cp, sp = math.cos(eta[PSI]), math.sin(eta[PSI])
    out = np.zeros((DOF, DOF))
    out[0, :3] = (ct * cp, -sp, st * cp)
    out[1, :3] = (ct * sp, cp, st * sp)
    out[2, :3] = (-st, 0.0, ct)
    out[3, 3] = 1.0
    out[4, 4] = 1.0 / ct
    return out


def rotation_rate(eta: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """dJ/dt along the motion: (dJ/dtheta) theta' + (dJ/dpsi) psi', with theta' = q, psi' = r/cos.

    Used by the observer to turn the world-frame total disturbance of eq. 11 back into a body
    force (the paper's J S nu term, eq. 12).
    """
    ct, st = math.cos(eta[THETA]), math.sin(eta[THETA])
    cp, sp = math.cos(eta[PSI]), math.sin(eta[PSI])
    theta_dot, psi_dot = nu[Q], nu[R] / ct
    d_theta = np.zeros((DOF, DOF))
    d_theta[0, :3] = (-st * cp, 0.0, ct * cp)
    d_theta[1, :3] = (-st * sp, 0.0, ct * sp)
    d_theta[2, :3] = (-ct, 0.0, -st)
    d_theta[4, 4] = st / ct**2
    d_psi = np.zeros((DOF, DOF))
    d_psi[0, :3] = (-ct * sp, -cp, -st * sp)
    d_psi[1, :3] = (ct * cp, -sp, st * cp)
    return d_theta * theta_dot + d_psi * psi_dot


def coriolis_matrix(nu: np.ndarray, params: VehicleParams) -> np.ndarray:
    """C(nu) as a 5x5 skew-symmetric matrix (the same terms as :func:`coriolis_damping`)."""
    m11, m22, m33, _, _ = params.mass
    u, v, w = nu[U], nu[V], nu[W]
    c = np.zeros((DOF, DOF))
    c[U, Q], c[U, R] = m33 * w, -m22 * v
    c[V, R] = m11 * u
    c[W, Q] = -m11 * u
    c[Q, U], c[Q, W] = -m33 * w, m11 * u
    c[R, U], c[R, V] = m22 * v, -m11 * u
    return c


def current_in_body(eta, v_c, xp: ModuleType = math) -> list:
    """nu_c = [R(Theta)^T v_c; 0; 0]: the NED current v_c (m/s) as body velocities (Fossen 2011
    section 8.3; an irrotational current has no angular part)."""
    return body_velocity(eta, [v_c[0], v_c[1], v_c[2], 0.0, 0.0], xp)


def current_body_rate(eta, nu, v_c, v_c_dot) -> list:
    """nu_c' = d/dt (R^T v_c) = (dR/dt)^T v_c + R^T v_c', on floats.

    ``v_c_dot`` is the current's rate of change along the vehicle's path, dv/dt + (grad v) p'
    (NED, m/s^2). (dR/dt)^T v_c is the -omega x v_c^b term of Fossen's nu_c', with dR/dt from the
    model's own kinematics (eq. 2: theta' = q, psi' = r / cos theta).
    """
    ct, st = math.cos(eta[THETA]), math.sin(eta[THETA])
    cp, sp = math.cos(eta[PSI]), math.sin(eta[PSI])
    theta_dot, psi_dot = nu[Q], nu[R] / ct
    n, e, d = v_c[X], v_c[Y], v_c[Z]
    # d(R^T v)/d theta and d(R^T v)/d psi, v held
    by_theta = (-st * cp * n - st * sp * e - ct * d, 0.0, ct * cp * n + ct * sp * e - st * d)
    by_psi = (-ct * sp * n + ct * cp * e, -cp * n - sp * e, -st * sp * n + st * cp * e)
    rotated = body_velocity(eta, [v_c_dot[X], v_c_dot[Y], v_c_dot[Z], 0.0, 0.0])
    return [by_theta[k] * theta_dot + by_psi[k] * psi_dot + rotated[k] for k in range(3)] + [
        0.0, 0.0]


def hydrodynamic_force(nu, nu_c, params: VehicleParams) -> list:
    """-(C(nu_r) + D(nu_r)) nu_r with nu_r = nu - nu_c (N, N m): the water acts on the velocity
    relative to it (Fossen 2011 eq. 8.3, lumped rigid-body and added mass as in eq. 1)."""
    nu_r = [nu[k] - nu_c[k] for k in range(DOF)]
    return [-f for f in coriolis_damping(nu_r, params)]


def derivative(state, tau, params: VehicleParams, tau_d=None, current=None, t: float = 0.0) -> list:
    """d/dt [eta; nu] of the continuous model (paper eq. 1) with an additive body force tau_d,
    on sequences of floats.

    ``current``: None (still water), or a callable ``current(t, p, p_dot) -> (v_c, v_c_dot)``
    giving the NED current at position p (m) and time t, and its rate of change along p_dot
    (m/s). Then M (nu - nu_c)' + C(nu_r) nu_r + D(nu_r) nu_r = tau + tau_d and eta' = J(eta) nu
    (the kinematics carry the ground velocity; Fossen 2011 section 8.3).
    """
    eta, nu = state[:DOF], state[DOF:]
    eta_dot = kinematics(eta, nu)
    if current is None:
        return eta_dot + kinetics(nu, tau, params, tau_d)
    v_c, v_c_dot = current(t, eta[:3], eta_dot[:3])
    force = hydrodynamic_force(nu, current_in_body(eta, v_c), params)
    rate = current_body_rate(eta, nu, v_c, v_c_dot)
    extra = tau_d if tau_d is not None else (0.0,) * DOF
    return eta_dot + [(tau[k] + extra[k] + force[k]) / params.mass[k] + rate[k]
                      for k in range(DOF)]


def _floats(v) -> list | None:
    if v is None or isinstance(v, list):   # a list is taken as floats (the plant's forces)
        return v
    return np.asarray(v, dtype=float).tolist()


def rk4_step(state: np.ndarray, tau: np.ndarray, params: VehicleParams, dt: float,
             substeps: int = 1, tau_d=None, current=None) -> np.ndarray:
    """Integrates [eta; nu] over ``dt`` seconds with ``substeps`` classical RK4 steps.

    ``tau`` is held constant (zero-order hold). ``tau_d`` is either None, a constant body force,
    or a callable ``tau_d(t, state) -> array`` of time since the start of the step (s), called
    with the state as a list of floats. ``current``: see :func:`derivative`, with t since the
    start of the step; it is sampled at every stage. The stages run on Python floats: with
    numpy's call overhead on 10-vectors they cost twice as much; in still water on
    :func:`_still_water`, the derivative written out. :class:`Rk4Function` is the same step in
    still water as a CasADi function, bit for bit, about eight times faster.
    """
    x = _floats(state)
    tau = _floats(tau)
    if callable(tau_d):
        def force(t, y):
            return _floats(tau_d(t, y))
    else:
        constant = _floats(tau_d)

        def force(_t, _y):
            return constant
    if current is None:
        def rate(t, y):
            return _still_water(y, tau, params, force(t, y))
    else:
        def rate(t, y):
            return derivative(y, tau, params, force(t, y), current, t)
    return np.array(_rk4(rate, x, dt / substeps, substeps))


def _rk4(rate, x: list, h: float, substeps: int) -> list:
    """``substeps`` classical RK4 steps of length h from x (a list of floats or of CasADi
    symbols) under ``rate(t, x)``, t since the start (s)."""
    half, sixth = 0.5 * h, h / 6.0
    for n in range(substeps):
        t = n * h
        k1 = rate(t, x)
        k2 = rate(t + 0.5 * h, [a + half * b for a, b in zip(x, k1, strict=True)])
        k3 = rate(t + 0.5 * h, [a + half * b for a, b in zip(x, k2, strict=True)])
        k4 = rate(t + h, [a + h * b for a, b in zip(x, k3, strict=True)])
        x = [a + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
             for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)]
    return x


class Rk4Function:
    """:func:`rk4_step` in still water, from t0 (s), as one CasADi function:
    ``step(state, tau, t0) -> [eta; nu]`` with one vehicle's parameters, the same operations in
    the same order (:mod:`uuvsim.symbolic`). ``nu_limit``: the disturbance of eq. 42
    (:func:`eq42_force` with that saturation, m/s: its first three entries), or None for none
    (a zero force, added as the plant adds it). The function is built once per process and
    (dt, substeps)."""

    def __init__(self, params: VehicleParams, dt: float, substeps: int,
                 nu_limit: Sequence[float] | None):
        # casadi loads where a plant is built (the ocean, the in-process runner), not in every
        # process that imports the model
        from uuvsim.symbolic import Buffered, params_values
        self._fn = Buffered(_rk4_function(dt, substeps, nu_limit is not None))
        self._fn.hold(3, params_values(params))
        self._fn.hold(4, list(nu_limit)[:3] if nu_limit is not None else (0.0, 0.0, 0.0))
        self._fn.hold(5, 3.0)                     # cube
        self._fn.hold(6, 0.0)                     # zero

    def __call__(self, state: np.ndarray, tau: np.ndarray, t0: float) -> np.ndarray:
        return self._fn(state, tau, t0)[0].copy()


@functools.cache
def _rk4_function(dt: float, substeps: int, disturbed: bool):
    """The CasADi function of :class:`Rk4Function`: (state, tau, t0, params, nu_limit, cube,
    zero) -> state after dt."""
    import casadi as ca

    from uuvsim.symbolic import params_symbols
    state, tau_s = ca.SX.sym("state", 2 * DOF), ca.SX.sym("tau", DOF)
    t0, limit = ca.SX.sym("t0"), ca.SX.sym("nu_limit", 3)
    cube, zero = ca.SX.sym("cube"), ca.SX.sym("zero")
    params_sym, params = params_symbols(VehicleParams)
    tau = [tau_s[k] for k in range(DOF)]
    if disturbed:
        force = eq42_force(params, [limit[k] for k in range(3)], t0, ca, cube, zero)
    else:
        def force(_t, _y):
            return [zero] * DOF

    def rate(t, y):
        return _still_water(y, tau, params, force(t, y), ca)
    x = _rk4(rate, [state[k] for k in range(2 * DOF)], dt / substeps, substeps)
    return ca.Function("plant_rk4", [state, tau_s, t0, params_sym, limit, cube, zero],
                       [ca.vertcat(*x)])


def _still_water(x, tau, params: VehicleParams, tau_d, xp: ModuleType = math) -> list:
    """:func:`derivative` in still water on a list of 10 floats: :func:`kinematics` and
    :func:`kinetics` written out for the plant's RK4 stages, the same operations in the same
    order, so bit for bit the same (tests/test_model.py holds them to it); with ``xp = casadi``
    on symbols for :class:`Rk4Function`."""
    ct, st = xp.cos(x[THETA]), xp.sin(x[THETA])
    cp, sp = xp.cos(x[PSI]), xp.sin(x[PSI])
    u, v, w, q, r = x[5], x[6], x[7], x[8], x[9]
    m11, m22, m33, m55, m66 = params.mass
    (l1, l2, l3, l4, l5), (d1, d2, d3, d4, d5) = params.linear_damping, params.quadratic_damping
    fabs = xp.fabs
    t1, t2, t3, t4, t5 = tau if tau_d is None else (
        tau[0] + tau_d[0], tau[1] + tau_d[1], tau[2] + tau_d[2], tau[3] + tau_d[3],
        tau[4] + tau_d[4])
    return [
        ct * cp * u - sp * v + st * cp * w,
        ct * sp * u + cp * v + st * sp * w,
        -st * u + ct * w,
        q,
        r / ct,
        (t1 - ((m33 * w * q - m22 * v * r) + (l1 + d1 * fabs(u)) * u)) / m11,
        (t2 - ((m11 * u * r) + (l2 + d2 * fabs(v)) * v)) / m22,
        (t3 - ((-m11 * u * q) + (l3 + d3 * fabs(w)) * w)) / m33,
        (t4 - ((-m33 * w * u + m11 * u * w) + (l4 + d4 * fabs(q)) * q)) / m55,
        (t5 - ((m22 * v * u - m11 * u * v) + (l5 + d5 * fabs(r)) * r)) / m66,
    ]


def euler_eta(eta, nu, dt: float, xp: ModuleType = math) -> list:
    """eta(s+1) = eta(s) + J(eta(s)) nu(s) T: the outer loop's prediction model f1 (eq. 17)."""
    rate = kinematics(eta, nu, xp)
    return [eta[k] + dt * rate[k] for k in range(DOF)]


def euler_nu(nu, tau, params: VehicleParams, dt: float, xp: ModuleType = math) -> list:
    """nu(s+1) = nu(s) + T M^-1 (tau - (C + D) nu): the inner loop's model f2 (eq. 17)."""
    acc = kinetics(nu, tau, params, None, xp)
    return [nu[k] + dt * acc[k] for k in range(DOF)]


def linearised_nu(nu0: np.ndarray, params: VehicleParams, dt: float):
    """(A, B, c) with f2(nu, tau) ~= A nu + B tau + c near nu0 (eq. 17 linearised at nu0).

    A = I - T M^-1 d((C + D) nu)/d nu at nu0, B = T M^-1, c = f2(nu0, 0) - A nu0. The Jacobian
    is analytic: d(C nu)/d nu is computed by differentiating each row of :func:`coriolis_damping`.
    B is the same array on every call (read-only).
    """
    nu0 = np.asarray(nu0, dtype=float)
    m11, m22, m33, _, _ = params.mass
    u, v, w, q, r = nu_list = nu0.tolist()
    # the damping's diagonal (lin + (2 quad) |nu|) on C's zero diagonal
    j1, j2, j3, j4, j5 = (lin + 2.0 * quad * abs(x) for lin, quad, x in zip(
        params.linear_damping, params.quadratic_damping, nu_list, strict=True))
    jac = np.array([
        [j1, -m22 * r, m33 * q, m33 * w, -m22 * v],
        [m11 * r, j2, 0.0, 0.0, m11 * u],
        [-m11 * q, 0.0, j3, -m11 * u, 0.0],
        [-m33 * w + m11 * w, 0.0, -m33 * u + m11 * u, j4, 0.0],
        [m22 * v - m11 * v, m22 * u - m11 * u, 0.0, 0.0, j5],
    ])
    eye, scale, b = _linearisation_constants(params, dt)
    a = eye - scale * jac
    c = np.array(euler_nu(nu_list, (0.0,) * DOF, params, dt)) - a @ nu0
    return a, b, c


@functools.lru_cache(maxsize=64)
def _linearisation_constants(params: VehicleParams, dt: float):
    """I, T M^-1 as a column and B = T M^-1 of :func:`linearised_nu`, once per vehicle."""
    minv = 1.0 / np.asarray(params.mass)
    out = np.eye(DOF), dt * minv[:, None], dt * np.diag(minv)
    for array in out:
        array.flags.writeable = False
    return out


def kinetic_energy(nu: np.ndarray, params: VehicleParams) -> float:
    """0.5 nu' M nu (J)."""
    return 0.5 * float(np.dot(np.asarray(params.mass) * nu, nu))


def eq42_force(params: VehicleParams, nu_limit, t0: float = 0.0, xp: ModuleType = math,
               cube=3, zero=0.0):
    """The bounded disturbance of paper eq. 42 as a body-frame force: ``force(t, x)`` (N, N m:
    five floats) at time t0 + t (s) for the state x = [eta; nu], with u, v, w saturated at
    ``nu_limit`` (m/s; its first three entries), as rk4_step calls it.

    The paper gives d_i(t) without units. We read it as an acceleration (m/s^2) acting on surge,
    sway and heave, and apply the force M_true d_i. Read as a force in newtons it would be about
    0.4 % of the drag at cruise speed and test nothing; read as a velocity increment per step it
    would need ~270 N of the 350 N available. As an acceleration it needs ~55 N, the same order as
    the drag at 0.5 m/s: a real test of the observer and the auxiliary law. Written out on floats
    (the plant's RK4 stages call it 16 times a step). With ``xp = casadi`` on symbols
    (:class:`Rk4Function`): ``cube`` and ``zero`` are then symbols given 3 and 0, so that CasADi
    computes pow(u, 3) and adds the zero force as Python does (:mod:`uuvsim.symbolic`).
    """
    l_u, l_v, l_w = nu_limit[U], nu_limit[V], nu_limit[W]
    m0, m1, m2 = params.mass[U], params.mass[V], params.mass[W]
    sin, cos, quarter_pi = xp.sin, xp.cos, math.pi / 4.0
    if xp is math:
        def clamp(x, limit):
            return min(max(float(x), -limit), limit)
    else:
        def clamp(x, limit):
            return xp.fmin(xp.fmax(x, -limit), limit)

    def force(t, x):
        t = t0 + t
        u, v, w = clamp(x[DOF + U], l_u), clamp(x[DOF + V], l_v), clamp(x[DOF + W], l_w)
        return [m0 * (0.25 * u**cube + 0.25 * sin(0.05 * t)),
                m1 * (0.3 * v**cube + 0.2 * cos(0.05 * t)),
                m2 * (0.15 * w**cube + 0.1 * sin(0.05 * t + quarter_pi)), zero, zero]
    return force


def disturbance_eq42(t: float, nu, params: VehicleParams) -> list[float]:
    """:func:`eq42_force` at time t (s) and body velocity nu, unsaturated."""
    return eq42_force(params, (math.inf,) * 3)(t, [0.0] * DOF + [float(x) for x in nu])
