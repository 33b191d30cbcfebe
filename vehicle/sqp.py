"""The outer problem's default solver: a condensed Gauss-Newton SQP with bounded work.

vehicle.outer defines P_{i,1} (paper eqs. 18-19) once, in multiple-shooting variables; this
module solves it. Each iteration evaluates the cost's diagonal Gauss-Newton Hessian, its gradient
and the terminal set at the shooting point of the moves u, condenses them onto the variant's free
moves and the slack by the chain rule, solves the QP with daqp (warm-started from the variant's
last active set) and backtracks on an exact L1 merit function (see :meth:`GaussNewton.solve`).
Every iterate meets the boxes of eq. 19, so the iterate at the end of the budget is a plan the
vehicle may fly. Every decision counts iterations, never time: a run stays a pure function of its
inputs. Nothing here imports zenoh or rerun.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from uuvsim import model
from uuvsim.scenario import SOLVERS, ControllerConfig, TuningConfig
from uuvsim.symbolic import Buffered
from vehicle import qp

#: The status of a converged solve (the solver's name, uuvsim.scenario.SOLVERS) and of the
#: iterate taken when the iterations were spent.
CONVERGED, BY_BUDGET = SOLVERS[0], "budget"


@dataclass(frozen=True)
class Layout:
    """Where the variables of the multiple-shooting problem are in z (vehicle.outer builds it):
    per stage s the move u_s, the pose eta(s+1) and the velocity nu(s) (each (N, 5)), both
    copies of the slack, and z's bounds."""

    u: np.ndarray
    eta: np.ndarray
    nu: np.ndarray
    slack: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


@dataclass(frozen=True)
class Problem:
    """The symbols of the outer problem that the Gauss-Newton functions are built from: z, p,
    the residuals r of eq. 18 (cost = ||r||^2 + rho slack), the constraints g (the gaps, then the
    terminal set), the slack, nu(-1) and the move mask m_s, and the single-shooting rollout:
    the poses eta(1..N) as functions of the moves u (N*5), through the same f1."""

    z: ca.SX
    p: ca.SX
    r: ca.SX
    cost: ca.SX
    g: ca.SX
    slack: ca.SX
    nu_prev: ca.SX
    mask: ca.SX
    u: ca.SX
    etas: ca.SX


@dataclass(frozen=True)
class Result:
    """How one variant's solve ended: z and its cost (None where it failed), the status
    (CONVERGED, BY_BUDGET, or why it failed) and the iterations used."""

    z: np.ndarray | None
    cost: float
    status: str
    iterations: int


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
            if solved and (np.abs(nu_now + self.lm @ dx[:-1]) > nu_max + self.nu_box_slack).any():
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
        self.box_active = bool((m[nf + 1:-1] != 0.0).any())
        return dx, True


