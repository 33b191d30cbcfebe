"""Scenarios: TOML files loaded into frozen, typed dataclasses by a strict loader.

Every parameter of a run lives in its scenario file, once. An unknown key, a value of the wrong
type or a bad value raises :class:`ScenarioError`, whose message names the file, the key and the
problem. ``load("sim2")`` finds a scenario shipped with the package; ``load("my/run.toml")`` a
file of the user's; ``load(..., settings={"controller.hbar": 2.0})`` lays the command line's
``--set KEY=VALUE`` over it. A run writes the scenario it ran, resolved, as ``scenario.json``
(:func:`write_json`), which ``load`` reads back as it reads a TOML file.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import tomllib
import types
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal

from uuvsim import compact, files

Vec5 = tuple[float, float, float, float, float]
Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
#: Node id of the virtual leader UUV_0 (paper section 4).
LEADER_ID = 0
#: Largest gap (m) allowed where two segments of the leader's path join.
JOINT_TOLERANCE_M = 1e-6


#: The outer NMPC solvers (``controller.solver``, ``--solver``).
Solver = Literal["gauss-newton", "ipopt"]
SOLVERS: tuple[str, ...] = typing.get_args(Solver)


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file and the key."""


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
        _positive_int(self.substeps, f"{where}.substeps")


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
        _positive_int(self.ipopt_acceptable_iter, f"{where}.ipopt_acceptable_iter")
        _positive_int(self.ipopt_max_iter, f"{where}.ipopt_max_iter")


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
        _positive_int(self.horizon, f"{where}.horizon")
        _positive_int(self.h_max, f"{where}.h_max")
        _positive_int(self.outer_iterations, f"{where}.outer_iterations")
        _positive_int(self.outer_budget, f"{where}.outer_budget")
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


@dataclass(frozen=True)
class PlantConfig:
    """The true plants the ocean integrates."""

    #: Fraction f: every model coefficient is scaled by U[1-f, 1+f] (paper Simulation 2: 0.15).
    perturbation: float = 0.0
    disturbance: Literal["none", "eq42"] = "none"
    #: RK4 sub-steps per control period.
    substeps: int = 4
    #: Thrust applied to a vehicle that sent no command for a step: zero it or hold the last.
    silent_thrust: Literal["zero", "hold"] = "zero"

    def check(self, where: str) -> None:
        if not 0.0 <= self.perturbation < 1.0:
            raise ScenarioError(f"{where}.perturbation: must be in [0, 1)")
        _positive_int(self.substeps, f"{where}.substeps")


