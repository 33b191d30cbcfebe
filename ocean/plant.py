"""The true plants of every UUV and the simulation clock (pure core of the ocean process).

Each follower's plant is the model of :mod:`uuvsim.model` with its own perturbed parameters
(paper Simulation 2: 15 %), integrated by RK4 with sub-steps over each control period under the
thrust its controller commanded (zero-order hold), the scenario's disturbance (eq. 42) and its
ocean current (:mod:`ocean.current`, acting through the velocity relative to the water; sampled
at every RK4 stage). The controllers know nothing of the current: to them it is part of the total
disturbance their observer estimates.
Randomness is seeded per vehicle from the scenario seed, so a run is a pure function of
(scenario, seed) whatever the order vehicles are stepped in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ocean.current import CurrentField
from uuvsim import model, seeds
from uuvsim.scenario import Scenario

#: Eq. 42's disturbance is cubic in the surge speed: a test signal for the speeds the controller
#: keeps (|nu| <= nu_max, eq. 19). Evaluated far beyond them it outgrows every damping term and
#: the plant diverges (smoke's UUV held at tau_max surge: u 2.3 m/s at step 10, an overflow by
#: step 15, and the ocean died: issue 21). So the ocean evaluates it at the body velocity
#: saturated at this multiple of nu_max; no honest run comes near it (golden summaries equal).
DISTURBANCE_NU_LIMIT = 2.0


def current_field(scenario: Scenario) -> CurrentField | None:
    """The scenario's ocean current (None: still water), seeded per component from the run's
    seed: everyone who builds it (the ocean, the recording) gets the same field."""
    if not scenario.ocean.currents:
        return None
    return CurrentField(scenario.ocean.currents, scenario.dt_s, scenario.steps,
                        lambda n: seeds.rng(scenario.seed, seeds.CURRENT, n))


def initial_state(scenario: Scenario, ident: int) -> np.ndarray:
    """[eta; nu] at t = 0: the follower's initial_eta, or drawn in the start box on the surface
    (z = 0) at rest (paper section 4)."""
    f = scenario.follower(ident)
    state = np.zeros(2 * model.DOF)
    if f.initial_eta is not None:
        state[:model.DOF] = f.initial_eta
    else:
        rng = seeds.rng(scenario.seed, seeds.INITIAL_STATE, ident)
        fleet = scenario.fleet
        state[model.X] = rng.uniform(*fleet.initial_x)
        state[model.Y] = rng.uniform(*fleet.initial_y)
        state[model.PSI] = fleet.initial_psi
    return state


@dataclass
class Plant:
    """One UUV's true plant."""

    ident: int
    params: model.VehicleParams
    state: np.ndarray
    tau: np.ndarray          # thrust applied over the last step (N, N m)
    tau_equivalent: np.ndarray  # the total disturbance as the nominal model sees it (N, N m)
    #: Whether the last step's command asked for more than the thrusters give (it was
    #: saturated at tau_max).
    clamped: bool = False
    #: The RK4 step in still water as one CasADi function (None: a current flows, and the
    #: step runs on floats through model.rk4_step).
    still_water_step: model.Rk4Function | None = None


class FleetPlant:
    """Every follower's plant; :meth:`step` advances all of them by one control period."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.dt = scenario.dt_s
        #: The thrusters' limit (N, N m): what the controller is told it may command
        #: (ControllerConfig.tau_max), and all any command gets.
        self.tau_max = np.asarray(scenario.controller.tau_max, dtype=float)
        cfg = scenario.plant
        #: The body velocity eq. 42 is evaluated at is saturated at this (floats: the RK4
        #: stages use it on floats); None where the scenario has no disturbance.
        self.nu_limit: list[float] | None = None
        if cfg.disturbance == "eq42":
            self.nu_limit = (DISTURBANCE_NU_LIMIT * np.asarray(scenario.controller.nu_max,
                                                               dtype=float)).tolist()
        self.current = current_field(scenario)
        self.plants: dict[int, Plant] = {}
        for i in scenario.follower_ids:
            params = model.perturbed(model.NOMINAL, cfg.perturbation,
                                     seeds.rng(scenario.seed, seeds.PERTURBATION, i))
            still = None if self.current is not None else model.Rk4Function(
                params, self.dt, cfg.substeps, self.nu_limit)
            self.plants[i] = Plant(i, params, initial_state(scenario, i),
                                   np.zeros(model.DOF), np.zeros(model.DOF),
                                   still_water_step=still)

    def measurement(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(eta, nu) of vehicle i as its sensors report them (exact: no sensor noise)."""
        s = self.plants[i].state
        return s[:model.DOF].copy(), s[model.DOF:].copy()

    def current_at(self, i: int, t: float) -> tuple[float, float, float]:
        """The NED current (m/s) at vehicle i's true position at time t (s)."""
        if self.current is None:
            return (0.0, 0.0, 0.0)
        return self.current.velocity(self.plants[i].state[model.POSITION], t)

    def disturbance(self, p: Plant, t0: float):
        """The external body force on plant ``p`` over a step from t0 (s), as rk4_step calls
        it: ``force(t, x)`` (N, N m; five floats) at time t0 + t of the state x (floats or an
        array). Eq. 42 is evaluated at the body velocity saturated at DISTURBANCE_NU_LIMIT times
        nu_max."""
        if self.nu_limit is not None:
            return model.eq42_force(p.params, self.nu_limit, t0)
        return lambda _t, _x: [0.0] * model.DOF

    def step(self, k: int, commands: dict[int, np.ndarray | None]) -> None:
        """Integrates every plant over [kT, (k+1)T] under its command (None: silent)."""
        for i in sorted(self.plants):
            self.step_one(k, i, commands.get(i))

    def step_one(self, k: int, i: int, command: np.ndarray | None) -> None:
        """Integrates plant i over [kT, (k+1)T] under ``command`` (None: silent). The plants
        share nothing, so the ocean process steps each as its command arrives, in any order,
        and gets what :meth:`step` gets."""
        cfg = self.scenario.plant
        t0 = k * self.dt
        p = self.plants[i]
        tau = command
        if tau is None:
            tau = p.tau if cfg.silent_thrust == "hold" else np.zeros(model.DOF)
        # Thrusters saturate: a command beyond tau_max (a bug, or a vehicle taken over) gets
        # tau_max. The controller saturates its own commands, so an honest run is unchanged.
        asked = np.asarray(tau, dtype=float)
        tau = asked.clip(-self.tau_max, self.tau_max)
        p.clamped = bool((tau != asked).any())
        nu = p.state[model.DOF:].tolist()      # the model's formulas on floats
        force = self.disturbance(p, t0)
        force0 = force(0.0, p.state)
        current = None if self.current is None else self.current.in_plant(t0)
        if current is None:
            true_acc = np.array(model.kinetics(nu, tau.tolist(), p.params, force0))
        else:
            true_acc = np.array(model.derivative(p.state.tolist(), tau.tolist(), p.params,
                                                 force0, current)[model.DOF:])
        nominal_h = np.array(model.coriolis_damping(nu, model.NOMINAL))
        p.tau_equivalent = np.asarray(model.NOMINAL.mass) * true_acc + nominal_h - tau
        if p.still_water_step is not None:
            p.state = p.still_water_step(p.state, tau, t0)
        else:
            p.state = model.rk4_step(p.state, tau, p.params, self.dt, cfg.substeps,
                                     force, current)
        p.tau = tau
