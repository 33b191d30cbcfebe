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

- ``"gauss-newton"`` (default): Gauss-Newton SQP on the residual form of the cost, condensed
  onto the variant's free moves u and the slack (eta(u) by single shooting through f1), each
  QP solved by the dense active-set solver daqp, warm-started from the variant's last active
  set; from a start that meets every bound of eq. 19 (the shifted previous plan, rate-limited
  into the variant's hold), with a backtracking line search on an exact L1 merit function,
  until the step is below tuning.gn_step_tol. Its work is bounded: at most
  ``controller.outer_iterations`` per variant and ``outer_budget`` per trigger (each variant
  at least one). Far from the formation the iterations stall rather than converge (the
  Gauss-Newton model of the rotating kinematics is poor for large heading changes: the line
  search takes steps of 1/16 to 1/32 and the merit falls by 1e-5 per iteration), so where
  they are spent the last iterate is the plan (status BY_BUDGET, counted as
  ``outer_budget_hits``): every iterate is feasible, and the next trigger goes on from it, as a
  real-time iteration does. It never calls ipopt. Every decision counts iterations, never time,
  so a run stays a pure function of its inputs;
- ``"ipopt"``: the exact-Hessian interior point reference for every variant.

The problem is defined once, in multiple-shooting variables, in stage order: U_s = u_s (5) and
X_s = [eta(s); nu(s-1)] (10) for s = 1..N (eta(0) and nu(-1) are parameters); the slack is a
sixth move of U_{N-1} carried into X_N. ipopt solves it as it is; Gauss-Newton evaluates its
cost, gradient and diagonal Hessian at the shooting point of its moves and condenses them by
the chain rule. Nothing here imports zenoh or rerun.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from uuvsim import model
from uuvsim.scenario import SOLVERS, ControllerConfig, TuningConfig
from vehicle import qp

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
BY_BUDGET = "budget"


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


class _Buffered:
    """A casadi Function called through ``Function.buffer()`` on preallocated arrays: the
    nonzeros of every input and output, read and written in place (no conversions)."""

    def __init__(self, fn: ca.Function):
        self._buf, self._call = fn.buffer()
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a).cast("B"))
        for i, a in enumerate(self.res):
            self._buf.set_res(i, memoryview(a).cast("B"))

    def __call__(self, *args) -> list[np.ndarray]:
        for dst, src in zip(self.args, args, strict=True):
            dst[:] = src
        self._call()
        return self.res


class _GaussNewton:
    """Condensed Gauss-Newton data of the outer problem, on the moves u and the slack.

    ``sensitivity(u, p)`` gives G = d eta / d u of eta(1..N) through f1; ``point(u, slack, p)``
    the multiple-shooting z of the moves (its gaps closed by the rollout), its cost and the
    terminal-set row's value; ``data(z, p, lam)`` the diagonal Gauss-Newton Hessian, the
    gradient, the terminal-set row and its value of the multiple-shooting problem at z. The
    condensed QP follows by the chain rule (see OuterNmpc).
    """

    def __init__(self, sensitivity: ca.Function, point: ca.Function, data: ca.Function):
        self.sensitivity = _Buffered(sensitivity)
        self.point = _Buffered(point)
        self.data = _Buffered(data)


@dataclass(frozen=True)
class _ShootingPoint:
    """A Gauss-Newton iterate: its moves, slack, shooting point z, cost and terminal-set
    violation (what the exact L1 merit function cost + mu * violation needs; the other rows of
    g, the gaps, are closed by the rollout)."""

    u: np.ndarray
    slack: float
    z: np.ndarray
    cost: float
    violation: float

    def merit(self, mu: float) -> float:
        return self.cost + mu * self.violation


