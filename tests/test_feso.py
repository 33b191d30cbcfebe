"""The FESO (paper eq. 13) estimates a constant disturbance from eta alone."""

import dataclasses

import numpy as np
import pytest

from uuvsim import model
from vehicle.feso import Feso, sig


def _estimate(config, tau, force, steps=400, dt=0.2):
    feso = Feso(config, model.NOMINAL, dt)
    state = np.zeros(10)
    feso.reset(state[:5], state[5:])
    history = []
    for _ in range(steps):
        state = model.rk4_step(state, tau, model.NOMINAL, dt, 4, force)
        feso.update(state[:5], tau)
        history.append(feso.body_disturbance())
    return np.array(history), state


@pytest.mark.parametrize("tau, force", [
    (np.array([100.0, 0, 0, 0, 0]), np.array([40.0, 0, 0, 0, 0])),
    (np.zeros(5), np.array([0.0, 30.0, -25.0, 0, 0])),
])
def test_converges_on_a_constant_disturbance(smoke, tau, force):
    history, _ = _estimate(smoke.controller.feso, tau, force)
    np.testing.assert_allclose(history[-50:].mean(axis=0), force, atol=2.0)
    assert np.abs(history[-50:] - force).max() < 5.0


def test_estimate_is_zero_without_disturbance(smoke):
    history, _ = _estimate(smoke.controller.feso, np.array([100.0, 0, 0, 0, 0]), np.zeros(5))
    assert np.abs(history[-50:]).max() < 2.0


def test_the_papers_gains_are_too_slow_here(smoke):
    """Why the scenarios do not use b = (0.4, 0.2, 0.001): after 80 s the estimate is still far
    off (docs/choices.md). This test fails if that stops being true."""
    paper = dataclasses.replace(smoke.controller.feso, b1=0.4, b2=0.2, b3=0.001)
    history, _ = _estimate(paper, np.array([100.0, 0, 0, 0, 0]), np.array([40.0, 0, 0, 0, 0]))
    assert abs(history[-1][0] - 40.0) > 10.0


def test_sig():
    np.testing.assert_allclose(sig(np.array([-4.0, 0.0, 9.0]), 0.5), [-2.0, 0.0, 3.0])


def test_the_casadi_substeps_are_the_float_ones_bit_for_bit():
    # every vehicle's observer steps on them: any difference would change every trajectory hash
    from vehicle.feso import reciprocal_mass, substeps, vehicle_substeps
    params = model.perturbed(model.NOMINAL, 0.15, np.random.default_rng(1))
    fn = vehicle_substeps(params, 0.02, 10)
    rng = np.random.default_rng(0)
    for case in range(500):
        args = [rng.normal(size=5) * s for s in (10.0, 1.0, 0.1, 1.0, 1.0, 0.1, 100.0)]
        if case % 5 == 0:             # at rest: zeros and negative zeros
            args[1][:] = 0.0
            args[2][3:] = -0.0
        want = np.concatenate(substeps(*(a.tolist() for a in args), params,
                                       reciprocal_mass(params), 0.02, 10))
        got = fn(*args)[0]
        np.testing.assert_array_equal(got.view(np.int64), want.view(np.int64))