class GaussNewton:
    """The condensed Gauss-Newton SQP of one vehicle's outer problem, with what it keeps between
    triggers per variant: the terminal set's multiplier and the QP's active set."""

    def __init__(self, problem: Problem, layout: Layout, config: ControllerConfig):
        self.config, self.layout = config, layout
        self.n = config.horizon
        #: sigma_1 of eq. 19: the terminal set's bound.
        self.sigma1 = float(config.sigma1)
        self._terminal_multiplier: dict[int, float] = {}
        self._variant_qps: dict[int, _VariantQp] = {}
        self._build(problem)

    def _build(self, pr: Problem) -> None:
        """The functions of the condensed Gauss-Newton step (see :meth:`solve`).

        The Gauss-Newton Hessian 2 Jr'Jr of the multiple-shooting problem is diagonal (every
        residual of eq. 18 depends on one variable), and so is the curvature of the terminal
        set, lam_t d2T (its multiplier from the previous QP times its second derivative, which
        plain Gauss-Newton drops and then oscillates while the set is active). Neither the cost
        nor the terminal set depends on the velocity states nu(s) directly (they act through
        eta), so the chain rule needs only the moves, the poses and the slack.
        """
        n, dof, lay = self.n, model.DOF, self.layout
        z, p, g = pr.z, pr.p, pr.g
        lam = ca.SX.sym("lam_terminal")
        jr = ca.jacobian(pr.r, z)
        terminal_hess, _ = ca.hessian(g[-1], z)
        hess = 2 * ca.mtimes(jr.T, jr) + lam * terminal_hess
        rows, cols = hess.sparsity().get_triplet()
        if rows != cols:
            raise AssertionError("the outer Gauss-Newton Hessian must be diagonal")
        grad = 2 * ca.mtimes(jr.T, pr.r) + self.config.terminal_slack_weight * ca.jacobian(
            pr.slack, z).T
        a_t = ca.gradient(g[-1], z)
        inu = list(map(int, lay.nu.ravel()))
        if any(ca.depends_on(e, z[inu]) for e in (pr.cost, g[-1])):
            raise AssertionError("the outer cost and terminal set must not act on nu directly")
        diag = ca.densify(ca.diag(hess))
        grad = ca.densify(grad)
        a_t = ca.densify(a_t)
        iu, ie = (list(map(int, i.ravel())) for i in (lay.u, lay.eta))
        ks = list(map(int, lay.slack))
        # Split by kind of variable: moves u, poses eta, the slack (both copies).
        self._data = Buffered(ca.Function("outer_gn_data", [z, p, lam], [
            diag[iu], diag[ie], grad[iu], grad[ie], ca.sum1(grad[ks]),
            a_t[iu], a_t[ie], ca.sum1(a_t[ks]), g[-1]]))
        check = ca.Function("outer_check", [z, p], [pr.cost, ca.densify(g)])
        u, etas = pr.u, pr.etas
        self._sensitivity = Buffered(ca.Function("outer_sensitivity", [u, p],
                                                  [ca.densify(ca.jacobian(etas, u))]))
        # The line search's point: z of (u, slack) with its gaps closed by the rollout, its
        # cost and terminal-set value, in one call. nu(0..N-1) is the moves' running sum plus
        # nu(-1), in that order (as numpy's cumsum of the moves then + nu(-1) sums it), so that z
        # is bit for bit the one the line search used when it was assembled in numpy.
        slack_sym = ca.SX.sym("slack")
        parts = [None] * z.numel()
        acc = 0
        for s in range(n):
            acc = acc + pr.mask[s] * u[s * dof:(s + 1) * dof]
            for d in range(dof):
                parts[lay.u[s, d]] = u[s * dof + d]
                parts[lay.nu[s, d]] = pr.nu_prev[d] + acc[d]
                parts[lay.eta[s, d]] = etas[s * dof + d]
        for k in lay.slack:
            parts[k] = slack_sym
        z_of_u = ca.vertcat(*parts)
        point_cost, point_g = check(z_of_u, p)
        self._point_fn = Buffered(ca.Function("outer_point", [u, slack_sym, p],
                                               [point_cost, point_g[-1], z_of_u]))
        # nu(0..N-1) = nu(-1) + L (m u): L sums the moves up to each stage.
        self._cumulate = np.kron(np.tril(np.ones((n, n))), np.eye(dof))
        self._nu_max = np.tile(np.asarray(self.config.nu_max, dtype=float), n)
        self._dnu_max = np.tile(np.asarray(self.config.dnu_max, dtype=float), n)

    def forget(self) -> None:
        """Drops the terminal multipliers and the QPs' active sets."""
        self._terminal_multiplier.clear()
        self._variant_qps.clear()

    def solve(self, interval: int, p: np.ndarray, x0: np.ndarray, mask: np.ndarray,
              iterations: int) -> Result:
        """Condensed Gauss-Newton SQP from a feasible start near x0's velocity plan, for at most
        ``iterations`` steps; ``mask``: the variant's move mask m_s (vehicle.outer).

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
        n, dof, t, lay = self.n, model.DOF, self.config.tuning, self.layout
        nv = n * dof
        nu_prev = p[dof:2 * dof]
        qp_data = self._variant_qp(interval, mask)
        free, hess, rows = qp_data.free, qp_data.hess, qp_data.rows
        nf = free.size
        nu_max, dnu_max = self._nu_max[free], self._dnu_max[free]
        u = self._feasible_moves(x0[lay.nu], nu_prev, mask)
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
            big_g = self._sensitivity(u, p)[0].reshape((nv, nv), order="F")[:, free]
            z = point.z
            h_u, h_eta, g_u, g_eta, g_s, a_u, a_eta, a_s, t_val = self._data(z, p, lam)
            hess[:-1, :-1] = big_g.T @ (h_eta[:, None] * big_g)
            hess[diagonal, diagonal] += h_u[free] + t.gn_regularisation
            q[:-1] = g_u[free] + big_g.T @ g_eta
            q[-1] = g_s[0]
            rows[-1, :-1] = a_u[free] + big_g.T @ a_eta
            rows[-1, -1] = a_s[0]
            nu_now = z[lay.nu].ravel()[free]
            u_free = u[free]
            upper[:nf], lower[:nf] = dnu_max - u_free, -dnu_max - u_free
            upper[nf], lower[nf] = np.inf, -slack
            upper[nf + 1:-1], lower[nf + 1:-1] = nu_max - nu_now, -nu_max - nu_now
            upper[-1], lower[-1] = self.sigma1 - t_val[0], -np.inf
            dx, solved = qp_data.solve(q, upper, lower, nu_now, nu_max)
            used += 1
            if not solved or not np.isfinite(dx).all():
                return Result(None, np.inf, "gauss-newton: QP failed", used)
            lam = max(0.0, float(qp_data.multipliers[-1]))
            du = np.zeros(nv)
            du[free] = dx[:-1]
            ds = dx[-1]
            mu = max(rho, 2.0 * lam)
            here = point.merit(mu)
            alpha = 1.0
            while True:
                trial = self._point((u + alpha * du).clip(-self._dnu_max, self._dnu_max),
                                    max(0.0, slack + alpha * ds), p)
                if alpha <= t.gn_min_step or trial.merit(mu) <= here:
                    break
                alpha *= 0.5
            point, u, slack = trial, trial.u, trial.slack
            step = float(max(np.max(np.abs(alpha * du)), abs(alpha * ds)))
        status = CONVERGED
        if step > t.gn_step_tol:
            status = BY_BUDGET
            if point.violation > 0:
                point = self._point(u, slack + point.violation, p)
        z, cost = point.z, point.cost
        violation = max(point.violation, float(np.max(lay.lower - z)),
                        float(np.max(z - lay.upper)))
        if violation > t.feasibility_tol or not np.isfinite(cost) or not np.isfinite(z).all():
            return Result(None, np.inf, f"gauss-newton: infeasible by {violation:.3g}", used)
        self._terminal_multiplier[interval] = lam
        return Result(z, cost, status, used)

    def _feasible_moves(self, nu_target: np.ndarray, nu_prev: np.ndarray,
                        mask: np.ndarray) -> np.ndarray:
        """Moves u (flat, N*5) that follow the velocities nu_target(0..N-1) as closely as the
        dnu box allows, held where the variant holds them (m_s = 0), and keep nu in its box: a
        start that meets every bound of eq. 19 (nu(-1) is inside the box). The target is
        clipped into the nu box first; following it then never leaves the box."""
        dof = model.DOF
        dnu_max, nu_max = self._dnu_max[:dof], self._nu_max[:dof]
        stages = np.flatnonzero(mask)
        target = nu_target[stages].clip(-nu_max, nu_max)
        start = nu_prev.clip(-nu_max, nu_max)
        u = np.zeros((self.n, dof))
        moves = np.diff(target, axis=0, prepend=start[None, :])
        if (np.abs(moves) <= dnu_max).all():        # the plan itself (the usual case)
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
        cost, terminal, z = self._point_fn(u, slack, p)
        return _ShootingPoint(u, slack, z.copy(), float(cost[0]),
                              max(0.0, float(terminal[0]) - self.sigma1))

