"""Ocean currents: frames, relative-velocity physics, and each field against its oracle."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ocean import current as cur
from ocean.plant import FleetPlant
from uuvsim import model
from uuvsim import scenario as scenario_mod
from uuvsim.scenario import (
    DepthProfileCurrent,
    DoubleGyreCurrent,
    GaussMarkovCurrent,
    Harmonic,
    OceanConfig,
    TidalCurrent,
    UniformCurrent,
    VortexCurrent,
)


def _eta(theta_deg=0.0, psi_deg=0.0):
    return [0.0, 0.0, 0.0, math.radians(theta_deg), math.radians(psi_deg)]


# --- frames ---------------------------------------------------------------------------------


def test_an_east_current_seen_heading_east_is_pure_surge():
    beta = math.radians(90.0)                   # V_c = 1 m/s flowing towards the east
    nu_c = model.current_in_body(_eta(psi_deg=90.0), [math.cos(beta), math.sin(beta), 0.0])
    assert nu_c == pytest.approx([1.0, 0.0, 0.0, 0.0, 0.0], abs=1e-12)


def test_a_north_current_seen_pitched_up():
    nu_c = model.current_in_body(_eta(theta_deg=30.0), [1.0, 0.0, 0.0])
    assert nu_c[:3] == pytest.approx([0.86603, 0.0, 0.5], abs=1e-5)


def test_the_body_rate_of_the_current_is_its_time_derivative():
    """nu_c' (model.current_body_rate) against a finite difference of R^T v_c along a motion
    that pitches, turns and crosses a sheared current."""
    v = lambda t: [0.3 + 0.01 * t, -0.2, 0.05 * t]           # noqa: E731
    eta0, nu = np.array([0, 0, 0, 0.2, 0.5]), np.array([1.0, 0.2, 0.1, 0.05, 0.1])

    def eta_at(t):   # rates held: good enough over +-1e-5 s
        return eta0 + t * np.array(model.kinematics(eta0, nu))

    h = 1e-5
    fd = (np.array(model.current_in_body(eta_at(h), v(h)))
          - np.array(model.current_in_body(eta_at(-h), v(-h)))) / (2 * h)
    rate = model.current_body_rate(eta0, nu, v(0.0), [0.01, 0.0, 0.05])
    assert rate == pytest.approx(fd, abs=1e-8)


# --- physics --------------------------------------------------------------------------------


@given(st.lists(st.floats(-2, 2), min_size=5, max_size=5),
       st.lists(st.floats(-1, 1), min_size=5, max_size=5))
@settings(max_examples=50, deadline=None)
def test_galilean_invariance(nu, nu_c):
    relative = [a - b for a, b in zip(nu, nu_c, strict=True)]
    assert model.hydrodynamic_force(nu, nu_c, model.NOMINAL) == pytest.approx(
        model.hydrodynamic_force(relative, [0.0] * 5, model.NOMINAL), rel=1e-12, abs=1e-9)


def _still_water_with(smoke, *currents, **plant):
    sc = dataclasses.replace(smoke, ocean=OceanConfig(currents=tuple(currents)),
                             plant=dataclasses.replace(smoke.plant, disturbance="none",
                                                       perturbation=0.0, **plant))
    sc.check()
    return sc


def test_a_vehicle_at_rest_drifts_to_the_current(smoke):
    """Zero thrust, at rest, heading north in a 0.02 m/s north current: surge relaxes towards the
    current monotonically, at the rate its linear damping gives (quadratic damping adds ~1 % at
    these speeds), and the vehicle moves with it."""
    speed = 0.02
    fleet = FleetPlant(_still_water_with(smoke, UniformCurrent("uniform", (speed, 0.0, 0.0))))
    p = fleet.plants[1]
    p.state[:] = 0.0
    tau_s = p.params.mass[model.U] / p.params.linear_damping[model.U]   # time constant (s)
    surge = [0.0]
    for k in range(int(3 * tau_s / fleet.dt)):
        fleet.step(k, {})
        surge.append(p.state[model.DOF + model.U])
    surge = np.array(surge)
    assert np.all(np.diff(surge) > 0) and np.all(surge < speed)
    t = np.arange(len(surge)) * fleet.dt
    linear = speed * (1.0 - np.exp(-t / tau_s))
    assert surge == pytest.approx(linear, abs=0.02 * speed)
    assert abs(p.state[model.Y]) < 1e-9 and p.state[model.X] > 0.5 * speed * t[-1]


def test_killed_vehicle_drifts_with_the_current_in_every_plant(smoke):
    fleet = FleetPlant(_still_water_with(smoke, UniformCurrent("uniform", (0.0, 0.3, 0.0))))
    for k in range(600):
        fleet.step(k, {})
    for p in fleet.plants.values():
        ground = model.kinematics(p.state[:5], p.state[5:])
        assert ground[:3] == pytest.approx([0.0, 0.3, 0.0], abs=1e-3)


def test_a_spinning_vehicle_is_carried_by_the_water(smoke):
    """At rest in the water (nu_r = 0) but turning, with zero thrust: its ground velocity stays
    the current's while its heading changes (the -omega x v_c^b part of nu_c')."""
    fleet = FleetPlant(_still_water_with(smoke, UniformCurrent("uniform", (0.4, 0.0, 0.0))))
    p = fleet.plants[1]
    p.state[:] = 0.0
    p.state[model.DOF + model.U] = 0.4
    p.state[model.DOF + model.R] = 0.3
    for k in range(50):
        fleet.step(k, {})
    assert p.state[model.PSI] > 0.3                # turned by ~20 degrees
    ground = model.kinematics(p.state[:5], p.state[5:])
    assert ground[:3] == pytest.approx([0.4, 0.0, 0.0], abs=1e-6)


def test_the_true_disturbance_includes_the_current(smoke):
    """What the observer must estimate: at rest in a 0.5 m/s current, the drag of the water."""
    fleet = FleetPlant(_still_water_with(smoke, UniformCurrent("uniform", (0.5, 0.0, 0.0))))
    fleet.plants[1].state[:] = 0.0
    fleet.step(0, {})
    drag = model.NOMINAL.linear_damping[0] * 0.5 + model.NOMINAL.quadratic_damping[0] * 0.25
    assert fleet.plants[1].tau_equivalent[model.U] == pytest.approx(drag, rel=1e-9)


def test_still_water_is_the_old_plant(smoke):
    """An empty [ocean] changes nothing, bit for bit."""
    a, b = FleetPlant(smoke), FleetPlant(smoke)
    b.current = cur.CurrentField([UniformCurrent("uniform", (0.0, 0.0, 0.0))], smoke.dt_s,
                                 smoke.steps, lambda n: np.random.default_rng(n))
    for k in range(20):
        a.step(k, {1: np.full(5, 10.0)})
        b.step(k, {1: np.full(5, 10.0)})
    assert np.array_equal(a.plants[1].state, b.plants[1].state)


@pytest.mark.parametrize("order", [(1, 2, 3), (3, 1, 2), (2, 3, 1)])
def test_plants_stepped_one_by_one_in_any_order_are_the_fleet_step(smoke, order):
    """The ocean process integrates each plant as its command arrives (in arrival order, the
    silent ones last): bit for bit what FleetPlant.step gives, in a current and with eq. 42's
    disturbance, a silent vehicle holding its thrust."""
    flow = _still_water_with(smoke, UniformCurrent("uniform", (0.2, -0.1, 0.0)),
                             silent_thrust="hold")
    flow = dataclasses.replace(flow, plant=dataclasses.replace(flow.plant, disturbance="eq42",
                                                               perturbation=0.15))
    whole, one_by_one = FleetPlant(flow), FleetPlant(flow)
    rng = np.random.default_rng(4)
    for k in range(30):
        commands = {i: rng.normal(scale=40.0, size=5) for i in order[:-1]}   # the last: silent
        whole.step(k, commands)
        for i in order:
            one_by_one.step_one(k, i, commands.get(i))
    for i in order:
        a, b = whole.plants[i], one_by_one.plants[i]
        assert np.array_equal(a.state, b.state) and np.array_equal(a.tau, b.tau)
        assert np.array_equal(a.tau_equivalent, b.tau_equivalent)


# --- Gauss-Markov ---------------------------------------------------------------------------


@pytest.mark.parametrize("dt", [0.05, 0.2, 1.0, 10.0])
def test_ou_mean_reversion_is_exact_for_any_step(dt):
    steps = int(round(10.0 / dt))
    x = cur.ou_sequence(np.array([0.5]), np.array([0.0]), 0.1, np.array([0.0]), dt, steps,
                        np.random.default_rng(0))
    assert x[-1, 0] == pytest.approx(0.31606, abs=1e-5)


def test_ou_stationary_variance():
    sigma, mu = 0.05, 0.1
    x = cur.ou_sequence(np.array([0.3]), np.array([sigma]), mu, np.array([0.3]), 0.2, 400_000,
                        np.random.default_rng(1))
    # 80 000 s with a correlation time 1/mu = 10 s: ~4000 independent samples, so the sample
    # variance is within ~2.2 % (1 sigma) of sigma^2 / (2 mu); 8 % is > 3 sigma
    assert np.var(x[1000:, 0]) == pytest.approx(sigma**2 / (2 * mu), rel=0.08)
    assert np.mean(x[1000:, 0]) == pytest.approx(0.3, abs=0.005)


def test_ou_variance_does_not_depend_on_the_step():
    """The law at t = 5 s over many paths is the same sampled with dt = 0.05 or 2.5 s."""
    ends = {}
    for dt in (0.05, 2.5):
        rng = np.random.default_rng(3)
        paths = [cur.ou_sequence(np.zeros(1), np.array([0.1]), 0.2, np.zeros(1), dt,
                                 int(round(5 / dt)), rng)[-1, 0] for _ in range(4000)]
        ends[dt] = np.var(paths)
    exact = 0.1**2 / (2 * 0.2) * (1 - math.exp(-2 * 0.2 * 5))
    for v in ends.values():
        assert v == pytest.approx(exact, rel=0.1)


def _gm(**kw):
    args = {"kind": "gauss-markov", "mean": (0.3, 45.0), "sigma": (0.02, 2.0), "mu": 0.01} | kw
    return GaussMarkovCurrent(**args)


def test_the_same_seed_gives_the_same_current(smoke):
    sc = dataclasses.replace(smoke, ocean=OceanConfig(currents=(_gm(),)))
    from ocean.plant import current_field
    a, b = current_field(sc), current_field(sc)
    c = current_field(dataclasses.replace(sc, seed=sc.seed + 1))
    times = np.linspace(0, smoke.duration_s, 97)
    va = [a.velocity((0, 0, 0), t) for t in times]
    assert va == [b.velocity((0, 0, 0), t) for t in times]
    assert va != [c.velocity((0, 0, 0), t) for t in times]


def test_the_current_does_not_depend_on_plant_substeps(smoke):
    sc = dataclasses.replace(smoke, ocean=OceanConfig(currents=(_gm(),)))
    seen = []
    for substeps in (1, 8):
        plant = FleetPlant(dataclasses.replace(sc, plant=dataclasses.replace(
            sc.plant, substeps=substeps)))
        seen.append([plant.current.velocity((1.0, 2.0, 3.0), k * 0.2) for k in range(300)])
    assert seen[0] == seen[1]


def test_gauss_markov_polar_reads_direction_in_degrees_from_north():
    gm = cur.GaussMarkov(_gm(mean=(0.3, 90.0), sigma=(0.0, 0.0)), 0.2, 10,
                         np.random.default_rng(0))
    assert gm.sample((0, 0, 0), 1.0, (0, 0, 0))[0] == pytest.approx((0.0, 0.3, 0.0), abs=1e-12)


# --- the analytic fields --------------------------------------------------------------------


def test_lamb_oseen_peak():
    gamma, rc = 50.0, 10.0
    v = cur.Vortex(VortexCurrent("vortex", (0.0, 0.0), gamma, rc))
    r = np.linspace(0.01, 5 * rc, 200_001)
    speed = [math.hypot(*v.sample((x, 0.0, 0.0), 0.0, (0, 0, 0))[0][:2]) for x in r]
    n = int(np.argmax(speed))
    assert r[n] / rc == pytest.approx(1.12091, abs=2e-5)
    assert speed[n] / (gamma / (2 * math.pi * rc)) == pytest.approx(0.63817, abs=2e-5)


def test_a_positive_vortex_turns_north_towards_east():
    v = cur.Vortex(VortexCurrent("vortex", (10.0, 0.0), 50.0, 5.0))
    north_of_centre = v.sample((20.0, 0.0, 0.0), 0.0, (0, 0, 0))[0]
    assert north_of_centre[0] == pytest.approx(0.0) and north_of_centre[1] > 0


def test_double_gyre_is_divergence_free_and_still_at_its_walls():
    g = cur.DoubleGyre(DoubleGyreCurrent("double-gyre", 100.0, 0.2, 600.0))
    rng = np.random.default_rng(0)
    h = 1e-4
    for _ in range(50):
        p = (rng.uniform(0, 100), rng.uniform(0, 200), 0.0)
        t = rng.uniform(0, 600)
        dvn = (g.sample((p[0] + h, p[1], 0), t, (0, 0, 0))[0][0]
               - g.sample((p[0] - h, p[1], 0), t, (0, 0, 0))[0][0]) / (2 * h)
        dve = (g.sample((p[0], p[1] + h, 0), t, (0, 0, 0))[0][1]
               - g.sample((p[0], p[1] - h, 0), t, (0, 0, 0))[0][1]) / (2 * h)
        assert abs(dvn + dve) < 1e-8
    for p in ((0.0, 50.0, 0.0), (100.0, 50.0, 0.0)):       # north walls: no northward flow
        assert g.sample(p, 123.0, (0, 0, 0))[0][0] == pytest.approx(0.0, abs=1e-12)
    for p in ((50.0, 0.0, 0.0), (50.0, 200.0, 0.0)):       # east walls: no eastward flow
        assert g.sample(p, 123.0, (0, 0, 0))[0][1] == pytest.approx(0.0, abs=1e-12)
    assert g.sample((50.0, 250.0, 0.0), 0.0, (0, 0, 0))[0] == (0.0, 0.0, 0.0)


def test_depth_profiles():
    power = cur.DepthProfile(DepthProfileCurrent("depth-profile", 0.0, "power", 0.5,
                                                 water_depth=100.0))
    assert power.speed(0.0)[0] == pytest.approx(0.5)
    assert power.speed(50.0)[0] == pytest.approx(0.5 * 0.5 ** (1 / 7))
    assert power.speed(150.0) == (0.0, 0.0)
    table = cur.DepthProfile(DepthProfileCurrent("depth-profile", 0.0, "table",
                                                 table=((0.0, 0.4), (20.0, 0.2), (40.0, 0.0))))
    assert table.speed(10.0) == pytest.approx((0.3, -0.01))
    assert table.speed(60.0) == (0.0, 0.0) and table.speed(-5.0) == (0.4, 0.0)


def test_tidal_m2():
    tide = cur.Tidal(TidalCurrent("tidal", 90.0, (Harmonic(0.4, "M2"),)))
    period = scenario_mod.TIDAL_PERIODS_S["M2"]
    assert tide.sample((0, 0, 0), 0.0, (0, 0, 0))[0] == pytest.approx((0.0, 0.4, 0.0), abs=1e-12)
    assert tide.sample((0, 0, 0), period / 2, (0, 0, 0))[0][1] == pytest.approx(-0.4)


FIELDS = {
    "uniform": UniformCurrent("uniform", (0.1, -0.2, 0.01)),
    "gauss-markov": _gm(),
    "gauss-markov-ned": _gm(coordinates="ned", mean=(0.1, 0.2), sigma=(0.01, 0.01)),
    "power": DepthProfileCurrent("depth-profile", 30.0, "power", 0.5, water_depth=100.0),
    "linear": DepthProfileCurrent("depth-profile", 30.0, "linear", 0.5, 0.1, 100.0),
    "table": DepthProfileCurrent("depth-profile", 30.0, "table",
                                 table=((0.0, 0.4), (20.0, 0.2), (70.0, 0.0))),
    "tidal": TidalCurrent("tidal", 20.0, (Harmonic(0.4, period_s=300.0),
                                          Harmonic(0.1, period_s=70.0, phase_deg=30.0))),
    "vortex": VortexCurrent("vortex", (10.0, -5.0), 60.0, 15.0, drift=(0.1, 0.05)),
    "double-gyre": DoubleGyreCurrent("double-gyre", 100.0, 0.2, 600.0, origin=(-60.0, -60.0)),
}


@pytest.mark.parametrize("name", FIELDS)
def test_the_rate_along_a_path_is_the_derivative(name):
    """v_c' = dv/dt + (grad v) p_dot against a central difference of v along the path, for every
    kind (the plant's nu_c' rests on it)."""
    field = cur.CurrentField([FIELDS[name]], 0.2, 5000, lambda n: np.random.default_rng(7))
    rng = np.random.default_rng(1)
    h = 1e-5
    for _ in range(40):
        p = rng.uniform(-40, 40, 3) + np.array([0, 0, 45.0])
        p_dot = rng.uniform(-1, 1, 3)
        t = rng.uniform(1, 900)
        t = (math.floor(t / 0.2) + 0.5) * 0.2      # inside a Gauss-Markov sample interval
        fd = (np.array(field.velocity(p + h * p_dot, t + h))
              - np.array(field.velocity(p - h * p_dot, t - h))) / (2 * h)
        assert field.sample(p, t, p_dot)[1] == pytest.approx(fd, abs=1e-6)


BAD = [
    ({"kind": "whirlpool"}, "ocean.currents[0].kind: must be one of"),
    ({"velocity": [0.1, 0.0, 0.0]}, "ocean.currents[0].kind: missing key"),
    ({"kind": "uniform", "velocity": [0.1, 0.0]}, "ocean.currents[0].velocity: expected 3"),
    ({"kind": "uniform", "velocity": [0.1, 0, 0], "radius": 3},
     "ocean.currents[0].radius: unknown key"),
    ({"kind": "gauss-markov", "mean": [0.3, 0], "sigma": [0.1, 1], "mu": 0},
     "ocean.currents[0].mu: the reversion rate must be positive"),
    ({"kind": "vortex", "center": [0, 0], "circulation": 10, "core_radius": -1},
     "ocean.currents[0].core_radius: must be positive"),
    ({"kind": "tidal", "direction_deg": 0, "harmonics": [{"amplitude": 0.2, "constituent": "Z9"}]},
     "ocean.currents[0].harmonics[0].constituent: must be one of"),
    ({"kind": "depth-profile", "direction_deg": 0, "profile": "table", "table": [[0, 1]]},
     "ocean.currents[0].table: needs at least two"),
    ({"kind": "double-gyre", "length": 100, "speed": 0.1, "period_s": 0},
     "ocean.currents[0].period_s: must be positive"),
]


@pytest.mark.parametrize("entry, message", BAD, ids=[b[1].split(": ")[1] for b in BAD])
def test_bad_currents_are_named(tmp_path, entry, message):
    path = tmp_path / "bad.toml"
    lines = ['extends = "smoke"', 'name = "bad"', "[[ocean.currents]]"]
    for key, value in entry.items():
        lines.append(f"{key} = {_toml(value)}")
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(scenario_mod.ScenarioError, match=f"^{path}: " + _escape(message)):
        scenario_mod.load(str(path))


def _toml(value) -> str:
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + "}"
    return repr(value)


def _escape(text: str) -> str:
    import re
    return re.escape(text)
