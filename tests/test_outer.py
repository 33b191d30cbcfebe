"""The outer NMPC (paper eqs. 18-19) and the self-triggering rule (20)."""

import dataclasses

import numpy as np
import pytest

from leader.path import ReferencePath
from uuvsim import model
from vehicle import outer


@pytest.fixture(scope="module")
def problem(smoke):
    c = smoke.controller
    offset = np.asarray(smoke.follower(1).offset)
    nmpc = outer.OuterNmpc(c, smoke.dt_s, offset, [np.asarray(smoke.follower(2).offset)])
    ref, _ = ReferencePath(smoke.leader).prediction(0, c.horizon, smoke.dt_s)
    eta0 = np.array([-12.0, 45.0, 0.0, 0.0, 0.0])
    nu0 = np.array([0.3, 0.0, 0.0, 0.0, 0.0])
    return nmpc, ref, eta0, nu0, c


@pytest.mark.parametrize("interval", [1, 3, 5])
def test_every_constraint_holds(problem, interval):
    nmpc, ref, eta0, nu0, c = problem
    nb = ref + np.asarray([0, 5, 0, 0, 0])
    sol = nmpc.solve(interval, eta0, nu0, ref, [nb], nmpc.initial_guess(eta0, nu0, None))
    assert sol.ok, nmpc.last_status
    tol = 1e-7
    assert np.all(np.abs(sol.nu) <= np.asarray(c.nu_max) + tol)
    assert np.all(np.abs(sol.dnu) <= np.asarray(c.dnu_max) + tol)
    np.testing.assert_allclose(sol.nu[0], nu0 + sol.dnu[0], atol=1e-7)
    np.testing.assert_allclose(np.diff(sol.nu, axis=0), sol.dnu[1:], atol=1e-7)
    for s in range(c.horizon):
        np.testing.assert_allclose(sol.eta[s + 1], model.euler_eta(sol.eta[s], sol.nu[s],
                                                                   0.2), atol=1e-7)
    np.testing.assert_allclose(sol.eta[0], eta0)
    assert np.all(np.abs(sol.eta[:, model.THETA]) <= outer.THETA_LIMIT + 1e-3)
    # "held": the velocity reference does not move inside the interval.
    assert np.abs(sol.dnu[1:interval]).max(initial=0.0) <= tol


def test_the_plan_closes_the_gap(problem):
    nmpc, ref, eta0, nu0, c = problem
    sol = nmpc.solve(1, eta0, nu0, ref, [None], nmpc.initial_guess(eta0, nu0, None))
    offset = np.asarray([5, 0, 0, 0, 0])
    start = np.linalg.norm(sol.eta[0, :3] - ref[0, :3] - offset[:3])
    end = np.linalg.norm(sol.eta[-1, :3] - ref[-1, :3] - offset[:3])
    assert end < start - 1.0
    assert sol.nu[-1, model.U] > nu0[model.U]


def test_held_costs_more_than_open_loop(problem, smoke):
    nmpc, ref, eta0, nu0, _ = problem
    x0 = nmpc.initial_guess(eta0, nu0, None)
    held = nmpc.solve(5, eta0, nu0, ref, [None], x0).cost
    c_open = dataclasses.replace(smoke.controller, interval="open-loop")
    loose = outer.OuterNmpc(c_open, smoke.dt_s, np.asarray(smoke.follower(1).offset),
                            [np.zeros(5)])
    v5 = loose.solve(5, eta0, nu0, ref, [None], x0).cost
    v1 = loose.solve(1, eta0, nu0, ref, [None], x0).cost
    assert v5 <= v1 + 1e-6          # open loop: the discount alone, rule (20) picks H_max
    assert held > v5


@pytest.mark.parametrize("costs, tol_abs, tol_rel, expected", [
    ({1: 10.0, 2: 9.0, 3: 9.5, 4: 11.0, 5: 12.0}, 0.0, 0.0, 3),
    ({1: 10.0, 5: 10.0005}, 1e-3, 0.0, 5),
    ({1: 10.0, 5: 10.0005}, 0.0, 0.0, 1),
    ({1: 100.0, 5: 100.05}, 0.0, 1e-3, 5),
    ({1: 10.0, 4: float("inf")}, 1e-3, 1e-3, 1),
    ({1: 10.0}, 0.0, 0.0, 1),
])
def test_interval_rule(costs, tol_abs, tol_rel, expected):
    assert outer.choose_interval(costs, tol_abs, tol_rel) == expected


def test_stage_weights(problem):
    nmpc, *_ = problem
    w = nmpc.stage_weights(3)
    assert list(w[:3]) == [0.5] * 3 and set(w[3:]) == {1.0}
