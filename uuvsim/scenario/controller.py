"""``[controller]``: the DRMPC of paper section 3 (and the observer, the solvers' tunables)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from uuvsim.scenario.base import (
    ScenarioError,
    Solver,
    Vec5,
    positive_int,
)


@dataclass(frozen=True)
class FesoConfig:
    """Finite-time extended state observer (paper eq. 13, section 4 gains)."""

    enabled: bool = True
    a1: float = 0.85
    b1: float = 0.4
    b2: float = 0.2
    b3: float = 0.001
    #: Euler sub-steps per control period used to integrate the observer.
    substeps: int = 10

    def check(self, where: str) -> None:
        if not 2.0 / 3.0 < self.a1 < 1.0:
            raise ScenarioError(f"{where}.a1: must be in (0.67, 1) (paper eq. 13), got {self.a1}")
        for name in ("b1", "b2", "b3"):
            if getattr(self, name) <= 0:
                raise ScenarioError(f"{where}.{name}: must be positive, got {getattr(self, name)}")
        if self.b3 >= 2 * self.b1 * self.b2:
            raise ScenarioError(f"{where}.b3: must be < 2 b1 b2 (Routh-Hurwitz, after eq. 15)")
        positive_int(self.substeps, f"{where}.substeps")


@dataclass(frozen=True)
class TuningConfig:
    """The solvers' numerical settings (``[controller.tuning]``; vehicle.outer, vehicle.inner,
    vehicle.controller): not the paper's parameters, and rarely worth changing, but each one a
    key a sweep can vary. Iteration limits only: no setting is a time."""

    #: The outer prediction's pitch bound (rad), kept away from J(eta)'s singularity at pi/2;
    #: soft, a squared hinge of weight ``theta_penalty`` (a vehicle restarted after it drifted
    #: with no thrust may be pitched beyond it, and a hard bound would leave it no plan).
    theta_limit: float = 1.0
    theta_penalty: float = 1e3
    #: Gauss-Newton: converged when the step (infinity norm over every variable) is below this
    #: (its iteration limits: ``outer_iterations`` and ``outer_budget``).
    gn_step_tol: float = 1e-5
    #: The smallest step length of its backtracking line search.
    gn_min_step: float = 1.0 / 64
    #: The condensed Hessian's regularisation, and the curvature given to the slack (it has
    #: none; daqp needs a positive definite Hessian).
    gn_regularisation: float = 1e-9
    gn_slack_curvature: float = 1e-6
    #: A QP step without the nu box is taken if it leaves nu inside the box to this accuracy
    #: (daqp's primal tolerance), else the QP is solved with the box.
    nu_box_slack: float = 1e-9
    #: A converged plan meets the dynamics and the bounds of eq. 19 to this accuracy.
    feasibility_tol: float = 1e-6
    #: ipopt (``controller.solver = "ipopt"``): its tolerances and its iteration limit.
    ipopt_tol: float = 1e-7
    ipopt_acceptable_tol: float = 1e-5
    ipopt_acceptable_iter: int = 3
    ipopt_max_iter: int = 300
    #: The share of tau_max the disturbance compensation may take, so that the inner QP keeps
    #: some authority.
    compensation_share: float = 0.8
    #: The inner loop's nominal velocity is reset to the measured one when they drift further
    #: apart (m/s, rad/s, infinity norm).
    tube_reset: float = 0.5

    def check(self, where: str) -> None:
        if not 0.0 < self.theta_limit < math.pi / 2:
            raise ScenarioError(f"{where}.theta_limit: must be in (0, pi/2) rad, got "
                                f"{self.theta_limit}")
        for name in ("theta_penalty", "gn_step_tol", "gn_regularisation", "gn_slack_curvature",
                     "feasibility_tol", "ipopt_tol", "ipopt_acceptable_tol", "tube_reset"):
            if getattr(self, name) <= 0:
                raise ScenarioError(f"{where}.{name}: must be positive, got "
                                    f"{getattr(self, name)}")
        if not 0.0 < self.gn_min_step <= 1.0:
            raise ScenarioError(f"{where}.gn_min_step: must be in (0, 1], got {self.gn_min_step}")
        if self.nu_box_slack < 0:
            raise ScenarioError(f"{where}.nu_box_slack: must be >= 0, got {self.nu_box_slack}")
        if not 0.0 <= self.compensation_share <= 1.0:
            raise ScenarioError(f"{where}.compensation_share: must be in [0, 1], got "
                                f"{self.compensation_share}")
        positive_int(self.ipopt_acceptable_iter, f"{where}.ipopt_acceptable_iter")
        positive_int(self.ipopt_max_iter, f"{where}.ipopt_max_iter")


@dataclass(frozen=True)
class ControllerConfig:
    """The DRMPC of paper section 3 with the section 4 parameters."""

    #: N, prediction horizon in control periods.
    horizon: int
    #: H_max, the longest communication interval in control periods (Assumption 1).
    h_max: int
    #: hbar >= 1 of eq. 18: the weight 1/hbar of the stage costs inside the interval.
    hbar: float
    #: "self": rule (20) picks H; "periodic": H = 1 at every step (Table 1's first row).
    trigger: Literal["self", "periodic"]
    #: "held": the velocity reference is held over the interval; "open-loop": the first H moves.
    interval: Literal["held", "open-loop"]
    q1: Vec5
    q1_neighbour: Vec5
    r1: Vec5
    #: Terminal weight P1 of E_{i,1} (eq. 18) and level sigma_1 of the terminal set (eq. 19).
    p1: Vec5
    sigma1: float
    #: Weight of the slack that keeps the terminal set constraint soft (see vehicle.outer).
    terminal_slack_weight: float
    q2: Vec5
    q2_neighbour: Vec5
    r2: Vec5
    p2: Vec5
    nu_max: Vec5
    dnu_max: Vec5
    tau_max: Vec5
    #: Rule (20) as V^H <= V^1 + abs + rel * V^1: the margin under which costs count as equal.
    trigger_tolerance_abs: float
    trigger_tolerance_rel: float
    auxiliary_law: bool = True
    #: R of the auxiliary law's Riccati equation (eq. 23): "normalised", R2 on tau / tau_max
    #: (R = R2 / tau_max^2, as the inner QP weighs thrust), or "newtons", R2 on the force itself
    #: (the paper's R2 read literally). docs/choices.md has both measured.
    auxiliary_weight: Literal["normalised", "newtons"] = "normalised"
    #: eta(1 | t_k) of the outer prediction: from the free nu(0 | t_k) ("free", the paper's
    #: eq. 17 as written) or from the velocity the vehicle has at t_k ("applied": the inner loop
    #: acts on nu(k + 1) at the earliest, so nu(0 | t_k) is never applied). docs/choices.md.
    first_move: Literal["free", "applied"] = "free"
    #: A follower forwards the newest leader packet it holds (with the leader's own stamp)
    #: inside its own broadcast, so that followers that do not hear the leader take eta_0 from
    #: it rather than from a neighbour's prediction minus its offset (no extra message).
    relay_leader: bool = False
    #: Outer NMPC solver: Gauss-Newton SQP with bounded work (the default), or ipopt (the
    #: exact reference, never called by the default). See vehicle.outer.
    solver: Solver = "gauss-newton"
    #: Gauss-Newton iterations one variant H may take, and all the variants of one trigger
    #: together (each takes at least one). Where they are spent the last iterate is used
    #: (vehicle.outer, counted as outer_budget_hits): the work of a trigger is bounded.
    outer_iterations: int = 4
    outer_budget: int = 8
    #: What the variants left when the budget is spent get: "one-iteration" each, from their
    #: feasible start (a trigger then takes at most outer_budget + H_max - 2 iterations), or
    #: "stop": they are not solved, and rule (20) chooses among the variants solved (at most
    #: outer_budget iterations). docs/choices.md, "Past the budget", and docs/results.md,
    #: "Speed", have both measured (a fixed budget breaks H_max = 10's self-triggering).
    outer_past_budget: Literal["one-iteration", "stop"] = "one-iteration"
    #: What a follower steers by once it holds no fresh prediction of the leader or of any
    #: neighbour (issue 24; vehicle.controller.leader_reference): "extrapolate" rolls the last
    #: one on in a straight line for as long as it hears nothing; "hold" holds its last
    #: predicted pose beyond its horizon; "path" takes the scenario's leader path
    #: ([[leader.segments]]) as a mission plan every vehicle carries. docs/choices.md.
    lost_link: Literal["extrapolate", "hold", "path"] = "path"
    #: When a follower first triggers after it (re)starts (issue 24): "aligned", at once (the
    #: paper); "staggered", follower i i mod H_max steps later, so that the fleet's periodic
    #: phases do not coincide on a shared medium by construction. Rule (20) decides after.
    phase: Literal["aligned", "staggered"] = "aligned"
    feso: FesoConfig = field(default_factory=FesoConfig)
    tuning: TuningConfig = field(default_factory=TuningConfig)

    def check(self, where: str) -> None:
        positive_int(self.horizon, f"{where}.horizon")
        positive_int(self.h_max, f"{where}.h_max")
        positive_int(self.outer_iterations, f"{where}.outer_iterations")
        positive_int(self.outer_budget, f"{where}.outer_budget")
        if self.h_max > self.horizon:
            raise ScenarioError(f"{where}.h_max: must not exceed horizon ({self.horizon})")
        if self.hbar < 1.0:
            raise ScenarioError(f"{where}.hbar: must be >= 1 (paper eq. 18), got {self.hbar}")
        for name in ("q1", "q1_neighbour", "r1", "p1", "q2", "q2_neighbour", "r2", "p2"):
            if any(x < 0 for x in getattr(self, name)):
                raise ScenarioError(f"{where}.{name}: weights must be >= 0")
        for name in ("nu_max", "dnu_max", "tau_max"):
            if any(x <= 0 for x in getattr(self, name)):
                raise ScenarioError(f"{where}.{name}: bounds must be positive")
        if self.nu_max[3] >= math.pi / 2:
            raise ScenarioError(f"{where}.nu_max: pitch rate bound must be < pi/2")
        for name in ("sigma1", "terminal_slack_weight", "trigger_tolerance_abs",
                     "trigger_tolerance_rel"):
            if getattr(self, name) < 0:
                raise ScenarioError(f"{where}.{name}: must be >= 0")
        self.feso.check(f"{where}.feso")
        self.tuning.check(f"{where}.tuning")
