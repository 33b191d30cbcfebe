"""The UUV model (paper eqs. 1-2, 17): structure, energy, kinematics, integration, linearisation."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uuvsim import model

finite = st.floats(-3.0, 3.0, allow_nan=False)
vec5 = st.lists(finite, min_size=5, max_size=5).map(np.array)


@given(vec5)
def test_coriolis_does_no_work(nu):
    c = model.coriolis_matrix(nu, model.NOMINAL)
    assert abs(nu @ c @ nu) < 1e-9 * (1 + np.abs(nu).max() ** 3) * 1e3
    np.testing.assert_allclose(c, -c.T)


@given(vec5)
def test_coriolis_matrix_matches_the_formula(nu):
    params = model.NOMINAL
    damping = (np.asarray(params.linear_damping)
               + np.asarray(params.quadratic_damping) * np.abs(nu)) * nu
    expected = model.coriolis_matrix(nu, params) @ nu + damping
    np.testing.assert_allclose(model.coriolis_damping(nu, params), expected, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(vec5)
def test_kinetic_energy_never_increases_without_thrust(nu0):
    state = np.concatenate([np.zeros(5), nu0 * np.array([1, 1, 1, 0.3, 0.3])])
    energy = model.kinetic_energy(state[5:], model.NOMINAL)
    for _ in range(50):
        state = model.rk4_step(state, np.zeros(5), model.NOMINAL, 0.2, 4)
        new = model.kinetic_energy(state[5:], model.NOMINAL)
        assert new <= energy + 1e-12
        energy = new


def test_rotation_by_hand():
    theta, psi = math.radians(30), math.radians(90)
    j = model.rotation(np.array([0, 0, 0, theta, psi]))
    # Surge at 90 deg yaw and 30 deg pitch (nose up) goes east and up (z is down).
    np.testing.assert_allclose(j[:3, 0], [0.0, math.cos(theta), -math.sin(theta)], atol=1e-12)
    np.testing.assert_allclose(j[:3, 1], [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(j[:3, 2], [0.0, math.sin(theta), math.cos(theta)], atol=1e-12)
    assert j[3, 3] == 1.0
    assert j[4, 4] == pytest.approx(1 / math.cos(theta))
    nu = np.array([1.0, 0.2, -0.1, 0.05, 0.3])
    np.testing.assert_allclose(j @ nu, model.kinematics(np.array([0, 0, 0, theta, psi]), nu))


@given(st.floats(-1.4, 1.4), st.floats(-7.0, 7.0))
def test_body_velocity_is_the_inverse_of_kinematics(theta, psi):
    eta = np.array([1.0, -2.0, 3.0, theta, psi])
    # Applied to the columns of J(eta) it gives J^-1 J = I (every body velocity is recovered).
    columns = model.body_velocity(eta, model.rotation(eta), np)
    np.testing.assert_allclose(np.array(columns), np.eye(5), atol=1e-12)


def test_rotation_rate_matches_finite_differences():
    eta = np.array([1, 2, 3, 0.3, 1.1])
    nu = np.array([0.8, 0.3, -0.2, 0.1, -0.19])
    h = 1e-6
    rate = np.array(model.kinematics(eta, nu))
    numeric = (model.rotation(eta + h * rate) - model.rotation(eta - h * rate)) / (2 * h)
    np.testing.assert_allclose(model.rotation_rate(eta, nu), numeric, atol=1e-8)


def test_rk4_is_fourth_order():
    # A smooth case: no velocity crosses zero, so |nu| in D(nu) stays differentiable.
    state = np.array([0, 0, 0, 0.1, 0.2, 0.8, 0.2, 0.3, 0.02, 0.05])
    tau = np.array([120.0, 60.0, 70.0, 4.0, 8.0])
    reference = model.rk4_step(state, tau, model.NOMINAL, 2.0, 512)
    errors = [np.abs(model.rk4_step(state, tau, model.NOMINAL, 2.0, n) - reference).max()
              for n in (4, 8, 16)]
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    assert all(3.7 < p < 4.3 for p in orders), orders


def test_euler_prediction_linearisation_matches_finite_differences():
    nu0 = np.array([0.7, -0.2, 0.15, 0.05, -0.1])
    a, b, c = model.linearised_nu(nu0, model.NOMINAL, 0.2)
    h = 1e-6
    tau = np.zeros(5)
    f0 = np.array(model.euler_nu(nu0, tau, model.NOMINAL, 0.2))
    np.testing.assert_allclose(a @ nu0 + b @ tau + c, f0, atol=1e-12)
    for k in range(5):
        d = np.zeros(5)
        d[k] = h
        plus = np.array(model.euler_nu(nu0 + d, tau, model.NOMINAL, 0.2))
        minus = np.array(model.euler_nu(nu0 - d, tau, model.NOMINAL, 0.2))
        np.testing.assert_allclose(a[:, k], (plus - minus) / (2 * h), atol=1e-6)
        d_tau = np.zeros(5)
        d_tau[k] = 1.0
        step = np.array(model.euler_nu(nu0, d_tau, model.NOMINAL, 0.2)) - f0
        np.testing.assert_allclose(b[:, k], step, atol=1e-12)


def test_perturbation_is_seeded_and_bounded():
    draw = [model.perturbed(model.NOMINAL, 0.15, np.random.default_rng(7)) for _ in range(2)]
    assert draw[0] == draw[1]
    ratio = np.asarray(draw[0].mass) / np.asarray(model.NOMINAL.mass)
    assert np.all((ratio >= 0.85) & (ratio <= 1.15)) and not np.allclose(ratio, 1)
    with pytest.raises(ValueError, match="perturbation"):
        model.perturbed(model.NOMINAL, 1.5, np.random.default_rng(0))


def test_disturbance_eq42_is_an_acceleration():
    params = model.NOMINAL
    force = model.disturbance_eq42(0.0, np.array([1.0, 0, 0, 0, 0]), params)
    assert force[0] == pytest.approx(params.mass[0] * 0.25)       # 0.25 u^3 + 0.25 sin 0
    assert force[1] == pytest.approx(params.mass[1] * 0.2)        # 0.2 cos 0
    assert force[3] == force[4] == 0.0


state10 = st.lists(st.floats(-1.2, 1.2, allow_nan=False), min_size=10, max_size=10)


@given(state10, vec5, st.one_of(st.none(), vec5))
def test_the_written_out_still_water_derivative_is_the_model_s_bit_for_bit(x, tau, tau_d):
    # the plant's RK4 stages run on it: any difference would change every trajectory hash
    params = model.perturbed(model.NOMINAL, 0.1, np.random.default_rng(3))
    tau_d = None if tau_d is None else tau_d.tolist()
    assert (model._still_water(x, tau.tolist(), params, tau_d)
            == model.derivative(x, tau.tolist(), params, tau_d))


@given(st.floats(0.0, 2000.0), state10)
def test_eq42_force_saturates_the_velocity_and_is_the_formula_of_eq42(t, x):
    params = model.NOMINAL
    limit = (0.5, 0.4, 0.3)
    force = model.eq42_force(params, limit, 10.0)(t, x)
    u, v, w = (min(max(x[5 + k], -limit[k]), limit[k]) for k in range(3))
    s = 0.05 * (10.0 + t)
    expected = [params.mass[0] * (0.25 * u**3 + 0.25 * math.sin(s)),
                params.mass[1] * (0.3 * v**3 + 0.2 * math.cos(s)),
                params.mass[2] * (0.15 * w**3 + 0.1 * math.sin(s + math.pi / 4.0)), 0.0, 0.0]
    assert force == expected


def _bits(a) -> np.ndarray:
    return np.asarray(a, dtype=float).view(np.int64)


_PERTURBED = model.perturbed(model.NOMINAL, 0.15, np.random.default_rng(4))
_RK4 = {limit: model.Rk4Function(_PERTURBED, 0.2, 4, limit)
        for limit in (None, (3.0, 1.2, 1.2), (0.5, 0.4, 0.3))}


@settings(max_examples=300)
@given(state10, vec5.map(lambda v: 100.0 * v), st.floats(0.0, 2000.0), st.sampled_from(list(_RK4)),
       st.booleans())
def test_the_casadi_rk4_step_is_the_float_one_bit_for_bit(x, tau, t0, limit, at_rest):
    # the plant steps in still water on it: any difference would change every trajectory hash
    params = _PERTURBED
    state = np.array(x)
    if at_rest:                       # a vehicle at rest with no yaw or pitch command: zeros
        state[5:] = 0.0
        tau[3:] = [-0.0, 0.0]
    force = (model.eq42_force(params, limit, t0) if limit is not None
             else (lambda _t, _x: [0.0] * model.DOF))        # as the ocean's plant passes it
    want = model.rk4_step(state, tau, params, 0.2, 4, force)
    got = _RK4[limit](state, tau, t0)
    np.testing.assert_array_equal(_bits(got), _bits(want))
