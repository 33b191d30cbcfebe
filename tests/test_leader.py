"""The virtual leader's reference path (paper eqs. 41, 43-46) and its broadcast."""

import math

import numpy as np
import pytest

from uuvsim import model, scenario
from uuvsim.path import ReferencePath, leader_packet


@pytest.fixture(scope="module")
def sim2_path():
    return ReferencePath(scenario.load("sim2").leader)


def test_spiral_matches_eq41(sim2_path):
    for t in (0.0, 100.0, 700.0):
        eta, _ = sim2_path.sample(t)
        expected = (50 * math.sin(0.01 * t), 50 * math.cos(0.01 * t), 5 + 0.075 * t)
        np.testing.assert_allclose(eta[:3], expected, atol=1e-9)


def test_u_route_matches_eqs_44_to_46(sim2_path):
    t = 250 * math.pi + 100
    np.testing.assert_allclose(sim2_path.sample(t)[0][:3],
                               (50, -0.5025 * 100, 5 + 18.75 * math.pi), atol=1e-9)
    t = 300 * math.pi + 200
    a = 0.01 * t - 2 * math.pi - 2
    np.testing.assert_allclose(sim2_path.sample(t)[0][:3],
                               (50 * math.sin(a), -100.5 + 50 * math.cos(a),
                                5 + 18.75 * math.pi), atol=1e-9)
    t = 350 * math.pi + 300
    np.testing.assert_allclose(sim2_path.sample(t)[0][:2], (-50, -100.5 + 0.5025 * 100),
                               atol=1e-9)


def test_continuous_position_and_yaw(sim2_path):
    ts = np.arange(0, 1500, 0.2)
    etas = np.array([sim2_path.sample(t)[0] for t in ts])
    steps = np.linalg.norm(np.diff(etas[:, :3], axis=0), axis=1)
    assert steps.max() < 0.2 * 0.51 + 1e-6       # never faster than the path speed
    assert np.abs(np.diff(etas[:, model.PSI])).max() < 0.01  # unwrapped: no 2 pi jumps


def test_velocity_is_the_path_tangent(sim2_path):
    for t in (10.0, 900.0, 1100.0, 1400.0):
        eta, nu = sim2_path.sample(t)
        h = 1e-4
        numeric = (sim2_path.sample(t + h)[0] - sim2_path.sample(t - h)[0]) / (2 * h)
        np.testing.assert_allclose(model.kinematics(eta, nu), numeric, atol=1e-6)
    eta, nu = sim2_path.sample(10.0)
    assert eta[model.THETA] < 0                  # diving, NED: nose down
    assert nu[model.U] == pytest.approx(math.hypot(0.5, 0.075))


def test_packet_is_the_prediction_over_the_horizon(sim2_path):
    p = leader_packet(sim2_path, 40, 15, 0.2)
    assert (p.sender, p.sent_step, p.eta.shape, p.nu.shape) == (0, 40, (16, 5), (15, 5))
    np.testing.assert_allclose(p.eta[3], sim2_path.sample(43 * 0.2)[0])