@dataclass(frozen=True)
class AcousticConfig:
    """The physical link model (``[channel.acoustic]``, channel.physical; docs/architecture.md
    section 3). Defaults: a 25 kHz, 5 kHz-band modem at 4800 bit/s (DESERT's sample set-up) in
    temperate coastal water."""

    #: Water temperature (C) and salinity (ppt) for Mackenzie's sound speed (depth: the mean of
    #: the two ends of a link).
    temperature_c: float = 10.0
    salinity_ppt: float = 35.0
    #: Carrier frequency (kHz), band (Hz), bit rate (bit/s), preamble before the bits (s).
    frequency_khz: float = 25.0
    bandwidth_hz: float = 5000.0
    bit_rate: float = 4800.0
    preamble_s: float = 0.02
    #: Source level (dB re 1 uPa at 1 m) and spreading factor k (1.5: "practical").
    source_level_db: float = 170.0
    spreading: float = 1.5
    #: Wenz noise: shipping activity in [0, 1], wind speed (m/s).
    shipping: float = 0.5
    wind_m_s: float = 5.0
    #: Subtracted from the sonar-equation SNR for what AWGN leaves out (multipath, Doppler,
    #: synchronisation); DESERT uses 10 dB.
    implementation_loss_db: float = 10.0
    modulation: Literal["bpsk", "fsk"] = "bpsk"
    #: Log-normal fading: the received level varies by N(0, sigma^2) dB per packet and link
    #: (0: none).
    fading_sigma_db: float = 0.0
    #: Nothing is heard (nor interferes) beyond this range (m).
    range_limit_m: float = 1000.0
    #: Gilbert-Elliott burst loss per link (per packet: GOOD -> BAD with p, BAD -> GOOD with r;
    #: loss in each state). The defaults never leave GOOD.
    burst_p: float = 0.0
    burst_r: float = 1.0
    burst_loss_good: float = 0.0
    burst_loss_bad: float = 1.0
    #: Two receptions overlapping at a receiver: both lost ("destroy"), or the stronger kept
    #: when it is at least ``capture_db`` above every other ("capture").
    collisions: Literal["destroy", "capture"] = "destroy"
    capture_db: float = 6.0
    #: Medium access (channel.physical): "aloha" sends at the trigger (plus a uniform jitter in
    #: [0, jitter_s] s, per node); "tdma" gives every node (leader first, then followers by id)
    #: a slot of ``slot_s`` (0: the airtime of the longest compact frame with one correction,
    #: plus ``guard_s``) in a repeating frame, and a packet waits for its node's next slot;
    #: "reservation" (self-organising, as AIS): time in slots of ``slot_s`` (0: the airtime of
    #: a settled plan's frame with its reservation, plus ``guard_s``), every frame reserves
    #: the slots of its sender's next one, every node keeps a map of the reservations it heard;
    #: "csma": a node sends when it hears the medium free at its own position, after a
    #: deferral of slots of ``slot_s`` by ``csma_backoff``.
    mac: Literal["aloha", "tdma", "reservation", "csma"] = "aloha"
    #: CSMA's deferral: "ordered", once the medium went quiet at it, every node waits
    #: ``guard_s`` and its place in the fleet's order after the last sender it decoded, in
    #: slots of ``slot_s`` (0: channel.physical.CSMA_ORDERED_SLOT_S); "random", a random number
    #: of slots (0: channel.physical.CSMA_SLOT_S), binary exponential after a busy sense.
    csma_backoff: Literal["ordered", "random"] = "ordered"
    jitter_s: float = 0.0
    slot_s: float = 0.0
    guard_s: float = 0.01

    def check(self, where: str) -> None:
        if not 2.0 <= self.temperature_c <= 30.0 or not 25.0 <= self.salinity_ppt <= 40.0:
            raise ScenarioError(f"{where}: Mackenzie's equation holds for 2-30 C and 25-40 ppt, "
                                f"got {self.temperature_c} C, {self.salinity_ppt} ppt")
        for name in ("frequency_khz", "bandwidth_hz", "bit_rate", "range_limit_m",
                     "spreading"):
            if getattr(self, name) <= 0:
                raise ScenarioError(f"{where}.{name}: must be positive")
        for name in ("preamble_s", "fading_sigma_db", "jitter_s", "slot_s", "guard_s",
                     "wind_m_s", "implementation_loss_db", "capture_db"):
            if getattr(self, name) < 0:
                raise ScenarioError(f"{where}.{name}: must be >= 0")
        for name in ("shipping", "burst_p", "burst_r", "burst_loss_good", "burst_loss_bad"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ScenarioError(f"{where}.{name}: must be in [0, 1]")
        if self.burst_p + self.burst_r == 0:
            raise ScenarioError(f"{where}: burst_p + burst_r must be positive (the chain "
                                f"would never move)")
        if self.jitter_s and self.mac != "aloha":
            raise ScenarioError(f"{where}.jitter_s: only for mac = \"aloha\"")
        if self.csma_backoff != "ordered" and self.mac != "csma":
            raise ScenarioError(f"{where}.csma_backoff: only for mac = \"csma\"")
        if self.slot_s and self.mac == "aloha":
            raise ScenarioError(f"{where}.slot_s: only for a slotted mac (tdma, reservation, "
                                f"csma)")


@dataclass(frozen=True)
class ChannelConfig:
    """The acoustic channel (docs/architecture.md section 3)."""

    #: T_max: the longest delay in control periods (Assumption 1; paper section 4: 5).
    t_max: int
    #: "uniform": delays drawn uniformly from min_delay..t_max steps per packet and link (the
    #: paper's model); "acoustic": delays, losses and collisions from the physical link model
    #: of ``acoustic`` (a packet later than t_max steps is dropped as late).
    model: Literal["uniform", "acoustic"] = "uniform"
    min_delay: int = 1
    #: Bernoulli loss probability per packet and link (either model: on top of the physics).
    loss: float = 0.0
    #: The physical link model; filled with its defaults when ``model = "acoustic"``.
    acoustic: AcousticConfig | None = None
    #: What a packet is on the medium: "float64", the prediction as computed (the uniform
    #: model's default), or "compact", the quantised modem frame of uuvsim.compact (the
    #: acoustic model's default: its length sets the airtime). Either model takes either.
    packet: Literal["float64", "compact"] | None = None

    def __post_init__(self) -> None:
        if self.model == "acoustic" and self.acoustic is None:
            object.__setattr__(self, "acoustic", AcousticConfig())
        if self.packet is None:
            object.__setattr__(self, "packet",
                               "compact" if self.model == "acoustic" else "float64")

    def check(self, where: str) -> None:
        _positive_int(self.t_max, f"{where}.t_max")
        if self.model == "uniform" and self.acoustic is not None:
            raise ScenarioError(f"{where}.acoustic: only for model = \"acoustic\" (the "
                                f"uniform model would ignore it)")
        if self.model == "acoustic":
            if self.min_delay != 1:
                raise ScenarioError(f"{where}.min_delay: only for model = \"uniform\" (the "
                                    f"acoustic model's delays come from range and airtime)")
            self.acoustic.check(f"{where}.acoustic")
        if self.min_delay == 0:
            raise ScenarioError(f"{where}.min_delay: 0 is not supported: every controller "
                                f"computes step k at the same time, so a packet sent at step k "
                                f"is heard at step k + 1 at the earliest (docs/choices.md)")
        _positive_int(self.min_delay, f"{where}.min_delay")
        if self.min_delay > self.t_max:
            raise ScenarioError(f"{where}.min_delay: must not exceed t_max ({self.t_max})")
        if not 0.0 <= self.loss < 1.0:
            raise ScenarioError(f"{where}.loss: must be in [0, 1)")


# --- ocean currents (ocean.current) ---------------------------------------------------------
# Directions are in degrees clockwise from north, the way the current flows towards (Fossen's
# beta_c): 90 is a current flowing east. Velocities are NED (m/s).

#: Periods (s) of the principal tidal constituents (Schureman 1958 / IHO): lunar and solar
#: semidiurnal, larger lunar elliptic, lunisolar and lunar diurnal.
TIDAL_PERIODS_S = {"M2": 44714.164, "S2": 43200.0, "N2": 45570.054, "K1": 86164.091,
                   "O1": 92949.630}


@dataclass(frozen=True)
class UniformCurrent:
    """A current that is the same everywhere and always: ``velocity`` (NED, m/s)."""

    kind: Literal["uniform"]
    velocity: Vec3

    def check(self, where: str) -> None:
        pass


@dataclass(frozen=True)
class GaussMarkovCurrent:
    """An Ornstein-Uhlenbeck process x' = -mu (x - mean) + sigma w (w white), uniform in space.

    ``coordinates = "polar"``: x = (speed m/s, direction deg); ``"ned"``: x = (north, east) m/s.
    ``sigma`` per component (units / sqrt(s)), ``mu`` the reversion rate (1/s); the stationary
    standard deviation is sigma / sqrt(2 mu). ``initial`` defaults to the mean. A negative
    polar speed is read as zero.
    """

    kind: Literal["gauss-markov"]
    mean: Vec2
    sigma: Vec2
    mu: float
    coordinates: Literal["polar", "ned"] = "polar"
    initial: Vec2 | None = None

    def check(self, where: str) -> None:
        if self.mu <= 0:
            raise ScenarioError(f"{where}.mu: the reversion rate must be positive, got {self.mu}")
        if any(x < 0 for x in self.sigma):
            raise ScenarioError(f"{where}.sigma: must be >= 0")
        if self.coordinates == "polar" and self.mean[0] < 0:
            raise ScenarioError(f"{where}.mean: the mean speed must be >= 0")


@dataclass(frozen=True)
class DepthProfileCurrent:
    """A horizontal current whose speed depends on depth z (m, down), along ``direction_deg``.

    ``power``: surface_speed ((water_depth - z) / water_depth)^exponent (1/7: the seabed boundary
    layer law); ``linear``: from surface_speed at z = 0 to bottom_speed at water_depth; ``table``:
    piecewise linear in ``table = [[depth, speed], ...]`` (depths increasing), held beyond its
    ends. Above the surface the surface speed; below the seabed (power, linear) none.
    """

    kind: Literal["depth-profile"]
    direction_deg: float
    profile: Literal["power", "linear", "table"] = "power"
    surface_speed: float = 0.0
    bottom_speed: float = 0.0
    water_depth: float = 0.0
    exponent: float = 1.0 / 7.0
    table: tuple[Vec2, ...] = ()

    def check(self, where: str) -> None:
        if self.profile == "table":
            if len(self.table) < 2:
                raise ScenarioError(f"{where}.table: needs at least two [depth, speed] rows")
            depths = [d for d, _ in self.table]
            if any(b <= a for a, b in zip(depths, depths[1:], strict=False)):
                raise ScenarioError(f"{where}.table: depths must increase")
            if self.surface_speed or self.bottom_speed or self.water_depth:
                raise ScenarioError(f"{where}: a table profile takes only direction_deg and "
                                    f"table")
            return
        if self.table:
            raise ScenarioError(f"{where}.table: only for profile = \"table\"")
        if self.water_depth <= 0:
            raise ScenarioError(f"{where}.water_depth: must be positive")
        if self.profile == "power" and (self.exponent <= 0 or self.bottom_speed):
            raise ScenarioError(f"{where}: a power profile needs exponent > 0 and no "
                                f"bottom_speed")


@dataclass(frozen=True)
class Harmonic:
    """One tidal constituent: ``amplitude`` (m/s) cos(2 pi t / period + phase). Give either a
    ``constituent`` name (M2, S2, N2, K1, O1) or ``period_s``."""

    amplitude: float
    constituent: str = ""
    period_s: float = 0.0
    phase_deg: float = 0.0

    @property
    def omega(self) -> float:
        """Angular frequency (rad/s)."""
        period = TIDAL_PERIODS_S[self.constituent] if self.constituent else self.period_s
        return 2.0 * math.pi / period

    def check(self, where: str) -> None:
        if bool(self.constituent) == bool(self.period_s):
            raise ScenarioError(f"{where}: give either constituent or period_s")
        if self.constituent and self.constituent not in TIDAL_PERIODS_S:
            raise ScenarioError(f"{where}.constituent: must be one of "
                                f"{list(TIDAL_PERIODS_S)}, got {self.constituent!r}")
        if self.period_s < 0:
            raise ScenarioError(f"{where}.period_s: must be positive")


@dataclass(frozen=True)
class TidalCurrent:
    """A tidal stream along ``direction_deg``: the sum of its harmonics (m/s), everywhere."""

    kind: Literal["tidal"]
    direction_deg: float
    harmonics: tuple[Harmonic, ...]

    def check(self, where: str) -> None:
        if not self.harmonics:
            raise ScenarioError(f"{where}.harmonics: at least one harmonic is needed")
        for n, h in enumerate(self.harmonics):
            h.check(f"{where}.harmonics[{n}]")


@dataclass(frozen=True)
class VortexCurrent:
    """A Lamb-Oseen eddy, v_theta = Gamma / (2 pi r) (1 - exp(-r^2 / r_c^2)), at all depths.

    ``center`` (north, east; m) at t = 0, moving with ``drift`` (m/s); ``circulation`` Gamma
    (m^2/s), positive turning north towards east (clockwise seen from above, a positive yaw);
    ``core_radius`` r_c (m). The peak speed is 0.63817 Gamma / (2 pi r_c) at r = 1.12091 r_c.
    """

    kind: Literal["vortex"]
    center: Vec2
    circulation: float
    core_radius: float
    drift: Vec2 = (0.0, 0.0)

    def check(self, where: str) -> None:
        if self.core_radius <= 0:
            raise ScenarioError(f"{where}.core_radius: must be positive")


@dataclass(frozen=True)
class DoubleGyreCurrent:
    """The time-periodic double gyre of Shadden, Lekien & Marsden (2005), at all depths.

    Stream function psi = A sin(pi f(x, t)) sin(pi y), f = a x^2 + b x, a = epsilon sin(w t),
    b = 1 - 2 epsilon sin(w t), on x in [0, 2], y in [0, 1]; here x = (east - origin east) / L,
    y = (north - origin north) / L with L = ``length`` (m), ``speed`` = pi A the peak speed
    (m/s), w = 2 pi / ``period_s``. Outside the domain there is no current.
    """

    kind: Literal["double-gyre"]
    length: float
    speed: float
    period_s: float
    origin: Vec2 = (0.0, 0.0)
    epsilon: float = 0.25

    def check(self, where: str) -> None:
        for name in ("length", "period_s"):
            if getattr(self, name) <= 0:
                raise ScenarioError(f"{where}.{name}: must be positive")
        if not 0.0 <= self.epsilon < 0.5:
            raise ScenarioError(f"{where}.epsilon: must be in [0, 0.5)")


Current = (UniformCurrent | GaussMarkovCurrent | DepthProfileCurrent | TidalCurrent
           | VortexCurrent | DoubleGyreCurrent)


@dataclass(frozen=True)
class OceanConfig:
    """The ocean around the fleet: a sum of current components (``[[ocean.currents]]``)."""

    currents: tuple[Current, ...] = ()

    def check(self, where: str) -> None:
        for n, c in enumerate(self.currents):
            c.check(f"{where}.currents[{n}]")


@dataclass(frozen=True)
class Segment:
    """One piece of the leader's path, valid until ``until_s`` (s, absolute sim time).

    ``helix``: x = cx + radius sin(omega t + phase), y = cy + radius cos(omega t + phase),
    z = z0 + z_rate t (paper eqs. 41, 43, 45). ``line``: p = start + velocity (t - t_start)
    (eqs. 44, 46), with t_start the end of the previous segment (0 for the first).
    """

    kind: Literal["helix", "line"]
    until_s: float
    center: Vec2 = (0.0, 0.0)
    radius: float = 0.0
    omega: float = 0.0
    phase: float = 0.0
    z0: float = 0.0
    z_rate: float = 0.0
    start: Vec3 = (0.0, 0.0, 0.0)
    velocity: Vec3 = (0.0, 0.0, 0.0)

    def position(self, t: float, t_start: float) -> tuple[float, float, float]:
        """NED position (m) at absolute time ``t`` (s); ``t_start`` is where the segment begins."""
        if self.kind == "helix":
            a = self.omega * t + self.phase
            return (self.center[0] + self.radius * math.sin(a),
                    self.center[1] + self.radius * math.cos(a), self.z0 + self.z_rate * t)
        dt = t - t_start
        return tuple(p + v * dt for p, v in zip(self.start, self.velocity, strict=True))

    def velocity_at(self, t: float) -> tuple[float, float, float]:
        """NED velocity (m/s) at absolute time ``t`` (s)."""
        if self.kind == "helix":
            a = self.omega * t + self.phase
            rw = self.radius * self.omega
            return (rw * math.cos(a), -rw * math.sin(a), self.z_rate)
        return self.velocity

    def check(self, where: str) -> None:
        if self.kind == "helix" and (self.radius <= 0 or self.omega == 0):
            raise ScenarioError(f"{where}: a helix needs radius > 0 and omega != 0")
        if self.kind == "line" and math.hypot(*self.velocity) == 0:
            raise ScenarioError(f"{where}.velocity: a line needs a non-zero velocity")


@dataclass(frozen=True)
class LeaderConfig:
    """The virtual leader UUV_0 and its reference path; beyond the last segment it goes on."""

    segments: tuple[Segment, ...]
    #: UUV_0 broadcasts its reference every this many steps (1: every step, as the paper's
    #: virtual leader; on a shared acoustic medium a leader that talks every step blocks it).
    broadcast_every: int = 1


@dataclass(frozen=True)
class Follower:
    """Follower UUV_i: its offset Delta_i from the leader (eq. 3) and optional start pose."""

    id: int
    offset: Vec5
    #: Initial eta; when omitted it is drawn (seeded) from the fleet's start box.
    initial_eta: Vec5 | None = None


@dataclass(frozen=True)
class FleetConfig:
    followers: tuple[Follower, ...]
    #: Directed edges [j, i]: UUV_i hears UUV_j (paper section 2.2). Node 0 is the leader.
    edges: tuple[tuple[int, int], ...]
    #: Box the initial positions are drawn from, on the surface (z = 0), at rest (paper sec. 4).
    initial_x: Vec2 = (-20.0, -5.0)
    initial_y: Vec2 = (40.0, 60.0)
    initial_psi: float = 0.0


@dataclass(frozen=True)
class Fault:
    """A fault scheduled at ``at_s`` (s, sim time).

    ``kill`` / ``restart`` / ``stop`` (SIGSTOP: hung) / ``cont`` act on follower ``target``;
    ``outage`` silences the channel for ``duration_s`` on one ``link`` [j, i] or on every link
    to and from node ``target`` (0 is the leader).
    """

    at_s: float
    action: Literal["kill", "restart", "stop", "cont", "outage"]
    target: int = -1
    link: tuple[int, int] | None = None
    duration_s: float = 0.0

    def step(self, dt: float) -> int:
        return int(round(self.at_s / dt))

    def end_step(self, dt: float) -> int:
        return int(round((self.at_s + self.duration_s) / dt))

    def check(self, where: str, scenario: Scenario) -> None:
        if not 0.0 <= self.at_s < scenario.duration_s:
            raise ScenarioError(f"{where}.at_s: must be within the run (0 to "
                                f"{scenario.duration_s} s)")
        if self.action == "outage":
            if (self.link is None) == (self.target < 0):
                raise ScenarioError(f"{where}: an outage names either a link or a target node")
            if self.link is not None and tuple(self.link) not in scenario.fleet.edges:
                raise ScenarioError(f"{where}.link: {list(self.link)} is not an edge of the graph")
            if self.target >= 0 and self.target not in (LEADER_ID, *scenario.follower_ids):
                raise ScenarioError(f"{where}.target: no node {self.target}")
            if self.duration_s <= 0:
                raise ScenarioError(f"{where}.duration_s: an outage needs a positive duration")
        else:
            if self.target not in scenario.follower_ids:
                raise ScenarioError(f"{where}.target: no follower {self.target}")
            if self.link is not None or self.duration_s:
                raise ScenarioError(f"{where}: link and duration_s are for outages only")


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    seed: int
    #: T, the control period (s).
    dt_s: float
    duration_s: float
    controller: ControllerConfig
    plant: PlantConfig
    channel: ChannelConfig
    leader: LeaderConfig
    fleet: FleetConfig
    faults: tuple[Fault, ...] = ()
    ocean: OceanConfig = field(default_factory=OceanConfig)

    @property
    def steps(self) -> int:
        """Number of control periods in the run."""
        return int(round(self.duration_s / self.dt_s))

    @property
    def follower_ids(self) -> tuple[int, ...]:
        return tuple(f.id for f in self.fleet.followers)

    def follower(self, i: int) -> Follower:
        for f in self.fleet.followers:
            if f.id == i:
                return f
        raise KeyError(f"no follower {i} in scenario {self.name!r}")

    def neighbours(self, i: int) -> tuple[int, ...]:
        """N_i = {j : j -> i}: the nodes UUV_i hears, sorted (paper section 2.2)."""
        return tuple(sorted(j for j, k in self.fleet.edges if k == i))

    def listeners(self, j: int) -> tuple[int, ...]:
        """The nodes that hear UUV_j, sorted."""
        return tuple(sorted(k for s, k in self.fleet.edges if s == j))

    def check(self, where: str = "scenario") -> None:
        if self.dt_s <= 0:
            raise ScenarioError(f"dt_s: the control period must be positive, got {self.dt_s}")
        if self.duration_s <= 0:
            raise ScenarioError(f"duration_s: must be positive, got {self.duration_s}")
        if self.seed < 0:
            raise ScenarioError(f"seed: must be >= 0, got {self.seed}")
        self.controller.check("controller")
        self.plant.check("plant")
        self.channel.check("channel")
        self.ocean.check("ocean")
        _check_leader(self.leader)
        _check_fleet(self.fleet)
        if self.channel.packet == "compact":
            _check_compact(self)
        for n, fault in enumerate(self.faults):
            fault.check(f"faults[{n}]", self)


def _positive_int(value: int, where: str) -> None:
    if value < 1:
        raise ScenarioError(f"{where}: must be >= 1, got {value}")


def _check_leader(leader: LeaderConfig) -> None:
    _positive_int(leader.broadcast_every, "leader.broadcast_every")
    if not leader.segments:
        raise ScenarioError("leader.segments: the path needs at least one segment")
    previous = 0.0
    for n, seg in enumerate(leader.segments):
        seg.check(f"leader.segments[{n}]")
        if seg.until_s <= previous:
            raise ScenarioError(f"leader.segments[{n}].until_s: must be after {previous}")
        if n > 0:
            before = leader.segments[n - 1]
            end = before.position(previous, _start_time(leader.segments, n - 1))
            gap = math.dist(end, seg.position(previous, previous))
            if gap > JOINT_TOLERANCE_M:
                raise ScenarioError(f"leader.segments[{n}]: starts {gap:.3g} m away from where "
                                    f"segment {n - 1} ends at t = {previous} s (the path must "
                                    f"be continuous)")
        previous = seg.until_s


def _check_compact(scenario: Scenario) -> None:
    """Whether every packet of the run fits the compact format's ranges (uuvsim.compact)."""
    c = scenario.controller
    if max(c.nu_max) > compact.NU_LIMIT:
        raise ScenarioError(f"controller.nu_max: the compact packet carries |nu| up to "
                            f"{compact.NU_LIMIT:g}, got {max(c.nu_max)}")
    for where, value in (("controller.h_max", c.h_max),
                         ("leader.broadcast_every", scenario.leader.broadcast_every)):
        if value > compact.INTERVAL_LIMIT:
            raise ScenarioError(f"{where}: the compact packet carries intervals up to "
                                f"{compact.INTERVAL_LIMIT}, got {value}")
    if max(scenario.follower_ids) > 255:
        raise ScenarioError("fleet.followers: the compact packet carries ids up to 255")


def _start_time(segments, n: int) -> float:
    return 0.0 if n == 0 else segments[n - 1].until_s


def _check_fleet(fleet: FleetConfig) -> None:
    ids = [f.id for f in fleet.followers]
    if not ids:
        raise ScenarioError("fleet.followers: at least one follower is needed")
    for n, i in enumerate(ids):
        if i <= LEADER_ID:
            raise ScenarioError(f"fleet.followers[{n}].id: follower ids start at 1, got {i}")
    if len(set(ids)) != len(ids):
        raise ScenarioError(f"fleet.followers: duplicate follower id in {ids}")
    nodes = {LEADER_ID, *ids}
    for n, (j, i) in enumerate(fleet.edges):
        if j not in nodes or i not in nodes:
            raise ScenarioError(f"fleet.edges[{n}]: edge [{j}, {i}] names a vehicle that "
                                f"does not exist (nodes are {sorted(nodes)})")
        if i == j:
            raise ScenarioError(f"fleet.edges[{n}]: self-loop [{j}, {i}]")
        if i == LEADER_ID:
            raise ScenarioError(f"fleet.edges[{n}]: the virtual leader hears nobody")
    if len(set(fleet.edges)) != len(fleet.edges):
        raise ScenarioError("fleet.edges: duplicate edge")
    reached, frontier = {LEADER_ID}, [LEADER_ID]
    while frontier:
        j = frontier.pop()
        for s, i in fleet.edges:
            if s == j and i not in reached:
                reached.add(i)
                frontier.append(i)
    missing = sorted(nodes - reached)
    if missing:
        raise ScenarioError(f"fleet.edges: no directed spanning tree rooted at the leader: "
                            f"followers {missing} are not reachable from node 0")
    for name in ("initial_x", "initial_y"):
        lo, hi = getattr(fleet, name)
        if lo > hi:
            raise ScenarioError(f"fleet.{name}: lower bound {lo} above upper bound {hi}")


# --- the strict loader ------------------------------------------------------------------------


def _convert(value, tp, key: str):
    """Converts a TOML value to the annotated type ``tp``; raises ScenarioError naming ``key``."""
    origin = typing.get_origin(tp)
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            raise ScenarioError(f"{key}: must be one of {list(choices)}, got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) > 1:
            return _convert(value, _variant(value, args, key), key)
        return _convert(value, args[0], key)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ScenarioError(f"{key}: expected a table, got {type(value).__name__}")
        return _build(tp, value, key)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list):
            raise ScenarioError(f"{key}: expected an array, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{key}[{n}]") for n, v in enumerate(value))
        if len(value) != len(args):
            raise ScenarioError(f"{key}: expected {len(args)} values, got {len(value)}")
        pairs = enumerate(zip(value, args, strict=True))
        return tuple(_convert(v, a, f"{key}[{n}]") for n, (v, a) in pairs)
    if tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{key}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ScenarioError(f"{key}: must be finite, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{key}: expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported annotation {tp!r} for {key}")  # a bug here, not in the file


