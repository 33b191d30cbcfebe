"""The inner RMPC (eqs. 21-22) and the auxiliary law (eqs. 23-25)."""

import numpy as np

from uuvsim import model
from vehicle import inner


def test_dare_solves_the_riccati_equation(smoke):
    a, b, _ = model.linearised_nu(np.array([0.5, 0, 0, 0, 0.01]), model.NOMINAL, 0.2)
    q, r = np.diag(smoke.controller.q2), np.eye(5) * 1e-3
    p = inner.dare(a, b, q, r)
    rhs = q + a.T @ p @ a - a.T @ p @ b @ np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
    np.testing.assert_allclose(p, rhs, rtol=1e-8, atol=1e-10)


def test_auxiliary_law_stabilises_the_error_model(smoke):
    a, b, _ = model.linearised_nu(np.zeros(5), model.NOMINAL, 0.2)
    kappa = inner.auxiliary_gain(a, b, smoke.controller)
    assert np.abs(np.linalg.eigvals(a - b @ kappa)).max() < np.abs(np.linalg.eigvals(a)).max()
    assert np.abs(np.linalg.eigvals(a - b @ kappa)).max() < 0.5


def test_the_gain_at_rest_stabilises_the_whole_velocity_box(smoke):
    """Why kappa is not relinearised at nu_bar: A(nu) - B kappa stays stable everywhere in the
    nu_max box (5 points per axis), while A(nu) alone does not."""
    import itertools

    c = smoke.controller
    a, b, _ = model.linearised_nu(np.zeros(5), model.NOMINAL, smoke.dt_s)
    kappa = inner.auxiliary_gain(a, b, c)
    closed, open_ = [], []
    for nu in itertools.product(*[np.linspace(-m, m, 5) for m in c.nu_max]):
        a_nu, b_nu, _ = model.linearised_nu(np.array(nu), model.NOMINAL, smoke.dt_s)
        closed.append(np.abs(np.linalg.eigvals(a_nu - b_nu @ kappa)).max())
        open_.append(np.abs(np.linalg.eigvals(a_nu)).max())
    assert max(closed) < 0.5
    assert max(open_) > 1.0                    # the box holds linearisations that need kappa


def test_the_two_readings_of_the_auxiliary_weight(smoke):
    import dataclasses

    a, b, _ = model.linearised_nu(np.zeros(5), model.NOMINAL, smoke.dt_s)
    normalised = inner.auxiliary_gain(a, b, smoke.controller)
    newtons = inner.auxiliary_gain(
        a, b, dataclasses.replace(smoke.controller, auxiliary_weight="newtons"))
    # R2 on newtons is R2 / tau_max^2 times tau_max^2 heavier: a far softer gain
    assert np.diag(normalised)[0] > 900 and 5 < np.diag(newtons)[0] < 8
    eig = np.sort(np.abs(np.linalg.eigvals(a - b @ newtons)))
    assert eig[0] > 0.7 and eig[-1] < 0.95


def test_qp_tracks_and_respects_bounds(smoke):
    c = smoke.controller
    qp = inner.InnerRmpc(c, model.NOMINAL, smoke.dt_s, 0)
    nu_bar = np.array([0.2, 0.0, 0.0, 0.0, 0.0])
    ref = np.tile([1.4, 0.3, -0.2, 0.0, 0.1], (c.horizon + 1, 1))
    comp = np.array([50.0, 0, 0, 0, 0])
    tau, ok = qp.solve(nu_bar, ref, [], comp)
    assert ok
    tau_max = np.asarray(c.tau_max)
    assert np.all(tau <= tau_max - comp + 1e-6) and np.all(tau >= -tau_max - comp - 1e-6)
    assert abs(tau[0, 0] - (tau_max[0] - comp[0])) < 1e-6  # surge saturates to accelerate
    nu = nu_bar
    for _ in range(60):                                     # receding horizon, nominal plant
        tau, ok = qp.solve(nu, ref, [], np.zeros(5))
        assert ok and np.all(np.abs(tau) <= tau_max + 1e-6)
        nu = np.array(model.euler_nu(nu, tau[0], model.NOMINAL, smoke.dt_s))
        assert np.all(np.abs(nu) <= np.asarray(c.nu_max) + 1e-6)
    np.testing.assert_allclose(nu, ref[0], atol=0.01)


def test_neighbour_term_pulls(smoke):
    c = smoke.controller
    qp = inner.InnerRmpc(c, model.NOMINAL, smoke.dt_s, 1)
    ref = np.tile([0.5, 0, 0, 0, 0], (c.horizon + 1, 1))
    alone, _ = qp.solve(ref[0], ref, [None], np.zeros(5))
    pulled, _ = qp.solve(ref[0], ref, [ref + [0.3, 0, 0, 0, 0]], np.zeros(5))
    assert pulled[0, 0] > alone[0, 0] + 1.0
