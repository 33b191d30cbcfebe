"""Finite-time extended state observer (FESO) of paper eq. 13 (pure core).

It observes the model in the coordinates of eq. 11, eta' = omega, omega' = J M^-1 (tau - h(nu))
+ X with omega = J(eta) nu (NED rates), from the measured eta alone, and estimates the total
disturbance X (NED, m/s^2 and rad/s^2): parameter error, external forces and the J' nu term.

Two readings of eq. 13 as printed:

- its second and third lines use sig(e2) and sig(e3), but omega and X are not measured; the
  proof (eq. 14) uses e1 throughout, and so do we: every correction term is driven by
  e1 = eta_hat - eta;
- "J M^-1 J h(omega) omega" mixes frames; we use the consistent J M^-1 (C(nu_hat) + D(nu_hat))
  nu_hat with nu_hat = J^-1 omega_hat (nominal parameters).

:meth:`Feso.body_disturbance` turns X_hat into the body-frame force it stands for,
tau_d = M J^-1 (X_hat - J' nu_hat), which the inner loop cancels.

Discretisation: sampled data (see :meth:`Feso.update`), explicit Euler with ``substeps``
sub-steps per control period; tau is held. The sub-steps are one CasADi function, built once per
process from the same scalar formulas as on floats (:func:`substeps_function`).
"""

from __future__ import annotations

import functools
import math

import casadi as ca
import numpy as np

from uuvsim import model
from uuvsim.scenario import FesoConfig
from uuvsim.symbolic import Buffered, params_symbols, params_values


def sig(e: np.ndarray, a: float) -> np.ndarray:
    """sig^a(e) = sign(e) |e|^a, element-wise (paper notation)."""
    return np.sign(e) * np.abs(e) ** a


def substeps(eta_h, omega_h, x_h, c_eta, c_omega, c_x, tau, params: model.VehicleParams,
             minv, h: float, n: int, xp=math) -> tuple[list, list, list]:
    """The model part of eq. 13 over one period: ``n`` explicit Euler sub-steps of h seconds
    from (eta_hat, omega_hat, X_hat) under the held thrust tau and the held corrections c_*,
    on sequences of floats (``xp = math``) or CasADi symbols (``xp = casadi``). ``minv``: the
    reciprocal masses, 1 / M (a symbol given them, not 1 / M on symbols: CasADi would turn
    (1 / m) y into y / m)."""
    dofs = range(model.DOF)
    for _ in range(n):
        nu_h = model.body_velocity(eta_h, omega_h, xp)
        h_nu = model.coriolis_damping(nu_h, params, xp)
        rate = model.kinematics(eta_h, [minv[k] * (tau[k] - h_nu[k]) for k in dofs], xp)
        eta_h, omega_h, x_h = (
            [eta_h[k] + h * (omega_h[k] + c_eta[k]) for k in dofs],
            [omega_h[k] + h * (x_h[k] + rate[k] + c_omega[k]) for k in dofs],
            [x_h[k] + h * c_x[k] for k in dofs])
    return eta_h, omega_h, x_h


def reciprocal_mass(params: model.VehicleParams) -> list[float]:
    """1 / M, element-wise (kg^-1, (kg m^2)^-1): the ``minv`` of :func:`substeps`."""
    return [1.0 / m for m in params.mass]


@functools.cache
def substeps_function(h: float, n: int) -> ca.Function:
    """:func:`substeps` as one CasADi function of (eta_hat, omega_hat, X_hat, c_eta, c_omega,
    c_x, tau, minv, params) -> [eta_hat; omega_hat; X_hat], the same operations in the same
    order as on floats (:mod:`uuvsim.symbolic`; tests/test_feso.py holds them bit for bit),
    built once per process."""
    names = ("eta_hat", "omega_hat", "x_hat", "c_eta", "c_omega", "c_x", "tau", "minv")
    args = [ca.SX.sym(name, model.DOF) for name in names]
    params_sym, params = params_symbols(model.VehicleParams)
    *state, minv = ([a[k] for k in range(model.DOF)] for a in args)
    out = substeps(*state, params, minv, h, n, ca)
    return ca.Function("feso_substeps", [*args, params_sym],
                       [ca.vertcat(*out[0], *out[1], *out[2])])