def _variant(value, variants: list, key: str):
    """The dataclass of a tagged union that a table's ``kind`` names."""
    kinds = {typing.get_args(typing.get_type_hints(v)["kind"])[0]: v for v in variants}
    if not isinstance(value, dict):
        raise ScenarioError(f"{key}: expected a table, got {type(value).__name__}")
    if "kind" not in value:
        raise ScenarioError(f"{key}.kind: missing key (one of {list(kinds)})")
    if value["kind"] not in kinds:
        raise ScenarioError(f"{key}.kind: must be one of {list(kinds)}, got {value['kind']!r}")
    return kinds[value["kind"]]


def _build(cls, table: dict, prefix: str):
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for name in table:
        if name not in fields:
            where = f"{prefix}.{name}" if prefix else name
            raise ScenarioError(f"{where}: unknown key (known: {', '.join(sorted(fields))})")
    kwargs = {}
    for name, f in fields.items():
        where = f"{prefix}.{name}" if prefix else name
        if name in table:
            kwargs[name] = _convert(table[name], hints[name], where)
        elif (f.default is dataclasses.MISSING
              and f.default_factory is dataclasses.MISSING):  # type: ignore[misc]
            raise ScenarioError(f"{where}: missing key")
    return cls(**kwargs)


def from_dict(table: dict, source: str = "<dict>",
              sources: dict[tuple[str, ...], str] | None = None) -> Scenario:
    """Builds and checks a Scenario from a parsed TOML table; errors name ``source``, or, for a
    merged table, the file in ``sources`` (key path -> file) that set the bad key."""
    try:
        scenario = _build(Scenario, table, "")
        scenario.check()
    except ScenarioError as err:
        raise ScenarioError(f"{_source_of(str(err), source, sources)}: {err}") from None
    return scenario


