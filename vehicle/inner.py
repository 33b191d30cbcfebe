"""Inner loop: the velocity RMPC of paper eqs. 21-22 and the auxiliary law of eqs. 23-25.

Every step, from the *nominal* velocity nu_bar (the tube centre of eq. 25), with the Euler model
f2 of eq. 17 linearised at nu_bar, nu(s+1) = A nu(s) + B tau(s) + c:

    min  sum_{s=1}^{N-1} ||nu(s) - nu_ref(s)||^2_Q2 + sum_j ||nu(s) - nu_j(s)||^2_Q2'
         + ||nu(N) - nu_ref(N)||^2_P2 + sum_{s<N} ||tau(s) / tau_max||^2_R2           (eq. 21)
    s.t. |nu(s)| <= nu_max, tau_lo <= tau(s) <= tau_hi                               (eq. 22)

The applied thrust is tau' = sat(tau_bar(0) + kappa (nu_bar - nu) - tau_d_hat) (eqs. 24-25 with
the FESO compensation), and nu_bar advances with the nominal model and tau_bar(0).

Choices (README "Choices"):

- R2 weighs the thrust normalised by tau_max: the paper's R2 = 1e-3 on newtons would make 100 N
  cost as much as a 0.3 m/s velocity error, and the loop would barely act.
- Eq. 23 as printed is not a Riccati equation of any standard form (P = A A', a factor 2 on
  both quadratic terms). We solve the standard discrete algebraic Riccati equation of the
  velocity error model e+ = A e + B u, P = Q2 + A'PA - A'PB (R + B'PB)^-1 B'PA with
  R = diag(R2 / tau_max^2), and take kappa = (R + B'PB)^-1 B'PA, so that A - B kappa is
  stable; it is the LQR ancillary law of tube MPC, which is what eqs. 24-26 describe.
- The thrust bounds of the QP leave room for the compensation: tau_lo = -tau_max - comp,
  tau_hi = tau_max - comp.

Nothing here imports zenoh or rerun.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from uuvsim import model
from uuvsim.scenario import ControllerConfig

#: Share of tau_max the disturbance compensation may take, so the QP keeps some authority.
COMPENSATION_SHARE = 0.8
_QP_OPTIONS = {"printLevel": "none", "error_on_fail": False, "sparse": False}


def dare(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray,
         tol: float = 1e-10, max_iter: int = 10000) -> np.ndarray:
    """Solves P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA by fixed-point iteration."""
    p = q.copy()
    for _ in range(max_iter):
        bp = b.T @ p
        gain = np.linalg.solve(r + bp @ b, bp @ a)
        nxt = q + a.T @ p @ a - a.T @ p @ b @ gain
        if np.max(np.abs(nxt - p)) <= tol * max(1.0, np.max(np.abs(p))):
            return nxt
        p = nxt
    raise RuntimeError("DARE iteration did not converge")


def auxiliary_gain(a: np.ndarray, b: np.ndarray, config: ControllerConfig) -> np.ndarray:
    """kappa of the auxiliary law tau = kappa e (see the module docstring for what we solve)."""
    q = np.diag(config.q2)
    r = np.diag(np.asarray(config.r2) / np.asarray(config.tau_max) ** 2)
    p = dare(a, b, q, r)
    return np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)


class InnerRmpc:
    """The condensed velocity QP of one vehicle, solved with qpOASES (dense)."""

    def __init__(self, config: ControllerConfig, params: model.VehicleParams, dt: float,
                 n_neighbours: int):
        self.config = config
        self.params = params
        self.dt = dt
        self.n = config.horizon
        self.n_nb = n_neighbours
        dof, n = model.DOF, self.n
        nv = n * dof
        sparsity = {"h": ca.Sparsity.dense(nv, nv), "a": ca.Sparsity.dense(nv, nv)}
        self._qp = ca.conic("inner", "qpoases", sparsity, _QP_OPTIONS)
        self._tau_scale = 1.0 / np.asarray(config.tau_max)
        self._r = np.tile(np.asarray(config.r2) * self._tau_scale**2, n)
        self._nu_max = np.tile(np.asarray(config.nu_max), n)
        self._warm: np.ndarray | None = None

    def solve(self, nu_bar: np.ndarray, nu_ref: np.ndarray, neighbour_nu: list[np.ndarray | None],
              compensation: np.ndarray) -> tuple[np.ndarray, bool]:
        """tau_bar(0..N-1), shape (N, 5), and whether the QP succeeded.

        ``nu_ref``: nu_ref(s), s = 0..N (N+1, 5); ``neighbour_nu``: per slot nu_j(s), s = 0..N, or
        None; ``compensation``: the force added to tau_bar (it narrows the thrust bounds).
        """
        c, n, dof = self.config, self.n, model.DOF
        a, b, aff = model.linearised_nu(nu_bar, self.params, self.dt)
        # Condensed prediction: nu(s+1) = Phi_s nu_bar + sum_l Gamma_{s,l} tau_l + psi_s.
        gamma = np.zeros((n * dof, n * dof))
        free = np.zeros(n * dof)
        powers = [np.eye(dof)]
        for _ in range(n):
            powers.append(a @ powers[-1])
        state = np.asarray(nu_bar, dtype=float)
        for s in range(n):
            state = a @ state + aff
            free[s * dof:(s + 1) * dof] = state
            for m in range(s + 1):
                gamma[s * dof:(s + 1) * dof, m * dof:(m + 1) * dof] = powers[s - m] @ b
        # Weights and targets per predicted nu(s+1), s = 0..N-1 (the last one is terminal).
        weight = np.zeros(n * dof)
        target_weighted = np.zeros(n * dof)
        for s in range(n):
            rows = slice(s * dof, (s + 1) * dof)
            w_ref = np.asarray(c.p2 if s == n - 1 else c.q2)
            weight[rows] += w_ref
            target_weighted[rows] += w_ref * nu_ref[s + 1]
            if s < n - 1:
                for nb in neighbour_nu:
                    if nb is not None:
                        weight[rows] += np.asarray(c.q2_neighbour)
                        target_weighted[rows] += np.asarray(c.q2_neighbour) * nb[s + 1]
        gw = gamma.T * weight
        hess = 2.0 * (gw @ gamma + np.diag(self._r))
        grad = 2.0 * (gw @ free - gamma.T @ target_weighted)
        comp = np.tile(compensation, n)
        tau_max = np.tile(np.asarray(c.tau_max), n)
        args = {"h": hess, "g": grad, "a": gamma, "lba": -self._nu_max - free,
                "uba": self._nu_max - free, "lbx": -tau_max - comp, "ubx": tau_max - comp}
        if self._warm is not None:
            args["x0"] = np.clip(self._warm, args["lbx"], args["ubx"])
        sol = self._qp(**args)
        ok = bool(self._qp.stats()["success"])
        tau = np.asarray(sol["x"]).reshape(n, dof)
        if ok:
            self._warm = np.concatenate([tau[1:].ravel(), tau[-1]])
        return tau, ok
