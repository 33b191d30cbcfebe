"""Outer loop: the kinematic NMPC of paper eqs. 18-19 and the self-triggering rule (20).

Problem P_{i,1} of UUV_i at a trigger step, over N steps with the Euler kinematics f1 (eq. 17):

    min  sum_{s<N} w_s L_{i,1}[s] + ||eta_i0(N)||^2_P1 + rho * slack
    L_{i,1}[s] = ||eta_i0(s)||^2_Q1 + ||dnu(s)||^2_R1 + sum_j ||eta_ij(s)||^2_Q1'      (eq. 18)
    s.t. eta(s+1) = eta(s) + T J(eta(s)) nu(s),  eta(0) = measured eta
         nu(s) = nu(s-1) + dnu(s),  nu(-1) = measured nu
         |nu(s)| <= nu_max, |dnu(s)| <= dnu_max                                       (eq. 19)
         ||eta_i0(N)||^2_P1 <= sigma_1 + slack,  slack >= 0
         |theta(s)| <= THETA_LIMIT (soft)

with eta_i0(s) = eta(s) - eta_0(s) - Delta_i and eta_ij(s) = eta(s) - eta_j(s) - (Delta_i -
Delta_j). The interval weights are w_s = 1/hbar for s < H and 1 after (eq. 18).

Choices where the paper is open (README "Choices"):

- the terminal set Omega_i1 of eq. 19 is a soft constraint (exact penalty rho on a slack): from
  20 m away no velocity sequence reaches it in N steps, and a hard constraint would make the
  start infeasible;
- "held" intervals: for the variant H the moves dnu(1..H-1) are fixed to 0, so the velocity
  reference the inner loop tracks is constant over the interval (docs/architecture.md section 4);
  "open-loop" leaves them free;
- the neighbour sum runs over follower neighbours; the leader enters through eta_i0 only.

One CasADi/ipopt NLP (multiple shooting) serves every H: the variants differ only in the
weights (parameters) and the bounds on dnu. Nothing here imports zenoh or rerun.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from uuvsim import model
from uuvsim.scenario import ControllerConfig

#: Pitch bound of the prediction (rad), kept away from J(eta)'s singularity at pi/2. It is soft
#: (squared-hinge penalty THETA_PENALTY): a vehicle restarted after it drifted with no thrust
#: may be pitched beyond it, and a hard bound would leave it with no feasible plan at all.
THETA_LIMIT = 1.0
THETA_PENALTY = 1e3
#: ipopt from a cold start (no multipliers yet) ...
_IPOPT_COLD = {
    "expand": True,
    "print_time": False,
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "ipopt.tol": 1e-7,
    "ipopt.acceptable_tol": 1e-5,
    "ipopt.acceptable_iter": 3,
    "ipopt.max_iter": 300,
    "ipopt.max_cpu_time": 1.0,
    "ipopt.nlp_scaling_method": "none",
}
#: ... and warm-started from the previous solution of the same variant (solvers.md).
_IPOPT_WARM = {
    **_IPOPT_COLD,
    "ipopt.mu_init": 1e-3,
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-6,
    "ipopt.warm_start_mult_bound_push": 1e-6,
    "ipopt.warm_start_bound_frac": 1e-6,
    "ipopt.warm_start_slack_bound_frac": 1e-6,
    "ipopt.warm_start_slack_bound_push": 1e-6,
}
_OK_STATUS = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}


@dataclass(frozen=True)
class OuterSolution:
    """The optimum of one variant H: cost V^H, eta(0..N), nu(0..N-1), dnu(0..N-1)."""

    interval: int
    cost: float
    eta: np.ndarray
    nu: np.ndarray
    dnu: np.ndarray
    ok: bool


class OuterNmpc:
    """P_{i,1} for one vehicle with ``n_neighbours`` follower neighbour slots."""

    def __init__(self, config: ControllerConfig, dt: float, offset: np.ndarray,
                 neighbour_offsets: list[np.ndarray]):
        self.config = config
        self.dt = dt
        self.n = config.horizon
        self.n_nb = len(neighbour_offsets)
        self._build(np.asarray(offset, dtype=float),
                    [np.asarray(o, dtype=float) for o in neighbour_offsets])
        self._warm: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        #: ipopt's return status and iteration count of the last solve, for logs and tests.
        self.last_status = ""
        self.last_iterations = 0

    # --- the NLP ----------------------------------------------------------------------------

    def _build(self, offset: np.ndarray, nb_offsets: list[np.ndarray]) -> None:
        c, n, dof = self.config, self.n, model.DOF
        eta0 = ca.SX.sym("eta0", dof)
        nu_prev = ca.SX.sym("nu_prev", dof)
        ref = ca.SX.sym("ref", dof, n + 1)            # eta_0(s), s = 0..N
        nbs = [ca.SX.sym(f"nb{j}", dof, n + 1) for j in range(self.n_nb)]
        active = ca.SX.sym("active", max(self.n_nb, 1))
        weights = ca.SX.sym("w", n)                   # 1/hbar or 1 per stage
        q1, r1, p1 = (ca.DM(getattr(c, k)) for k in ("q1", "r1", "p1"))
        q1n = ca.DM(c.q1_neighbour)

        w, lbw_keys, g = [], [], []
        eta = eta0
        nu = nu_prev
        cost = 0
        for s in range(n):
            dnu = ca.SX.sym(f"dnu{s}", dof)
            nu_s = ca.SX.sym(f"nu{s}", dof)
            eta_next = ca.SX.sym(f"eta{s + 1}", dof)
            w += [dnu, nu_s, eta_next]
            lbw_keys += [("dnu", s), ("nu", s), ("eta", s + 1)]
            g += [nu_s - nu - dnu, eta_next - ca.vertcat(*model.euler_eta(eta, nu_s, self.dt, ca))]
            e0 = eta - ref[:, s] - offset
            stage = ca.sumsqr(ca.sqrt(q1) * e0) + ca.sumsqr(ca.sqrt(r1) * dnu)
            for j, (nb, nb_off) in enumerate(zip(nbs, nb_offsets, strict=True)):
                eij = eta - nb[:, s] - (offset - nb_off)
                stage += active[j] * ca.sumsqr(ca.sqrt(q1n) * eij)
            cost += weights[s] * stage
            theta = eta_next[model.THETA]
            cost += THETA_PENALTY * (ca.fmax(0, theta - THETA_LIMIT) ** 2
                                     + ca.fmax(0, -theta - THETA_LIMIT) ** 2)
            eta, nu = eta_next, nu_s
        slack = ca.SX.sym("slack")
        w.append(slack)
        e_n = eta - ref[:, n] - offset
        terminal = ca.sumsqr(ca.sqrt(p1) * e_n)
        cost += terminal + c.terminal_slack_weight * slack
        g.append(terminal - slack)

        p = ca.vertcat(eta0, nu_prev, ca.vec(ref), *[ca.vec(b) for b in nbs], active, weights)
        nlp = {"x": ca.vertcat(*w), "p": p, "f": cost, "g": ca.vertcat(*g)}
        self._cold = ca.nlpsol("outer_cold", "ipopt", nlp, _IPOPT_COLD)
        self._warm_solver = ca.nlpsol("outer_warm", "ipopt", nlp, _IPOPT_WARM)
        self._nx = int(ca.vertcat(*w).numel())
        self._ng_eq = n * 2 * dof
        self._keys = lbw_keys
        stride = 3 * dof
        self._idx_dnu = np.array([s * stride + np.arange(dof) for s in range(n)])
        self._idx_nu = self._idx_dnu + dof
        self._idx_eta = self._idx_dnu + 2 * dof
        # Bounds that every variant shares.
        lbx = np.full(self._nx, -np.inf)
        ubx = np.full(self._nx, np.inf)
        for s in range(n):
            lbx[self._idx_dnu[s]] = -np.asarray(c.dnu_max)
            ubx[self._idx_dnu[s]] = np.asarray(c.dnu_max)
            lbx[self._idx_nu[s]] = -np.asarray(c.nu_max)
            ubx[self._idx_nu[s]] = np.asarray(c.nu_max)
        lbx[-1], ubx[-1] = 0.0, np.inf
        self._lbx, self._ubx = lbx, ubx
        self._lbg = np.concatenate([np.zeros(self._ng_eq), [-np.inf]])
        self._ubg = np.concatenate([np.zeros(self._ng_eq), [c.sigma1]])

    def stage_weights(self, interval: int) -> np.ndarray:
        """w_s of eq. 18: 1/hbar for the first H stages, 1 after."""
        w = np.ones(self.n)
        w[:interval] = 1.0 / self.config.hbar
        return w

    def _bounds(self, interval: int) -> tuple[np.ndarray, np.ndarray]:
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        if self.config.interval == "held":
            for s in range(1, interval):
                lbx[self._idx_dnu[s]] = 0.0
                ubx[self._idx_dnu[s]] = 0.0
        return lbx, ubx

    def initial_guess(self, eta0: np.ndarray, nu0: np.ndarray,
                      nu_plan: np.ndarray | None) -> np.ndarray:
        """A primal start: ``nu_plan`` (or nu0 held) rolled out through f1 from eta0."""
        x = np.zeros(self._nx)
        nu_prev = np.asarray(nu0, dtype=float)
        eta = np.asarray(eta0, dtype=float)
        for s in range(self.n):
            nu_s = nu_prev if nu_plan is None else nu_plan[s]
            x[self._idx_dnu[s]] = nu_s - nu_prev
            x[self._idx_nu[s]] = nu_s
            eta = np.array(model.euler_eta(eta, nu_s, self.dt))
            x[self._idx_eta[s]] = eta
            nu_prev = nu_s
        return x

    def solve(self, interval: int, eta0: np.ndarray, nu0: np.ndarray, ref: np.ndarray,
              neighbours: list[np.ndarray | None], x0: np.ndarray) -> OuterSolution:
        """Solves the variant ``interval`` = H from the primal start ``x0``.

        ``ref``: eta_0(s), s = 0..N, shape (N+1, 5); ``neighbours``: per slot the neighbour's
        eta_j(s), s = 0..N, or None when no fresh prediction is at hand (its term is dropped).
        """
        active = np.array([0.0 if nb is None else 1.0 for nb in neighbours] or [0.0])
        nb_cols = [np.zeros((self.n + 1) * model.DOF) if nb is None else nb.ravel()
                   for nb in neighbours]
        p = np.concatenate([eta0, nu0, ref.ravel(), *nb_cols, active,
                            self.stage_weights(interval)])
        lbx, ubx = self._bounds(interval)
        x0 = np.clip(x0, lbx, ubx)
        args = {"x0": x0, "p": p, "lbx": lbx, "ubx": ubx, "lbg": self._lbg, "ubg": self._ubg}
        warm = self._warm.get(interval)
        solver = self._cold
        if warm is not None:
            args["lam_x0"], args["lam_g0"] = warm[1], warm[2]
            solver = self._warm_solver
        try:
            sol = solver(**args)
            self.last_status = solver.stats()["return_status"]
            self.last_iterations = solver.stats()["iter_count"]
        except RuntimeError as err:
            self.last_status = f"error: {err}"
        ok = self.last_status in _OK_STATUS
        if not ok:
            self._warm.pop(interval, None)
            return OuterSolution(interval, np.inf, np.empty((0, 5)), np.empty((0, 5)),
                                 np.empty((0, 5)), ok=False)
        x = np.asarray(sol["x"]).ravel()
        self._warm[interval] = (x, np.asarray(sol["lam_x"]).ravel(),
                                np.asarray(sol["lam_g"]).ravel())
        eta = np.vstack([eta0, x[self._idx_eta]])
        return OuterSolution(interval, float(sol["f"]), eta, x[self._idx_nu], x[self._idx_dnu],
                             ok=True)


def choose_interval(costs: dict[int, float], tol_abs: float, tol_rel: float) -> int:
    """H* = max{H : V^H <= V^1} (paper eq. 20), with a margin for solver tolerance.

    A cost counts as not above V^1 when V^H <= V^1 + tol_abs + tol_rel |V^1|: at steady state
    the variants differ by less than the solver's accuracy, and the bare comparison would decide
    on noise. ``costs`` maps H to V^H (failed solves: inf) and must hold H = 1.
    """
    v1 = costs[1]
    bound = v1 + tol_abs + tol_rel * abs(v1)
    return max(h for h, v in costs.items() if h == 1 or v <= bound)