def _source_of(message: str, default: str, sources: dict[tuple[str, ...], str] | None) -> str:
    """The file that set the key a ScenarioError message starts with ("a.b[2].c: ...")."""
    if not sources:
        return default
    key = message.split(":", 1)[0]
    parts = tuple(re.sub(r"\[\d+\]", "", part) for part in key.split("."))
    for n in range(len(parts), 0, -1):
        if parts[:n] in sources:
            return sources[parts[:n]]
    return default


def shipped() -> list[str]:
    """Names of the scenarios shipped with the package."""
    folder = resources.files("uuvsim") / "scenarios"
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir()
                  if p.name.endswith(".toml"))


def resolve(name_or_path: str, relative_to: Path | None = None) -> Path:
    """The file behind ``--scenario NAME|PATH`` (or ``extends = NAME|PATH``: a relative path
    there is relative to the folder of the file that says it)."""
    path = Path(name_or_path)
    if relative_to is not None and not path.is_absolute():
        path = relative_to / path
    if path.suffix in (".toml", ".json") or path.exists():
        if not path.is_file():
            raise ScenarioError(f"{name_or_path}: no such scenario file")
        return path
    candidate = Path(str(resources.files("uuvsim") / "scenarios" / f"{name_or_path}.toml"))
    if not candidate.is_file():
        raise ScenarioError(f"{name_or_path}: no such scenario (shipped: {', '.join(shipped())})")
    return candidate


