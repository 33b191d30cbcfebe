"""Outer loop: the kinematic NMPC of paper eqs. 18-19 and the self-triggering rule (20).

Problem P_{i,1} of UUV_i at a trigger step, over N steps with the Euler kinematics f1 (eq. 17):

    min  sum_{s<N} w_s L_{i,1}[s] + ||eta_i0(N)||^2_P1 + rho * slack
    L_{i,1}[s] = ||eta_i0(s)||^2_Q1 + ||dnu(s)||^2_R1 + sum_j ||eta_ij(s)||^2_Q1'      (eq. 18)
    s.t. eta(s+1) = eta(s) + T J(eta(s)) nu(s),  eta(0) = measured eta
         nu(s) = nu(s-1) + dnu(s),  nu(-1) = the velocity reference in force
         |nu(s)| <= nu_max, |dnu(s)| <= dnu_max                                       (eq. 19)
         ||eta_i0(N)||^2_P1 <= sigma_1 + slack,  slack >= 0
         |theta(s)| <= theta_limit (soft; ControllerConfig.tuning)

with eta_i0(s) = eta(s) - eta_0(s) - Delta_i and eta_ij(s) = eta(s) - eta_j(s) - (Delta_i -
Delta_j). The interval weights are w_s = 1/hbar for s < H and 1 after (eq. 18).

Choices where the paper is open (docs/choices.md):

- the terminal set Omega_i1 of eq. 19 is a soft constraint (exact penalty rho on a slack): from
  20 m away no velocity sequence reaches it in N steps, and a hard constraint would make the
  start infeasible;
- "held" intervals: for the variant H the moves dnu(1..H-1) are 0, so the velocity reference
  the inner loop tracks is constant over the interval (docs/architecture.md section 4);
  "open-loop" leaves them free. The hold is a parameter, a 0/1 mask m_s on the moves
  (dnu(s) = m_s u_s, the R1 term on u_s, so a masked u_s is 0 at the optimum): every variant
  has the same structure;
- the neighbour sum runs over follower neighbours; the leader enters through eta_i0 only;
- eta(1) is predicted with the free nu(0), as eq. 17 is written, or (``controller.first_move =
  "applied"``) with the velocity the vehicle has at the trigger, which is what moves it over
  the first step (the inner loop acts on nu(1) at the earliest).

One problem, two solvers (``controller.solver``):

- ``"gauss-newton"`` (default, vehicle.sqp): Gauss-Newton SQP on the residual form of the cost,
  condensed onto the variant's free moves u and the slack (eta(u) by single shooting through
  f1), each QP solved by daqp, from a start that meets every bound of eq. 19. Its work is
  bounded: at most ``controller.outer_iterations`` per variant and ``outer_budget`` per trigger
  (each variant at least one). Far from the formation the iterations stall rather than converge
  (the Gauss-Newton model of the rotating kinematics is poor for large heading changes: the line
  search takes steps of 1/16 to 1/32 and the merit falls by 1e-5 per iteration), so where they
  are spent the last iterate is the plan (status BY_BUDGET, counted as ``outer_budget_hits``):
  every iterate is feasible, and the next trigger goes on from it, as a real-time iteration
  does. It never calls ipopt;
- ``"ipopt"``: the exact-Hessian interior point reference for every variant.

The problem is defined once, in multiple-shooting variables, in stage order: U_s = u_s (5) and
X_s = [eta(s); nu(s-1)] (10) for s = 1..N (eta(0) and nu(-1) are parameters); the slack is a
sixth move of U_{N-1} carried into X_N. ipopt solves it as it is; Gauss-Newton evaluates its
cost, gradient and diagonal Hessian at the shooting point of its moves and condenses them by
the chain rule. Nothing here imports zenoh or rerun.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from uuvsim import model
from uuvsim.scenario import SOLVERS, ControllerConfig
from vehicle import sqp

#: ipopt's options beside its tolerances and iteration limit (ControllerConfig.tuning), from a
#: cold start (no multipliers yet) ... Iteration limits only: a limit in CPU seconds would make
#: a result depend on the machine's speed.
_IPOPT_COLD = {
    "expand": True,
    "print_time": False,
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "ipopt.nlp_scaling_method": "none",
    # the parameters' multipliers are never used; computing them can meet a NaN far from the
    # formation (a vehicle hundreds of metres off) and print a warning per solve
    "calc_lam_p": False,
}
#: ... and warm-started from the previous solution of the same variant.
_IPOPT_WARM = {
    "ipopt.mu_init": 1e-3,
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-6,
    "ipopt.warm_start_mult_bound_push": 1e-6,
    "ipopt.warm_start_bound_frac": 1e-6,
    "ipopt.warm_start_slack_bound_frac": 1e-6,
    "ipopt.warm_start_slack_bound_push": 1e-6,
}
_OK_STATUS = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}
#: last_status values of a solved variant: the names of the solvers (uuvsim.scenario.SOLVERS),
#: and Gauss-Newton's iterate at the end of its iterations.
BY_GAUSS_NEWTON, BY_IPOPT = SOLVERS
BY_BUDGET = sqp.BY_BUDGET


@dataclass(frozen=True)
class OuterSolution:
    """The optimum of one variant H: cost V^H, eta(0..N), nu(0..N-1), dnu(0..N-1)."""

    interval: int
    cost: float
    eta: np.ndarray
    nu: np.ndarray
    dnu: np.ndarray
    ok: bool


def _failed(interval: int) -> OuterSolution:
    empty = np.empty((0, model.DOF))
    return OuterSolution(interval, np.inf, empty, empty, empty, ok=False)


class OuterNmpc:
    """P_{i,1} for one vehicle with ``n_neighbours`` follower neighbour slots."""

    def __init__(self, config: ControllerConfig, dt: float, offset: np.ndarray,
                 neighbour_offsets: list[np.ndarray], h_max: int | None = None):
        self.config = config
        self.dt = dt
        self.n = config.horizon
        self.n_nb = len(neighbour_offsets)
        #: The variants H = 1..h_max solved at a trigger.
        self.h_max = config.h_max if h_max is None else h_max
        self._warm: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        #: How the last solve of each variant ended: BY_GAUSS_NEWTON (converged), BY_BUDGET
        #: (Gauss-Newton's iterate when its iterations were spent), BY_IPOPT, or why it failed.
        self.last_status: dict[int, str] = {}
        #: Iterations of the last solve (Gauss-Newton steps, or ipopt's), and of the last
        #: solve_all (every variant of a trigger).
        self.last_iterations = 0
        self.last_trigger_iterations = 0
        self._build(np.asarray(offset, dtype=float),
                    [np.asarray(o, dtype=float) for o in neighbour_offsets])

    # --- the problem (shared by both solvers) ------------------------------------------------

    def _build(self, offset: np.ndarray, nb_offsets: list[np.ndarray]) -> None:
        c, n, dof = self.config, self.n, model.DOF
        t = c.tuning
        eta0 = ca.SX.sym("eta0", dof)
        nu_prev = ca.SX.sym("nu_prev", dof)
        ref = ca.SX.sym("ref", dof, n + 1)            # eta_0(s), s = 0..N
        nbs = [ca.SX.sym(f"nb{j}", dof, n + 1) for j in range(self.n_nb)]
        active = ca.SX.sym("active", max(self.n_nb, 1))
        weights = ca.SX.sym("w", n)                   # 1/hbar or 1 per stage
        mask = ca.SX.sym("mask", n)                   # 0: the move dnu(s) is held at 0
        # controller.first_move = "applied": eta(1) from the velocity being applied now
        nu_first = ca.SX.sym("nu_first", dof)
        use_first = ca.SX.sym("use_first")
        sq = {k: np.sqrt(np.asarray(getattr(c, k), dtype=float))
              for k in ("q1", "r1", "p1", "q1_neighbour")}

        z, residuals, defects = [], [], []
        idx_u, idx_nu, idx_eta = [], [], []
        count = 0
        eta, nu = eta0, nu_prev
        for s in range(n):
            u = ca.SX.sym(f"u{s}", dof)
            z.append(u)
            idx_u.append(np.arange(count, count + dof))
            count += dof
            # L(s) at eta(s) (eq. 18); at s = 0 it is a constant, kept so that V^H is the whole
            # cost of eq. 18.
            sw = ca.sqrt(weights[s])
            residuals.append(sw * sq["q1"] * (eta - ref[:, s] - offset))
            residuals.append(sw * sq["r1"] * u)
            for j, (nb, nb_off) in enumerate(zip(nbs, nb_offsets, strict=True)):
                residuals.append(sw * ca.sqrt(active[j]) * sq["q1_neighbour"]
                                 * (eta - nb[:, s] - (offset - nb_off)))
            nu_s = nu + mask[s] * u
            nu_kin = _first_velocity(nu_s, nu_first, use_first) if s == 0 else nu_s
            f1 = ca.vertcat(_euler_eta(self.dt)(eta, nu_kin), nu_s)
            if s == n - 1:
                slack_move = ca.SX.sym("slack_move")
                z.append(slack_move)
                idx_slack_move = count
                count += 1
                f1 = ca.vertcat(f1, slack_move)
            x_next = ca.SX.sym(f"x{s + 1}", f1.numel())  # [eta(s+1); nu(s) (; slack)]
            z.append(x_next)
            idx_eta.append(np.arange(count, count + dof))
            idx_nu.append(np.arange(count + dof, count + 2 * dof))
            count += x_next.numel()
            defects.append(x_next - f1)
            eta, nu = x_next[:dof], x_next[dof:2 * dof]
            theta = eta[model.THETA]
            residuals.append(np.sqrt(t.theta_penalty) * ca.vertcat(
                ca.fmax(0, theta - t.theta_limit), ca.fmax(0, -theta - t.theta_limit)))
        slack = x_next[2 * dof]
        e_n = eta - ref[:, n] - offset
        residuals.append(sq["p1"] * e_n)
        terminal = ca.sumsqr(sq["p1"] * e_n)

        z = ca.vertcat(*z)
        r = ca.vertcat(*residuals)
        p = ca.vertcat(eta0, nu_prev, ca.vec(ref), *[ca.vec(b) for b in nbs], active, weights,
                       mask, nu_first, use_first)
        cost = ca.sumsqr(r) + c.terminal_slack_weight * slack
        # Each stage's gaps, then the terminal set (the last row).
        g = ca.vertcat(*defects, terminal - slack)
        self._nz, self._np, self._ng = z.numel(), p.numel(), g.numel()
        self._idx_u = np.array(idx_u)
        self._idx_nu = np.array(idx_nu)
        self._idx_eta = np.array(idx_eta)
        self._idx_slack = np.array([idx_slack_move, self._nz - 1])
        lbz = np.full(self._nz, -np.inf)
        ubz = np.full(self._nz, np.inf)
        for s in range(n):
            lbz[self._idx_u[s]], ubz[self._idx_u[s]] = -np.asarray(c.dnu_max), c.dnu_max
            lbz[self._idx_nu[s]], ubz[self._idx_nu[s]] = -np.asarray(c.nu_max), c.nu_max
        lbz[self._idx_slack] = 0.0
        self._lbz, self._ubz = lbz, ubz
        self._lbg = np.concatenate([np.zeros(self._ng - 1), [-np.inf]])
        self._ubg = np.concatenate([np.zeros(self._ng - 1), [c.sigma1]])

        self._gn = None
        if c.solver == "gauss-newton":
            self._gn = self._build_gauss_newton(z, p, r, cost, g, slack,
                                                (eta0, nu_prev, mask, nu_first, use_first))
        else:
            nlp = {"x": z, "p": p, "f": cost, "g": g}
            t = self.config.tuning
            cold = {**_IPOPT_COLD, "ipopt.tol": t.ipopt_tol,
                    "ipopt.acceptable_tol": t.ipopt_acceptable_tol,
                    "ipopt.acceptable_iter": t.ipopt_acceptable_iter,
                    "ipopt.max_iter": t.ipopt_max_iter}
            self._cold = ca.nlpsol("outer_cold", "ipopt", nlp, cold)
            self._warm_solver = ca.nlpsol("outer_warm", "ipopt", nlp, {**cold, **_IPOPT_WARM})

    def _build_gauss_newton(self, z, p, r, cost, g, slack, rollout_symbols) -> sqp.GaussNewton:
        """The Gauss-Newton solver of this problem (vehicle.sqp), with the single-shooting
        rollout it condenses through: eta(1..N) as functions of the moves, through the same f1."""
        n, dof = self.n, model.DOF
        eta0, nu_prev, mask, nu_first, use_first = rollout_symbols
        u = ca.SX.sym("u", n * dof)
        eta, nu, etas = eta0, nu_prev, []
        for s in range(n):
            nu = nu + mask[s] * u[s * dof:(s + 1) * dof]
            nu_kin = _first_velocity(nu, nu_first, use_first) if s == 0 else nu
            eta = _euler_eta(self.dt)(eta, nu_kin)
            etas.append(eta)
        problem = sqp.Problem(z, p, r, cost, g, slack, nu_prev, mask, u, ca.vertcat(*etas))
        layout = sqp.Layout(self._idx_u, self._idx_eta, self._idx_nu, self._idx_slack,
                            self._lbz, self._ubz)
        return sqp.GaussNewton(problem, layout, self.config)

    # --- parameters and guesses --------------------------------------------------------------

    def stage_weights(self, interval: int) -> np.ndarray:
        """w_s of eq. 18: 1/hbar for the first H stages, 1 after."""
        w = np.ones(self.n)
        w[:interval] = 1.0 / self.config.hbar
        return w

    def move_mask(self, interval: int) -> np.ndarray:
        """m_s: 0 where the move dnu(s) is held at 0 ("held": s = 1..H-1), else 1."""
        m = np.ones(self.n)
        if self.config.interval == "held":
            m[1:interval] = 0.0
        return m

    def parameters(self, interval: int, eta0: np.ndarray, nu0: np.ndarray, ref: np.ndarray,
                   neighbours: list[np.ndarray | None],
                   nu_now: np.ndarray | None = None) -> np.ndarray:
        """p of the variant H: eta(0), nu(-1), eta_0(0..N), eta_j(0..N), activity, w, m, and
        the velocity eta(1) is predicted with when ``nu_now`` is given (else nu(0))."""
        size = (self.n + 1) * model.DOF
        active = np.array([0.0 if nb is None else 1.0 for nb in neighbours] or [0.0])
        nb_cols = [np.zeros(size) if nb is None else np.asarray(nb).ravel() for nb in neighbours]
        first = (np.zeros(model.DOF + 1) if nu_now is None
                 else np.r_[np.asarray(nu_now, dtype=float), 1.0])
        return np.concatenate([eta0, nu0, np.asarray(ref).ravel(), *nb_cols, active,
                               self.stage_weights(interval), self.move_mask(interval), first])

    def initial_guess(self, eta0: np.ndarray, nu0: np.ndarray,
                      nu_plan: np.ndarray | None) -> np.ndarray:
        """A primal start: ``nu_plan`` (or nu0 held) rolled out through f1 from eta0."""
        z = np.zeros(self._nz)
        nu_prev = np.asarray(nu0, dtype=float)
        eta = np.asarray(eta0, dtype=float).tolist()     # f1 on floats: 5 numbers a stage
        for s in range(self.n):
            nu_s = nu_prev if nu_plan is None else nu_plan[s]
            z[self._idx_u[s]] = nu_s - nu_prev
            z[self._idx_nu[s]] = nu_s
            eta = model.euler_eta(eta, nu_s.tolist(), self.dt)
            z[self._idx_eta[s]] = eta
            nu_prev = nu_s
        return z

    def _solution(self, interval: int, z: np.ndarray, cost: float,
                  eta0: np.ndarray) -> OuterSolution:
        dnu = z[self._idx_u] * self.move_mask(interval)[:, None]
        return OuterSolution(interval, cost, np.vstack([eta0, z[self._idx_eta]]),
                             z[self._idx_nu].copy(), dnu, ok=True)

    # --- solving -----------------------------------------------------------------------------

    def forget(self) -> None:
        """Drops what the solver keeps between triggers (the terminal multipliers, the QPs'
        active sets, ipopt's multipliers): a vehicle that starts again starts as a new one."""
        self._warm.clear()
        if self._gn is not None:
            self._gn.forget()

    def solve_all(self, eta0: np.ndarray, nu0: np.ndarray, ref: np.ndarray,
                  neighbours: list[np.ndarray | None], x0: np.ndarray,
                  accept=None, nu_now: np.ndarray | None = None) -> dict[int, OuterSolution]:
        """Solves the variants of one trigger from the primal start ``x0``: H = 1 first, then
        H_max, H_max - 1, ... until ``accept(costs)`` says the variants so far decide rule (20)
        (without ``accept``, all of them; a failed H = 1 ends the search).

        Gauss-Newton spends at most ``controller.outer_budget`` iterations on the whole trigger
        (each variant at most ``outer_iterations``, and at least one): a variant that finds the
        budget spent takes one iteration from its feasible start (see :meth:`solve`), or, with
        ``controller.outer_past_budget = "stop"``, the search ends there (H = 1 is always
        solved).

        ``ref``: eta_0(s), s = 0..N, shape (N+1, 5); ``neighbours``: per slot the neighbour's
        eta_j(s), s = 0..N, or None when no fresh prediction is at hand (its term is dropped);
        ``nu_now``: see :meth:`solve`.
        """
        left = self.config.outer_budget
        out: dict[int, OuterSolution] = {}
        self.last_trigger_iterations = 0
        for h in (1, *range(self.h_max, 1, -1)):
            out[h] = self.solve(h, eta0, nu0, ref, neighbours, x0, nu_now,
                                iterations=max(1, min(self.config.outer_iterations, left)))
            left -= self.last_iterations
            self.last_trigger_iterations += self.last_iterations
            if h == 1 and not out[1].ok:
                break
            if left <= 0 and self._gn is not None and self.config.outer_past_budget == "stop":
                break
            if h > 1 and accept is not None and accept({k: v.cost for k, v in out.items()}):
                break
        return out

    def solve(self, interval: int, eta0: np.ndarray, nu0: np.ndarray, ref: np.ndarray,
              neighbours: list[np.ndarray | None], x0: np.ndarray,
              nu_now: np.ndarray | None = None, iterations: int | None = None) -> OuterSolution:
        """Solves the variant ``interval`` = H from the primal start ``x0``.

        ``nu_now``: the velocity over the first step, when eta(1) is to be predicted with it
        (``controller.first_move = "applied"``) instead of with the free nu(0).
        ``iterations``: Gauss-Newton's iteration limit (default ``outer_iterations``); ipopt
        has its own (``tuning.ipopt_max_iter``)."""
        p = self.parameters(interval, eta0, nu0, ref, neighbours, nu_now)
        self.last_iterations = 0
        if self._gn is not None:
            if iterations is None:
                iterations = self.config.outer_iterations
            return self._solve_gauss_newton(interval, p, x0, eta0, iterations)
        return self._solve_ipopt(interval, p, x0, eta0)

    def _solve_gauss_newton(self, interval: int, p: np.ndarray, x0: np.ndarray,
                            eta0: np.ndarray, iterations: int) -> OuterSolution:
        result = self._gn.solve(interval, p, x0, self.move_mask(interval), iterations)
        self.last_iterations = result.iterations
        self.last_status[interval] = result.status
        if result.z is None:
            return _failed(interval)
        return self._solution(interval, result.z, result.cost, eta0)

    def _solve_ipopt(self, interval: int, p: np.ndarray, x0: np.ndarray,
                     eta0: np.ndarray) -> OuterSolution:
        args = {"x0": np.clip(x0, self._lbz, self._ubz), "p": p, "lbx": self._lbz,
                "ubx": self._ubz, "lbg": self._lbg, "ubg": self._ubg}
        warm = self._warm.get(interval)
        solver = self._cold
        if warm is not None:
            args["lam_x0"], args["lam_g0"] = warm
            solver = self._warm_solver
        try:
            sol = solver(**args)
            status = solver.stats()["return_status"]
            self.last_iterations += solver.stats()["iter_count"]
        except RuntimeError as err:
            status = f"error: {err}"
        if status not in _OK_STATUS:
            self.last_status[interval] = f"ipopt: {status}"
            self._warm.pop(interval, None)
            return _failed(interval)
        self.last_status[interval] = BY_IPOPT
        self._warm[interval] = (np.asarray(sol["lam_x"]).ravel(),
                                np.asarray(sol["lam_g"]).ravel())
        return self._solution(interval, np.asarray(sol["x"]).ravel(), float(sol["f"]), eta0)


@functools.cache
def _euler_eta(dt: float) -> ca.Function:
    """model.euler_eta (f1 of eq. 17) as a CasADi function of (eta, nu), built once per process
    and step: called on symbols it gives the same expression as writing the formulas out, at a
    fraction of the cost of building them in Python every stage of every variant."""
    eta, nu = ca.SX.sym("eta", model.DOF), ca.SX.sym("nu", model.DOF)
    return ca.Function("euler_eta", [eta, nu], [ca.vertcat(*model.euler_eta(eta, nu, dt, ca))])


def _first_velocity(nu0, nu_first, use_first):
    """The velocity of the first step's kinematics: nu(0), or (use_first = 1) the velocity
    applied now. With use_first = 0 it is nu(0) to the last bit (0 * x + 1 * y = y)."""
    return use_first * nu_first + (1 - use_first) * nu0


def choose_interval(costs: dict[int, float], tol_abs: float, tol_rel: float) -> int:
    """H* = max{H : V^H <= V^1} (paper eq. 20), with a margin for solver tolerance.

    A cost counts as not above V^1 when V^H <= V^1 + tol_abs + tol_rel |V^1|: at steady state
    the variants differ by less than the solver's accuracy, and the bare comparison would decide
    on noise. ``costs`` maps H to V^H (failed solves: inf) and must hold H = 1.
    """
    v1 = costs[1]
    bound = v1 + tol_abs + tol_rel * abs(v1)
    return max(h for h, v in costs.items() if h == 1 or v <= bound)
