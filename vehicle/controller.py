"""The DRMPC controller of one follower UUV_i (paper section 3, Fig. 2), as a pure step function.

Per control step k, given the measured eta, nu and the packets the channel delivered:

1. the FESO (eq. 13) takes the new measurement and the thrust applied over the last step;
2. at a trigger step (t_k^i), the outer NMPC (eqs. 18-19) is solved for H = 1, then H_max,
   H_max - 1, ... until rule (20) accepts one (so only as many solves as needed for the max);
   the optimal eta and nu predictions are broadcast (eqs. 6-7) and the next trigger is at
   k + H*; the periodic baseline triggers at every step with H = 1;
3. every step, the inner RMPC (eqs. 21-22) tracks the outer loop's velocity plan, with the
   auxiliary law (eqs. 23-25) and the FESO compensation, saturated to tau_max.

A failed outer solve falls back to the shifted previous plan (the candidate sequence of eq. 30,
padded by holding its last velocity); a failed inner solve to the shifted previous thrust plan.
Both are counted and reported. Before the first packet that carries the leader's reference
arrives, the vehicle holds still and broadcasts nothing.

No zenoh and no rerun here: the in-process runner and the vehicle process both call
:meth:`DrmpcController.step`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from uuvsim import model
from uuvsim.codec import Packet
from uuvsim.path import ReferencePath
from uuvsim.scenario import LEADER_ID, Scenario
from vehicle import inner, outer
from vehicle.feso import Feso
from vehicle.neighbours import NeighbourTable, operating_area, shifted


@dataclass(frozen=True)
class TriggerProblem:
    """The outer problem of one trigger and the plan its start came from (diagnostics:
    supervisor.studies.margin re-solves it)."""

    #: eta(t_k) (NED m, rad) and nu(t_k - 1), the velocity the first move starts from.
    eta: np.ndarray
    nu_prev: np.ndarray
    #: The leader's reference eta_0(s), s = 0..N, and each neighbour's predicted eta (or None).
    ref: np.ndarray
    neighbours: list
    #: The shifted previous plan nu*(s), the start (None: none yet).
    plan: np.ndarray | None


@dataclass(frozen=True)
class StepOutput:
    """What the controller produced at one step."""

    tau: np.ndarray
    packet: Packet | None
    triggered: bool
    interval: int
    fallback: bool
    nu_ref: np.ndarray
    disturbance: np.ndarray
    solve_ms: tuple[float, float]
    #: At a trigger, the costs rule (20) compared: [V^1, V^{H*}, V^{H_max}] (NaN where a variant
    #: was not solved: the search stops at the first H it accepts); all NaN at other steps.
    costs: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    #: At a trigger, the variants whose Gauss-Newton iterations ran out (vehicle.outer).
    budget_hits: int = 0
    #: At a trigger, the outer solver's iterations over all the variants solved (Gauss-Newton
    #: steps, or ipopt's iterations; vehicle.outer.OuterNmpc.solve_all); 0 at other steps.
    outer_iterations: int = 0
    #: Neighbour packets of this step's inbox that the protocol cannot produce, dropped
    #: (vehicle.neighbours.NeighbourTable.check).
    rejected_packets: int = 0
    #: Whether UUV_i held no fresh prediction of anyone it hears (its lost-link behaviour,
    #: controller.lost_link, is in force; before a first packet only once it is overdue).
    lost_link: bool = False


class DrmpcController:
    """Self-triggered DRMPC of follower ``ident`` in ``scenario``."""

    def __init__(self, scenario: Scenario, ident: int):
        self.scenario = scenario
        self.ident = ident
        c = scenario.controller
        self.config = c
        self.dt = scenario.dt_s
        self.n = c.horizon
        self.h_max = 1 if c.trigger == "periodic" else c.h_max
        self.offset = np.asarray(scenario.follower(ident).offset, dtype=float)
        self.senders = scenario.neighbours(ident)
        self.followers_heard = tuple(j for j in self.senders if j != LEADER_ID)
        self.offsets = {f.id: np.asarray(f.offset, dtype=float)
                        for f in scenario.fleet.followers}
        self.offsets[LEADER_ID] = np.zeros(model.DOF)
        params = model.NOMINAL  # the controller knows only the nominal model (eq. 17)
        self.params = params
        self.outer = outer.OuterNmpc(c, self.dt, self.offset,
                                     [self.offsets[j] for j in self.followers_heard],
                                     h_max=self.h_max)
        self.inner = inner.InnerRmpc(c, params, self.dt, len(self.followers_heard))
        self.feso = Feso(c.feso, params, self.dt)
        # with relaying, the leader's packets also come inside the neighbours' (any follower
        # may hold one), so its slot is kept even when UUV_i does not hear it directly
        heard = (tuple(sorted({LEADER_ID, *self.senders})) if c.relay_leader else self.senders)
        #: The leader's path as a mission plan (controller.lost_link = "path").
        self.path = ReferencePath(scenario.leader)
        self.table = NeighbourTable(heard, scenario.channel.t_max, self.n,
                                    max(c.h_max, scenario.leader.broadcast_every), c.nu_max,
                                    operating_area(scenario))
        a, b, _ = model.linearised_nu(np.zeros(model.DOF), params, self.dt)
        self.kappa = inner.auxiliary_gain(a, b, c)
        self._tau_max = np.asarray(c.tau_max)
        self.started = False
        self.started_at = 0     # the step of the last (re)start (reset)
        self.last_problem: TriggerProblem | None = None
        self.counters = {"broadcasts": 0, "outer_fallbacks": 0, "inner_fallbacks": 0,
                         "outer_solves": 0, "outer_budget_hits": 0}

    # --- life cycle --------------------------------------------------------------------------

    def rejoin(self) -> None:
        """Its next step starts it again (reset) from the true state, with no neighbour
        information: for a vehicle that fell behind the fleet's clock and joins again."""
        self.started = False

    def reset(self, step: int, eta: np.ndarray, nu: np.ndarray) -> None:
        """(Re)starts at ``step`` from the true state, with no neighbour information."""
        self.feso.reset(eta, nu)
        self.table.forget()
        self.outer.forget()
        self.nu_bar = np.array(nu, dtype=float)
        self.tau_prev = np.zeros(model.DOF)
        self.plan_nu: np.ndarray | None = None   # nu*(s | t_k), s = 0..N-1
        self.plan_step = step                    # t_k, the last trigger step
        # controller.phase: the first trigger at once, or i mod H_max steps later
        self.next_trigger = step + (self.ident % self.h_max
                                    if self.config.phase == "staggered" else 0)
        self.started_at = step
        self.interval = 1
        self.tau_plan: np.ndarray | None = None
        self.started = True

    # --- references --------------------------------------------------------------------------

    def _align_yaw(self, seq: np.ndarray, psi: float) -> np.ndarray:
        """Shifts a predicted yaw sequence by 2 pi k to lie nearest the vehicle's own yaw."""
        out = seq.copy()
        out[:, model.PSI] += 2 * math.pi * round((psi - seq[0, model.PSI]) / (2 * math.pi))
        return out

    def lost_link(self, step: int) -> bool:
        """Whether UUV_i holds no fresh prediction of anyone now: all it has are stale, or it
        has heard nothing for longer than a first packet can take (the longest interval plus
        T_max since it started)."""
        if not self.table.newest:
            return step - self.started_at > self.table.max_interval + self.table.t_max
        return not any(self.table.fresh(j, step) is not None for j in self.table.newest)

    def leader_reference(self, step: int, psi: float) -> np.ndarray | None:
        """eta_0(s), s = 0..N: from the leader's packet when UUV_i hears it (or, with
        ``relay_leader``, holds one relayed by a neighbour), else the mean of the neighbours'
        predictions minus their offsets (docs/architecture.md section 3). Stale packets still
        serve here while another is fresh (better an old reference than none); once none is
        (a lost link), ``controller.lost_link`` decides: the stale ones extrapolated, or their
        last poses held, or the scenario's leader path (also once the first packet is overdue).
        None before any packet otherwise."""
        mode = self.config.lost_link
        if mode == "path" and self.lost_link(step):
            return self._align_yaw(self.path.prediction(step, self.n, self.dt)[0], psi)
        hold = mode == "hold" and self.lost_link(step)
        sources = [LEADER_ID] if LEADER_ID in self.table.newest else sorted(self.table.newest)
        refs = []
        for j in sources:
            eta, _ = shifted(self.table.newest[j], step, self.n, self.dt, hold=hold)
            refs.append(self._align_yaw(eta - self.offsets[j], psi))
        return np.mean(refs, axis=0) if refs else None

    def neighbour_predictions(self, step: int, psi: float):
        """Per follower neighbour slot: (eta_j(0..N), nu_j(0..N)) if fresh, else None."""
        out = []
        for j in self.followers_heard:
            p = self.table.fresh(j, step)
            if p is None:
                out.append(None)
                continue
            eta, nu = shifted(p, step, self.n, self.dt)
            out.append((self._align_yaw(eta, psi), nu))
        return out

    # --- the step ----------------------------------------------------------------------------

    def step(self, k: int, eta: np.ndarray, nu: np.ndarray, packets) -> StepOutput:
        """One control period: returns the thrust to hold over [kT, (k+1)T) and the broadcast."""
        if not self.started:
            self.reset(k, eta, nu)
        else:
            self.feso.update(eta, self.tau_prev)
        rejected_before = self.table.rejected
        self.table.receive(packets, k)
        if self.config.relay_leader:
            self.table.receive([p.leader for p in packets if p.sender in self.senders
                                and p.leader is not None and p.leader.sender == LEADER_ID], k)
        packet, triggered, fallback, budget_hits, iterations = None, False, False, 0, 0
        costs = np.full(3, np.nan)
        outer_ms = 0.0
        if k >= self.next_trigger:
            t0 = time.perf_counter()
            ref = self.leader_reference(k, eta[model.PSI])
            if ref is not None:
                triggered = True
                packet, fallback, costs, budget_hits = self._trigger(k, eta, nu, ref)
                iterations = self.outer.last_trigger_iterations
            outer_ms = 1e3 * (time.perf_counter() - t0)
        t0 = time.perf_counter()
        disturbance = self._disturbance()
        tau, inner_failed, nu_ref = self._inner(k, eta, nu, disturbance)
        inner_ms = 1e3 * (time.perf_counter() - t0)
        self.tau_prev = tau
        return StepOutput(tau=tau, packet=packet, triggered=triggered, interval=self.interval,
                          fallback=fallback or inner_failed, nu_ref=nu_ref,
                          disturbance=disturbance, solve_ms=(outer_ms, inner_ms), costs=costs,
                          budget_hits=budget_hits, outer_iterations=iterations,
                          rejected_packets=self.table.rejected - rejected_before,
                          lost_link=self.lost_link(k))

    def _disturbance(self) -> np.ndarray:
        """The FESO's estimate as a body force (N, N m; zero without the observer)."""
        if not self.config.feso.enabled:
            return np.zeros(model.DOF)
        return self.feso.body_disturbance()

    def _trigger(self, k: int, eta, nu, ref) -> tuple[Packet, bool, np.ndarray, int]:
        """Solves the outer problem and picks H*: the packet, whether it fell back, the costs
        rule (20) compared (StepOutput.costs) and the variants that spent their iterations."""
        c = self.config
        nbs = self.neighbour_predictions(k, eta[model.PSI])
        nb_eta = [None if nb is None else nb[0] for nb in nbs]
        plan = self._shifted_plan(k)
        # nu(-1) of eq. 18: the velocity reference in force now (the previous plan's), so that
        # dnu is the change of the commanded velocity (paper: "the velocity changes smoothly").
        # The measured velocity would chain the outer loop to the inner loop's tracking lag:
        # with a lag of dnu_max the reference could never rise. At the first trigger it is the
        # measurement, clipped into the box of eq. 19.
        if self.plan_nu is None:
            nu_prev = np.asarray(nu).clip(-np.asarray(c.nu_max), np.asarray(c.nu_max))
        else:
            nu_prev = self.plan_nu[min(k - 1 - self.plan_step, self.n - 1)]
        x0 = self.outer.initial_guess(eta, nu_prev, plan)

        def accepted(costs: dict[int, float]) -> bool:
            # Searching H_max, H_max - 1, ... the first variant rule (20) accepts is H*.
            return outer.choose_interval(costs, c.trigger_tolerance_abs,
                                         c.trigger_tolerance_rel) > 1

        #: The problem of this trigger and the plan its start came from, for diagnostics
        #: (supervisor.studies.margin re-solves it).
        self.last_problem = TriggerProblem(eta.copy(), nu_prev.copy(), ref, nb_eta, plan)
        solutions = self.outer.solve_all(eta, nu_prev, ref, nb_eta, x0, accept=accepted,
                                         nu_now=nu if c.first_move == "applied" else None)
        self.counters["outer_solves"] += len(solutions)
        budget_hits = sum(self.outer.last_status.get(h) == outer.BY_BUDGET for h in solutions)
        self.counters["outer_budget_hits"] += budget_hits
        chosen = outer.choose_interval({h: s.cost for h, s in solutions.items()},
                                       c.trigger_tolerance_abs, c.trigger_tolerance_rel)
        best = solutions[chosen]
        costs = np.array([solutions[1].cost, best.cost,
                          solutions[self.h_max].cost if self.h_max in solutions else np.nan])
        fallback = not best.ok
        if fallback:
            self.counters["outer_fallbacks"] += 1
            nu_plan = plan if plan is not None else np.tile(nu, (self.n, 1))
            eta_plan = _roll_out(eta, nu_plan, self.dt)
        else:
            nu_plan, eta_plan = best.nu, best.eta
        self.plan_nu = nu_plan
        self.plan_step = k
        self.interval = chosen
        self.next_trigger = k + chosen
        self.counters["broadcasts"] += 1
        relayed = self.table.newest.get(LEADER_ID) if c.relay_leader else None
        return Packet(sender=self.ident, sent_step=k, interval=chosen, eta=eta_plan,
                      nu=nu_plan, leader=relayed), fallback, costs, budget_hits

    def _shifted_plan(self, k: int) -> np.ndarray | None:
        """The previous plan shifted to step k, its last velocity held (eq. 30's candidate)."""
        if self.plan_nu is None:
            return None
        age = k - self.plan_step
        idx = np.minimum(np.arange(self.n) + age, self.n - 1)
        return self.plan_nu[idx]

    def _inner(self, k: int, eta: np.ndarray, nu: np.ndarray,
               disturbance: np.ndarray) -> tuple[np.ndarray, bool, np.ndarray]:
        c = self.config
        if self.plan_nu is None:
            nu_ref = np.zeros((self.n + 1, model.DOF))   # no reference yet: hold still
        else:
            age = k - self.plan_step
            idx = np.minimum(np.arange(self.n + 1) + age, self.n - 1)
            nu_ref = self.plan_nu[idx]
        neighbour_nu = [None if nb is None else in_own_frame(nb[0], nb[1], eta)
                        for nb in self.neighbour_predictions(k, eta[model.PSI])]
        if np.max(np.abs(self.nu_bar - nu)) > c.tuning.tube_reset:
            self.nu_bar = np.array(nu, dtype=float)
        if c.feso.enabled:
            share = c.tuning.compensation_share
            comp = -disturbance.clip(-share * self._tau_max, share * self._tau_max)
        else:
            comp = np.zeros(model.DOF)
        tau_bar, ok = self.inner.solve(self.nu_bar, nu_ref, neighbour_nu, comp)
        if not ok:
            self.counters["inner_fallbacks"] += 1
            if self.tau_plan is not None:
                tau_bar = np.vstack([self.tau_plan[1:], self.tau_plan[-1:]])
            else:
                tau_bar = np.zeros((self.n, model.DOF))
        self.tau_plan = tau_bar
        tau = tau_bar[0] + comp
        if c.auxiliary_law:
            tau = tau + self.kappa @ (self.nu_bar - nu)
        tau = tau.clip(-self._tau_max, self._tau_max)
        self.nu_bar = np.array(model.euler_nu(self.nu_bar.tolist(), tau_bar[0].tolist(),
                                              self.params, self.dt))
        return tau, not ok, nu_ref[0]


def in_own_frame(eta_j: np.ndarray, nu_j: np.ndarray, eta_i: np.ndarray) -> np.ndarray:
    """A neighbour's predicted body velocities nu_j(s) expressed in UUV_i's body frame.

    The coupling term ||nu_i - nu_j||_Q2' of eq. 21 compares two vehicles' velocities; in their
    own body frames that is meaningless as soon as their headings differ (a vehicle turned
    around would be pulled to reverse at its neighbour's forward speed). We compare
    J(eta_i)^-1 J(eta_j(s)) nu_j(s), with UUV_i's current pose.
    """
    rates = model.kinematics(eta_j.T, nu_j.T, np)   # J(eta_j(s)) nu_j(s), all s at once
    return np.array(model.body_velocity(eta_i, rates, np)).T


def _roll_out(eta0: np.ndarray, nu_plan: np.ndarray, dt: float) -> np.ndarray:
    """eta(0..N) of a velocity plan through f1 (eq. 17)."""
    out = [np.asarray(eta0, dtype=float)]
    for nu_s in nu_plan:
        out.append(np.array(model.euler_eta(out[-1], nu_s, dt)))
    return np.vstack(out)