def _read(path: Path) -> dict:
    try:
        text = path.read_text(encoding="utf-8")
        if path.suffix == ".json":
            table = json.loads(text)
            if not isinstance(table, dict):
                raise ScenarioError(f"{path}: expected a JSON object")
            return table
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{path}: not valid TOML: {err}") from None
    except json.JSONDecodeError as err:
        raise ScenarioError(f"{path}: not valid JSON: {err}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ScenarioError(f"{path}: cannot read: {err}") from None


def _merge(base: dict, over: dict, source: str, sources: dict, prefix: tuple = ()) -> dict:
    """``over`` laid on ``base``: tables merge key by key, anything else (values, arrays, arrays
    of tables) is replaced whole. Records in ``sources`` which file set each key."""
    out = dict(base)
    for key, value in over.items():
        where = (*prefix, key)
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            sources.setdefault(where, source)
            out[key] = _merge(out[key], value, source, sources, where)
        else:
            for known in [k for k in sources if k[:len(where)] == where]:
                del sources[known]
            sources[where] = source
            out[key] = value
    return out


def _load_table(path: Path, chain: tuple[Path, ...] = ()) -> tuple[dict, dict]:
    """The table of ``path`` with its ``extends`` chain merged in, and who set each key."""
    if path.resolve() in chain:
        names = " -> ".join(str(p) for p in (*chain, path.resolve()))
        raise ScenarioError(f"{path}: extends: a cycle ({names})")
    table = _read(path)
    base_name = table.pop("extends", None)
    if base_name is None:
        sources: dict[tuple[str, ...], str] = {}
        return _merge({}, table, str(path), sources), sources
    if not isinstance(base_name, str):
        raise ScenarioError(f"{path}: extends: expected a scenario name or path, "
                            f"got {base_name!r}")
    if "name" not in table:
        raise ScenarioError(f"{path}: name: a scenario that extends another needs its own name")
    try:
        base_path = resolve(base_name, relative_to=path.parent)
    except ScenarioError as err:
        raise ScenarioError(f"{path}: extends: {err}") from None
    base, sources = _load_table(base_path, (*chain, path.resolve()))
    if "description" not in table:
        table["description"] = f"{table['name']}: {base_name} with changes ({path.name})"
    return _merge(base, table, str(path), sources), sources


def load(name_or_path: str, settings: dict[str, object] | None = None) -> Scenario:
    """Loads a shipped scenario by name, or a TOML file by path, with its ``extends`` chain:
    ``extends = "sim2"`` (a shipped name or a path) takes that scenario and lays this file's
    tables and keys over it (tables merge, arrays are replaced), then checks the result.

    ``settings``: dotted keys and values laid over the file last (``--set``), checked as if the
    file had said them; an error names ``--set`` and the key."""
    path = resolve(name_or_path)
    table, sources = _load_table(path)
    for key, value in (settings or {}).items():
        table = _set(table, sources, key, value)
    return from_dict(table, str(path), sources)


#: The source that ``--set`` values are named by in errors.
SET_SOURCE = "--set"


def _set(table: dict, sources: dict, key: str, value) -> dict:
    """The table with ``a.b.c = value`` merged in (as a file that said it would be: _merge)."""
    parts = key.split(".")
    if not all(parts):
        raise ScenarioError(f"{SET_SOURCE} {key}: not a dotted key (like controller.hbar)")
    where = table
    for n, part in enumerate(parts[:-1]):
        where = where.get(part, {})
        if not isinstance(where, dict):
            inner = ".".join(parts[:n + 1])
            raise ScenarioError(f"{SET_SOURCE} {key}: {inner} is not a table (an array of "
                                f"tables or a value: edit the scenario file instead)")
    for part in reversed(parts):
        value = {part: value}
    return _merge(table, value, SET_SOURCE, sources)


def parse_setting(text: str) -> tuple[str, list]:
    """``KEY=V1,V2,...`` (``--set``): the key and its values, each a TOML value (``2``,
    ``1.5``, ``true``, ``[1, 2]``, ``"ipopt"``) or else a bare string (``ipopt``)."""
    key, eq, values = text.partition("=")
    key = key.strip()
    if not eq or not key:
        raise ScenarioError(f"{SET_SOURCE} {text!r}: expected KEY=VALUE[,VALUE...]")
    items = _split_top_level(values)
    if not items or any(not v.strip() for v in items):
        raise ScenarioError(f"{SET_SOURCE} {text!r}: a value is empty")
    return key, [_toml_value(v.strip()) for v in items]


def _split_top_level(text: str) -> list[str]:
    """Splits at the commas outside brackets and quotes."""
    items, depth, quote, start = [], 0, None, 0
    for n, ch in enumerate(text):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(text[start:n])
            start = n + 1
    items.append(text[start:])
    return items


def _toml_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def to_dict(scenario: Scenario) -> dict:
    """The scenario as plain tables (what ``from_dict`` takes back); unset options left out."""
    def clean(value):
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items() if v is not None}
        if isinstance(value, list | tuple):
            return [clean(v) for v in value]
        return value
    return clean(dataclasses.asdict(scenario))


