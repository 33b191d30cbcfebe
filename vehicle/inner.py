"""Inner loop: the velocity RMPC of paper eqs. 21-22 and the auxiliary law of eqs. 23-25.

Every step, from the *nominal* velocity nu_bar (the tube centre of eq. 25), with the Euler model
f2 of eq. 17 linearised at nu_bar, nu(s+1) = A nu(s) + B tau(s) + c:

    min  sum_{s=1}^{N-1} ||nu(s) - nu_ref(s)||^2_Q2 + sum_j ||nu(s) - nu_j(s)||^2_Q2'
         + ||nu(N) - nu_ref(N)||^2_P2 + sum_{s<N} ||tau(s) / tau_max||^2_R2           (eq. 21)
    s.t. |nu(s)| <= nu_max, tau_lo <= tau(s) <= tau_hi                               (eq. 22)

The applied thrust is tau' = sat(tau_bar(0) + kappa (nu_bar - nu) - tau_d_hat) (eqs. 24-25 with
the FESO compensation), and nu_bar advances with the nominal model and tau_bar(0).

Choices (docs/choices.md):

- R2 weighs the thrust normalised by tau_max: the paper's R2 = 1e-3 on newtons would make 100 N
  of surge thrust cost as much as a 3.2 m/s surge velocity error (Q2_u = 1: 1e-3 x 100^2 =
  3.2^2), and the QP would barely act.
- Eq. 23 as printed is not a Riccati equation of any standard form (P = A A', a factor 2 on
  both quadratic terms). We solve the standard discrete algebraic Riccati equation of the
  velocity error model e+ = A e + B u, P = Q2 + A'PA - A'PB (R + B'PB)^-1 B'PA, and take
  kappa = (R + B'PB)^-1 B'PA, so that A - B kappa is stable; it is the LQR ancillary law of
  tube MPC, which is what eqs. 24-26 describe. R is R2 / tau_max^2 (``auxiliary_weight =
  "normalised"``, the default: kappa_u ~ 996 N s/m, A - B kappa nearly deadbeat) or R2 on
  newtons (``"newtons"``: kappa_u ~ 6.6 N s/m, eigenvalues 0.76-0.93); docs/choices.md has
  both measured on sim1 and sim2.
- kappa is computed once, at nu = 0, not at the QP's nu_bar: over the whole nu_max box the
  normalised gain keeps A(nu) - B kappa stable (spectral radius at most 0.38; A(nu) alone
  reaches 1.11), so relinearising would cost a Riccati solve per step for no stability gained
  (tests/test_inner.py checks the box).
- The thrust bounds of the QP leave room for the compensation: tau_lo = -tau_max - comp,
  tau_hi = tau_max - comp.

Nothing here imports zenoh or rerun.
"""

from __future__ import annotations

import numpy as np

from uuvsim import model
from uuvsim.scenario import ControllerConfig
from vehicle import qp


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
    r2 = np.asarray(config.r2, dtype=float)
    r = np.diag(r2 / np.asarray(config.tau_max) ** 2 if config.auxiliary_weight == "normalised"
                else r2)
    p = dare(a, b, q, r)
    return np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)