class _VariantQp:
    """The QP of one variant's Gauss-Newton step, on its free moves and the slack, with what
    its last solve leaves for the next (in this trigger or the next): daqp's working set, a
    warm start (successive QPs of a variant differ little, and in a transient dozens of bounds
    are active, which a cold dual active-set start adds one at a time).

    Variables [du (free moves); dslack]; simple bounds on all of them, then the rows: the nu
    box of each free stage (L m restricted to the free moves) and the terminal set (last row,
    filled per step). Near the formation the nu box is inactive and daqp's set-up, which grows
    with the rows, is half as long without it: the QP is solved first with the terminal row
    only and taken if its step stays inside the box (it is then the whole QP's solution: the
    QP is convex), else solved with every row, and straight away with every row while the
    variant's last QP had one of the box's active (measured: keeping only the active rows
    and adding the violated ones takes 1.6 solves per step in a transient, and is slower).
    """

    def __init__(self, free: np.ndarray, lm: np.ndarray, tuning: TuningConfig):
        #: The variant's free moves (indices into the N*5 moves) and L m on them.
        self.free = free
        self.lm = lm
        self.nu_box_slack = tuning.nu_box_slack
        nf = free.size
        self.hess = np.zeros((nf + 1, nf + 1))
        self.hess[-1, -1] = tuning.gn_slack_curvature
        self.rows = np.zeros((nf + 1, nf + 1))
        self.rows[:-1, :-1] = lm
        #: daqp's flags of every bound and row (0 inactive, 1 active at the upper bound, 3 at
        #: the lower one), and the multipliers of the last solution (0 for rows left out).
        self.sense = np.zeros(2 * nf + 2, dtype=np.int32)
        self.multipliers = np.zeros(2 * nf + 2)
        self.box_active = False
        #: The QP without the nu box: the simple bounds and the terminal row.
        self._relaxed = np.r_[np.arange(nf + 1), 2 * nf + 1]
        self._terminal_row = np.array([nf])

    def solve(self, q, upper, lower, nu_now, nu_max) -> tuple[np.ndarray, bool]:
        """The step [du; dslack] and whether daqp solved it. ``upper``, ``lower``: every bound
        and row, as for the whole QP; ``nu_now``, ``nu_max``: nu of the free stages now, and
        its bound."""
        nf = self.free.size
        keep = None
        if not self.box_active:
            keep = self._relaxed
            dx, solved, lam = qp.solve(self.hess, q, self.rows[self._terminal_row],
                                       upper[keep], lower[keep], self.sense[keep])
            if solved and np.any(np.abs(nu_now + self.lm @ dx[:-1]) > nu_max + self.nu_box_slack):
                keep = None
        if keep is None:
            dx, solved, lam = qp.solve(self.hess, q, self.rows, upper, lower, self.sense)
        if not solved:
            return dx, False
        m = self.multipliers
        if keep is None:
            m[:] = lam
        else:
            m[:] = 0.0
            m[keep] = lam
        self.sense[:] = np.where(m > 0, 1, np.where(m < 0, 3, 0))  # daqp: lam < 0 at lower
        self.box_active = bool(np.any(m[nf + 1:-1] != 0.0))
        return dx, True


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
        self._terminal_multiplier: dict[int, float] = {}
        self._variant_qps: dict[int, _VariantQp] = {}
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
            f1 = ca.vertcat(*model.euler_eta(eta, nu_kin, self.dt, ca), nu_s)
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

    def _build_gauss_newton(self, z, p, r, cost, g, slack, rollout_symbols) -> _GaussNewton:
        """The functions of the condensed Gauss-Newton step (see :meth:`_solve_gauss_newton`).

        The Gauss-Newton Hessian 2 Jr'Jr of the multiple-shooting problem is diagonal (every
        residual of eq. 18 depends on one variable), and so is the curvature of the terminal
        set, lam_t d2T (its multiplier from the previous QP times its second derivative, which
        plain Gauss-Newton drops and then oscillates while the set is active). Neither the cost
        nor the terminal set depends on the velocity states nu(s) directly (they act through
        eta), so the chain rule needs only the moves, the poses and the slack.
        """
        n, dof = self.n, model.DOF
        eta0, nu_prev, mask, nu_first, use_first = rollout_symbols
        lam = ca.SX.sym("lam_terminal")
        jr = ca.jacobian(r, z)
        terminal_hess, _ = ca.hessian(g[-1], z)
        hess = 2 * ca.mtimes(jr.T, jr) + lam * terminal_hess
        rows, cols = hess.sparsity().get_triplet()
        if rows != cols:
            raise AssertionError("the outer Gauss-Newton Hessian must be diagonal")
        grad = 2 * ca.mtimes(jr.T, r) + self.config.terminal_slack_weight * ca.jacobian(
            slack, z).T
        a_t = ca.gradient(g[-1], z)
        inu = list(map(int, self._idx_nu.ravel()))
        if any(ca.depends_on(e, z[inu]) for e in (cost, g[-1])):
            raise AssertionError("the outer cost and terminal set must not act on nu directly")
        diag = ca.densify(ca.diag(hess))
        grad = ca.densify(grad)
        a_t = ca.densify(a_t)
        iu, ie = (list(map(int, i.ravel())) for i in (self._idx_u, self._idx_eta))
        ks = list(map(int, self._idx_slack))
        # Split by kind of variable: moves u, poses eta, the slack (both copies).
        data = ca.Function("outer_gn_data", [z, p, lam], [
            diag[iu], diag[ie], grad[iu], grad[ie], ca.sum1(grad[ks]),
            a_t[iu], a_t[ie], ca.sum1(a_t[ks]), g[-1]])
        check = ca.Function("outer_check", [z, p], [cost, ca.densify(g)])
        # Single shooting: eta(1..N) as functions of the moves, through the same f1.
        u = ca.SX.sym("u", n * dof)
        eta, nu, etas = eta0, nu_prev, []
        for s in range(n):
            nu = nu + mask[s] * u[s * dof:(s + 1) * dof]
            nu_kin = _first_velocity(nu, nu_first, use_first) if s == 0 else nu
            eta = ca.vertcat(*model.euler_eta(eta, nu_kin, self.dt, ca))
            etas.append(eta)
        etas = ca.vertcat(*etas)
        sensitivity = ca.Function("outer_sensitivity", [u, p],
                                  [ca.densify(ca.jacobian(etas, u))])
        # The line search's point: z of (u, slack) with its gaps closed by the rollout, its
        # cost and terminal-set value, in one call. nu(0..N-1) is the moves' running sum plus
        # nu(-1), in that order (as numpy's cumsum of the moves then + nu(-1) sums it), so that z
        # is bit for bit the one the line search used when it was assembled in numpy.
        slack_sym = ca.SX.sym("slack")
        parts = [None] * self._nz
        acc = 0
        for s in range(n):
            acc = acc + mask[s] * u[s * dof:(s + 1) * dof]
            for d in range(dof):
                parts[self._idx_u[s, d]] = u[s * dof + d]
                parts[self._idx_nu[s, d]] = nu_prev[d] + acc[d]
                parts[self._idx_eta[s, d]] = etas[s * dof + d]
        for k in self._idx_slack:
            parts[k] = slack_sym
        z_of_u = ca.vertcat(*parts)
        point_cost, point_g = check(z_of_u, p)
        point = ca.Function("outer_point", [u, slack_sym, p],
                            [point_cost, point_g[-1], z_of_u])
        # nu(0..N-1) = nu(-1) + L (m u): L sums the moves up to each stage.
        self._cumulate = np.kron(np.tril(np.ones((n, n))), np.eye(dof))
        self._nu_max = np.tile(np.asarray(self.config.nu_max, dtype=float), n)
        self._dnu_max = np.tile(np.asarray(self.config.dnu_max, dtype=float), n)
        return _GaussNewton(sensitivity, point, data)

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
        eta = np.asarray(eta0, dtype=float)
        for s in range(self.n):
            nu_s = nu_prev if nu_plan is None else nu_plan[s]
            z[self._idx_u[s]] = nu_s - nu_prev
            z[self._idx_nu[s]] = nu_s
            eta = np.array(model.euler_eta(eta, nu_s, self.dt))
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
        self._terminal_multiplier.clear()
        self._variant_qps.clear()

    def solve_all(self, eta0: np.ndarray, nu0: np.ndarray, ref: np.ndarray,
                  neighbours: list[np.ndarray | None], x0: np.ndarray,
                  accept=None, nu_now: np.ndarray | None = None) -> dict[int, OuterSolution]:
        """Solves the variants of one trigger from the primal start ``x0``: H = 1 first, then
        H_max, H_max - 1, ... until ``accept(costs)`` says the variants so far decide rule (20)
        (without ``accept``, all of them; a failed H = 1 ends the search).

        Gauss-Newton spends at most ``controller.outer_budget`` iterations on the whole trigger
        (each variant at most ``outer_iterations``, and at least one): a variant that finds the
        budget spent takes one iteration from its feasible start (see :meth:`solve`).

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
        """Condensed Gauss-Newton SQP from a feasible start near x0's velocity plan, for at most
        ``iterations`` steps.

        Each step solves, with daqp, the QP in (du, dslack) of the problem linearised at u, on
        the variant's free moves only (a held move u_s, m_s = 0, is 0 throughout, and the nu box
        of a held stage repeats the stage before it: both are left out of the QP):

            min 0.5 du' (diag(h_u) + G' diag(h_eta) G) du + (g_u + G' g_eta)' du
                + g_slack dslack
            s.t. the dnu and nu boxes of eq. 19 (nu = nu(-1) + L m u), slack >= 0, and the
                 terminal set linearised: T + a_u' du - dslack <= sigma_1 + slack

        (h, g: the diagonal Gauss-Newton Hessian and the gradient in the multiple-shooting
        variables; G = d eta / d u; a: the terminal set's gradient), warm-started from the
        active set of the variant's previous QP, then backtracks on the exact L1 merit function
        cost + mu max(0, terminal-set violation). Every iterate meets the boxes (they are linear
        in u and the start meets them), so the last one is a plan the vehicle may fly: where the
        steps have not fallen below tuning.gn_step_tol when ``iterations`` are spent, it is used
        with its slack raised to cover the terminal set (status BY_BUDGET).
        """
        gn, n, dof, t = self._gn, self.n, model.DOF, self.config.tuning
        nv = n * dof
        mask = self.move_mask(interval)
        nu_prev = p[dof:2 * dof]
        qp_data = self._variant_qp(interval, mask)
        free, hess, rows = qp_data.free, qp_data.hess, qp_data.rows
        nf = free.size
        nu_max, dnu_max = self._nu_max[free], self._dnu_max[free]
        u = self._feasible_moves(x0[self._idx_nu], nu_prev, mask)
        point = self._point(u, 0.0, p)
        if point.violation > 0:                          # start inside Omega + slack
            point = self._point(u, point.violation, p)
        slack = point.slack
        lam = self._terminal_multiplier.get(interval, 0.0)
        rho = self.config.terminal_slack_weight
        diagonal = np.arange(nf)
        q = np.empty(nf + 1)
        upper = np.empty(2 * nf + 2)
        lower = np.empty(2 * nf + 2)
        step, used = np.inf, 0
        while used < iterations and step > t.gn_step_tol:
            big_g = gn.sensitivity(u, p)[0].reshape((nv, nv), order="F")[:, free]
            z = point.z
            h_u, h_eta, g_u, g_eta, g_s, a_u, a_eta, a_s, t_val = gn.data(z, p, lam)
            hess[:-1, :-1] = big_g.T @ (h_eta[:, None] * big_g)
            hess[diagonal, diagonal] += h_u[free] + t.gn_regularisation
            q[:-1] = g_u[free] + big_g.T @ g_eta
            q[-1] = g_s[0]
            rows[-1, :-1] = a_u[free] + big_g.T @ a_eta
            rows[-1, -1] = a_s[0]
            nu_now = z[self._idx_nu].ravel()[free]
            u_free = u[free]
            upper[:nf], lower[:nf] = dnu_max - u_free, -dnu_max - u_free
            upper[nf], lower[nf] = np.inf, -slack
            upper[nf + 1:-1], lower[nf + 1:-1] = nu_max - nu_now, -nu_max - nu_now
            upper[-1], lower[-1] = self._ubg[-1] - t_val[0], -np.inf
            dx, solved = qp_data.solve(q, upper, lower, nu_now, nu_max)
            used += 1
            if not solved or not np.isfinite(dx).all():
                self.last_iterations = used
                self.last_status[interval] = "gauss-newton: QP failed"
                return _failed(interval)
            lam = max(0.0, float(qp_data.multipliers[-1]))
            du = np.zeros(nv)
            du[free] = dx[:-1]
            ds = dx[-1]
            mu = max(rho, 2.0 * lam)
            here = point.merit(mu)
            alpha = 1.0
            while True:
                trial = self._point(np.clip(u + alpha * du, -self._dnu_max, self._dnu_max),
                                    max(0.0, slack + alpha * ds), p)
                if alpha <= t.gn_min_step or trial.merit(mu) <= here:
                    break
                alpha *= 0.5
            point, u, slack = trial, trial.u, trial.slack
            step = float(max(np.max(np.abs(alpha * du)), abs(alpha * ds)))
        self.last_iterations = used
        status = BY_GAUSS_NEWTON
        if step > t.gn_step_tol:
            status = BY_BUDGET
            if point.violation > 0:
                point = self._point(u, slack + point.violation, p)
        z, cost = point.z, point.cost
        violation = max(point.violation, float(np.max(self._lbz - z)),
                        float(np.max(z - self._ubz)))
        if violation > t.feasibility_tol or not np.isfinite(cost) or not np.isfinite(z).all():
            self.last_status[interval] = f"gauss-newton: infeasible by {violation:.3g}"
            return _failed(interval)
        self._terminal_multiplier[interval] = lam
        self.last_status[interval] = status
        return self._solution(interval, z, cost, eta0)

    def _feasible_moves(self, nu_target: np.ndarray, nu_prev: np.ndarray,
                        mask: np.ndarray) -> np.ndarray:
        """Moves u (flat, N*5) that follow the velocities nu_target(0..N-1) as closely as the
        dnu box allows, held where the variant holds them (m_s = 0), and keep nu in its box: a
        start that meets every bound of eq. 19 (nu(-1) is inside the box). The target is
        clipped into the nu box first; following it then never leaves the box."""
        dof = model.DOF
        dnu_max, nu_max = self._dnu_max[:dof], self._nu_max[:dof]
        stages = np.flatnonzero(mask)
        target = np.clip(nu_target[stages], -nu_max, nu_max)
        start = np.clip(nu_prev, -nu_max, nu_max)
        u = np.zeros((self.n, dof))
        moves = np.diff(target, axis=0, prepend=start[None, :])
        if np.all(np.abs(moves) <= dnu_max):        # the plan itself (the usual case)
            u[stages] = moves
            return u.ravel()
        # Rate-limited, stage by stage (on floats: 5 numbers a stage, numpy's overhead would be
        # most of the work).
        nu, limit = start.tolist(), dnu_max.tolist()
        for s, goal in zip(stages.tolist(), target.tolist(), strict=True):
            move = [min(max(g - v, -d), d) for g, v, d in zip(goal, nu, limit, strict=True)]
            u[s] = move
            nu = [v + m for v, m in zip(nu, move, strict=True)]
        return u.ravel()

    def _variant_qp(self, interval: int, mask: np.ndarray) -> _VariantQp:
        """The variant's QP structure (made once per variant, kept with its warm start)."""
        cached = self._variant_qps.get(interval)
        if cached is None:
            free = np.flatnonzero(np.repeat(mask, model.DOF))
            cached = self._variant_qps[interval] = _VariantQp(
                free, self._cumulate[np.ix_(free, free)], self.config.tuning)
        return cached

    def _point(self, u, slack: float, p) -> _ShootingPoint:
        """The moves u and the slack as a multiple-shooting point, with its cost and the
        terminal set's violation."""
        cost, terminal, z = self._gn.point(u, slack, p)
        return _ShootingPoint(u, slack, z.copy(), float(cost[0]),
                              max(0.0, float(terminal[0]) - self._ubg[-1]))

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