def write_json(scenario: Scenario, path: Path) -> Path:
    """Writes the resolved scenario (every value, no ``extends``) as JSON: ``load`` reads it."""
    return files.write_json(path, to_dict(scenario))


#: Keys of a summary's fault entry that are not the scenario's (``[[faults]]``).
_FAULT_RECORD_ONLY = ("step", "source")


def with_faults(scenario: Scenario, entries: list, source: str) -> Scenario:
    """The scenario with its ``[[faults]]`` replaced by ``entries`` (a run summary's
    ``faults``: the scenario's own form plus its step and source), checked."""
    faults = []
    for n, entry in enumerate(entries):
        where = f"faults[{n}]"
        if not isinstance(entry, dict):
            raise ScenarioError(f"{source}: {where}: expected a table, got {entry!r}")
        table = {k: v for k, v in entry.items() if k not in _FAULT_RECORD_ONLY}
        try:
            faults.append(_build(Fault, table, where))
        except ScenarioError as err:
            raise ScenarioError(f"{source}: {err}") from None
    out = dataclasses.replace(scenario, faults=tuple(faults))
    try:
        out.check()
    except ScenarioError as err:
        raise ScenarioError(f"{source}: {err}") from None
    return out


def with_overrides(scenario: Scenario, seed: int | None = None,
                   duration_s: float | None = None, solver: str | None = None) -> Scenario:
    """The scenario with the command line's --seed, --duration and --solver applied, and
    checked."""
    changes = {}
    if solver is not None:
        if solver not in SOLVERS:
            raise ScenarioError(f"--solver {solver}: must be one of {list(SOLVERS)}")
        changes["controller"] = dataclasses.replace(scenario.controller, solver=solver)
    if seed is not None:
        changes["seed"] = seed
    if duration_s is not None:
        if duration_s > scenario.duration_s:
            raise ScenarioError(f"--duration {duration_s}: longer than the scenario's "
                                f"{scenario.duration_s} s")
        changes["duration_s"] = duration_s
    out = dataclasses.replace(scenario, **changes)
    try:
        out.check()
    except ScenarioError as err:
        raise ScenarioError(f"{scenario.name}: {err}") from None
    return out