class InnerRmpc:
    """The condensed velocity QP of one vehicle (75 variables), solved with daqp.

    daqp is a dual active-set solver for small dense QPs: 0.065 ms on this problem against
    0.67 ms for qpOASES (dense) through casadi, with the same solution to 1e-12 (measured on
    one core). It starts cold every step; at that cost a warm start buys nothing.
    """

    def __init__(self, config: ControllerConfig, params: model.VehicleParams, dt: float,
                 n_neighbours: int):
        self.config = config
        self.params = params
        self.dt = dt
        self.n = config.horizon
        self.n_nb = n_neighbours
        dof, n = model.DOF, self.n
        self._tau_scale = 1.0 / np.asarray(config.tau_max)
        self._r = np.tile(np.asarray(config.r2) * self._tau_scale**2, n)
        self._nu_max = np.tile(np.asarray(config.nu_max), n)
        self._sense = np.zeros(2 * n * dof, dtype=np.int32)  # all inequalities
        # Block (s, m) of Gamma is A^(s-m) B below the diagonal, 0 above (s - m < 0): Gamma is
        # one gather from [A^0 B, ..., A^(N-1) B, 0], by the flat index of each of its entries.
        s, m = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        lag = np.where(s >= m, s - m, n)                 # n: the zero block
        row, col = np.meshgrid(np.arange(dof), np.arange(dof), indexing="ij")
        self._gamma_index = ((lag[:, None, :, None] * dof + row[None, :, None, :]) * dof
                             + col[None, :, None, :]).reshape(n * dof, n * dof)
        self._ab = np.zeros((n + 1, dof, dof))
        self._r_diag = np.diag(self._r)
        self._tau_max_stage = np.asarray(config.tau_max, dtype=float)
        self._eye = np.eye(dof)
        #: Q2 on nu(1..N-1) and P2 on nu(N); Q2' per neighbour (eq. 21).
        self._w_ref = np.tile(np.asarray(config.q2, dtype=float), (n, 1))
        self._w_ref[-1] = config.p2
        self._w_nb = np.asarray(config.q2_neighbour, dtype=float)

    def solve(self, nu_bar: np.ndarray, nu_ref: np.ndarray, neighbour_nu: list[np.ndarray | None],
              compensation: np.ndarray) -> tuple[np.ndarray, bool]:
        """tau_bar(0..N-1), shape (N, 5), and whether the QP succeeded.

        ``nu_ref``: nu_ref(s), s = 0..N (N+1, 5); ``neighbour_nu``: per slot nu_j(s), s = 0..N, or
        None; ``compensation``: the force added to tau_bar (it narrows the thrust bounds).
        """
        n, dof = self.n, model.DOF
        a, b, aff = model.linearised_nu(nu_bar, self.params, self.dt)
        # Condensed prediction nu(s+1) = A^(s+1) nu_bar + sum_{k<=s} A^k c + sum_m A^(s-m) B tau_m:
        # the matrix powers once, then every block of Gamma by index (block lower Toeplitz).
        powers = np.empty((n + 1, dof, dof))
        powers[0] = self._eye
        for k in range(n):
            np.matmul(a, powers[k], out=powers[k + 1])
        ab = self._ab
        np.matmul(powers[:n], b, out=ab[:n])              # A^k B, k = 0..N-1; ab[N] = 0
        gamma = ab.ravel()[self._gamma_index]
        free = (powers[1:] @ np.asarray(nu_bar, dtype=float)
                + np.cumsum(powers[:n] @ aff, axis=0)).ravel()
        # Weights and targets per predicted nu(s+1), s = 0..N-1 (the last one is terminal).
        targets = nu_ref[1:] * self._w_ref
        weight = self._w_ref.copy()
        for nb in neighbour_nu:
            if nb is not None:
                weight[:-1] += self._w_nb
                targets[:-1] += self._w_nb * nb[1:n]
        weight = weight.ravel()
        gw = gamma.T * weight
        hess = 2.0 * (gw @ gamma + self._r_diag)
        grad = 2.0 * (gw @ free - gamma.T @ targets.ravel())
        # daqp: the first N*5 bounds are simple bounds on tau (the same each stage), the rest
        # rows of Gamma (nu box).
        upper, lower = np.empty(2 * n * dof), np.empty(2 * n * dof)
        upper[:n * dof].reshape(n, dof)[:] = self._tau_max_stage - compensation
        lower[:n * dof].reshape(n, dof)[:] = -self._tau_max_stage - compensation
        upper[n * dof:] = self._nu_max - free
        lower[n * dof:] = -self._nu_max - free
        x, ok, _ = qp.solve(hess, grad, gamma, upper, lower, self._sense)
        tau = x.reshape(n, dof)
        return tau, ok