def vehicle_substeps(params: model.VehicleParams, h: float, n: int) -> Buffered:
    """:func:`substeps_function` for one vehicle, its 1/M and parameters held: called with
    (eta_hat, omega_hat, X_hat, c_eta, c_omega, c_x, tau)."""
    fn = Buffered(substeps_function(h, n))
    fn.hold(7, reciprocal_mass(params))
    fn.hold(8, params_values(params))
    return fn


class Feso:
    """The observer of one vehicle; :meth:`update` advances it by one control period."""

    def __init__(self, config: FesoConfig, params: model.VehicleParams, dt: float):
        self.config = config
        self.params = params
        self.dt = dt
        self.a1 = config.a1
        self.a2 = 2.0 * config.a1 - 1.0  # paper eq. 13: a2 = 2 a1 - 1
        self.a3 = 3.0 * config.a1 - 2.0  # a3 = 3 a1 - 2
        self._substeps = vehicle_substeps(params, dt / config.substeps, config.substeps)
        self.eta_hat = np.zeros(model.DOF)
        self.omega_hat = np.zeros(model.DOF)
        self.x_hat = np.zeros(model.DOF)
        self._e1 = np.zeros(model.DOF)

    def reset(self, eta: np.ndarray, nu: np.ndarray) -> None:
        """Starts from the measured pose and velocity, with no disturbance estimate."""
        self.eta_hat = np.array(eta, dtype=float)
        self.omega_hat = model.rotation(self.eta_hat) @ np.asarray(nu, dtype=float)
        self.x_hat = np.zeros(model.DOF)
        self._e1 = np.zeros(model.DOF)

    def nu_hat(self) -> np.ndarray:
        """Estimated body velocity nu_hat = J(eta_hat)^-1 omega_hat."""
        return np.array(model.body_velocity(self.eta_hat.tolist(), self.omega_hat.tolist()))

    def update(self, eta: np.ndarray, tau: np.ndarray) -> None:
        """Advances one period under the thrust ``tau`` held over it, then takes the new
        measurement ``eta`` (sampled at the period's end).

        Sampled-data form of eq. 13: the innovation e1 = eta_hat - eta is formed at each sample
        and held over the next period, while the model part is integrated with sub-steps.
        Comparing a moving eta_hat with a held measurement inside the period would read the
        vehicle's own motion during the period as a disturbance.
        """
        c = self.config
        e1 = self._e1
        sig1 = sig(e1, self.a1)  # = rho e1, with rho = |e1|^(a1 - 1)
        corr_eta = -c.b1 * (sig1 + e1)
        corr_omega = -c.b2 * (sig(e1, self.a2) + sig1)
        corr_x = -c.b3 * (sig(e1, self.a3) + sig1)
        out = self._substeps(self.eta_hat, self.omega_hat, self.x_hat, corr_eta, corr_omega,
                             corr_x, tau)[0]
        dof = model.DOF
        self.eta_hat, self.omega_hat, self.x_hat = (out[:dof].copy(), out[dof:2 * dof].copy(),
                                                    out[2 * dof:].copy())
        self._e1 = self.eta_hat - np.asarray(eta, dtype=float)

    def body_disturbance(self) -> np.ndarray:
        """The estimate as a body-frame force (N, N m): M J^-1 (X_hat - J' nu_hat)."""
        nu_hat = self.nu_hat()
        jdot_nu = model.rotation_rate(self.eta_hat, nu_hat) @ nu_hat
        return np.asarray(self.params.mass) * np.array(
            model.body_velocity(self.eta_hat.tolist(), (self.x_hat - jdot_nu).tolist()))
