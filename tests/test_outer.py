"""The outer NMPC (paper eqs. 18-19) and the self-triggering rule (20)."""

import dataclasses

import numpy as np
import pytest

from supervisor.reference import inprocess
from uuvsim import model, scenario
from uuvsim.path import ReferencePath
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
    assert np.all(np.abs(sol.eta[:, model.THETA]) <= c.tuning.theta_limit + 1e-3)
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


# --- Gauss-Newton (the default) against ipopt (the reference) ----------------------------------

#: Where Gauss-Newton converged (step below tuning.gn_step_tol = 1e-5), its cost agrees with ipopt's
#: (tol 1e-7) to this relative accuracy and its first move to this absolute accuracy (m/s, rad/s).
GN_COST_RTOL = 1e-5
GN_MOVE_ATOL = 1e-4


@pytest.fixture(scope="module")
def solvers(smoke):
    """Gauss-Newton with iterations enough to converge from a held-velocity start (the
    accuracy tests compare converged solutions; bounded work is tested on its own), and
    ipopt."""
    c = dataclasses.replace(smoke.controller, outer_iterations=40, outer_budget=200)
    offset = np.asarray(smoke.follower(1).offset)
    make = [lambda solver: outer.OuterNmpc(dataclasses.replace(c, solver=solver), smoke.dt_s,
                                           offset, [np.zeros(5)])]
    return make[0]("gauss-newton"), make[0]("ipopt"), offset


def _case(smoke, offset, position_sd, velocity_sd, seed=0):
    """A vehicle near its slot (position off by ~position_sd m), at step 100 of smoke."""
    c = smoke.controller
    rng = np.random.default_rng(seed)
    ref, nu_ref = ReferencePath(smoke.leader).prediction(100, c.horizon, smoke.dt_s)
    eta0 = ref[0] + offset + np.r_[rng.normal(scale=position_sd, size=3), 0.0,
                                   rng.normal(scale=0.05)]
    nu0 = np.clip(nu_ref[0] + rng.normal(scale=velocity_sd, size=5), -np.asarray(c.nu_max),
                  c.nu_max)
    neighbour = ref + rng.normal(scale=position_sd / 4, size=ref.shape)
    return eta0, nu0, ref, neighbour


@pytest.mark.parametrize("position_sd, velocity_sd", [(0.02, 0.01), (0.3, 0.05)])
def test_gauss_newton_agrees_with_ipopt(solvers, smoke, position_sd, velocity_sd):
    gn, ip, offset = solvers
    eta0, nu0, ref, nb = _case(smoke, offset, position_sd, velocity_sd)
    x0 = gn.initial_guess(eta0, nu0, np.tile(nu0, (smoke.controller.horizon, 1)))
    rule = (smoke.controller.trigger_tolerance_abs, smoke.controller.trigger_tolerance_rel)
    a = gn.solve_all(eta0, nu0, ref, [nb], x0)
    b = ip.solve_all(eta0, nu0, ref, [nb], x0)
    assert set(a) == set(b) == set(range(1, smoke.controller.h_max + 1))
    assert all(gn.last_status[h] == outer.BY_GAUSS_NEWTON for h in a), gn.last_status
    for h in a:
        assert a[h].ok and b[h].ok
        assert abs(a[h].cost - b[h].cost) <= GN_COST_RTOL * max(1.0, abs(b[h].cost)), h
        np.testing.assert_allclose(a[h].nu[0], b[h].nu[0], atol=GN_MOVE_ATOL)
    costs = {h: s.cost for h, s in a.items()}
    assert outer.choose_interval(costs, *rule) == outer.choose_interval(
        {h: s.cost for h, s in b.items()}, *rule)


def _meets_eq19(sol, nu_prev, c, tol=1e-7):
    assert np.all(np.abs(sol.nu) <= np.asarray(c.nu_max) + tol)
    assert np.all(np.abs(sol.dnu) <= np.asarray(c.dnu_max) + tol)
    np.testing.assert_allclose(sol.nu, nu_prev + np.cumsum(sol.dnu, axis=0), atol=tol)


def test_a_transient_ends_on_its_budget_with_a_plan_that_meets_eq19(solvers, smoke):
    # Far off and with the terminal set active, Gauss-Newton does not converge in
    # outer_iterations: its last iterate is the plan (never ipopt), inside every bound of eq. 19,
    # and it costs no less than ipopt's optimum of the same problem (it is a feasible point).
    _, ip, offset = solvers
    c = smoke.controller
    gn = outer.OuterNmpc(c, smoke.dt_s, offset, [np.zeros(5)])
    eta0, nu0, ref, nb = _case(smoke, offset, 2.0, 0.2)
    x0 = gn.initial_guess(eta0, nu0, np.tile(nu0, (c.horizon, 1)))
    a = gn.solve(1, eta0, nu0, ref, [nb], x0)
    b = ip.solve(1, eta0, nu0, ref, [nb], x0)
    assert gn.last_status[1] == outer.BY_BUDGET and gn.last_iterations == c.outer_iterations
    assert a.ok and b.ok
    _meets_eq19(a, nu0, c)
    assert b.cost * (1 - 1e-6) <= a.cost <= 1.5 * b.cost


def test_the_budget_bounds_a_triggers_iterations(smoke):
    # Every variant of a transient trigger: at most outer_iterations each, outer_budget in all
    # but for the one iteration each variant takes once the budget is spent.
    c = smoke.controller
    offset = np.asarray(smoke.follower(1).offset)
    gn = outer.OuterNmpc(c, smoke.dt_s, offset, [np.zeros(5)])
    eta0, nu0, ref, nb = _case(smoke, offset, 2.0, 0.2)
    x0 = gn.initial_guess(eta0, nu0, np.tile(nu0, (c.horizon, 1)))
    out = gn.solve_all(eta0, nu0, ref, [nb], x0)
    assert set(out) == set(range(1, c.h_max + 1))
    assert c.outer_budget <= gn.last_trigger_iterations <= c.outer_budget + c.h_max - 1
    assert all(gn.last_status[h] == outer.BY_BUDGET for h in out)
    for sol in out.values():
        _meets_eq19(sol, nu0, c)


def test_past_the_budget_stop_ends_the_search_within_the_budget(smoke):
    # controller.outer_past_budget = "stop": the same transient trigger solves H = 1 and
    # H_max on the budget and no variant after it
    c = dataclasses.replace(smoke.controller, outer_past_budget="stop")
    offset = np.asarray(smoke.follower(1).offset)
    gn = outer.OuterNmpc(c, smoke.dt_s, offset, [np.zeros(5)])
    eta0, nu0, ref, nb = _case(smoke, offset, 2.0, 0.2)
    x0 = gn.initial_guess(eta0, nu0, np.tile(nu0, (c.horizon, 1)))
    out = gn.solve_all(eta0, nu0, ref, [nb], x0)
    assert set(out) == {1, c.h_max}
    assert gn.last_trigger_iterations == c.outer_budget
    assert outer.choose_interval({h: s.cost for h, s in out.items()}, 1e-5, 0.0) in out


@pytest.mark.slow
def test_gauss_newton_and_ipopt_fly_the_same_closed_loop(smoke):
    # 30 s of smoke: the transient, where Gauss-Newton's iterations run out and it flies its
    # budget iterate while ipopt converges, and the approach to the formation. Rule (20) then
    # compares inexact costs, so the broadcasts may differ by a trigger or two (measured: 56, 51,
    # 55 against 55, 49, 54); the followers in formation by 30 s end within millimetres
    # (measured 0 and 2.7 mm apart), UUV3, still approaching 1.9 m off, within 10 % (measured
    # 1.97 against 1.86 m).
    short = scenario.with_overrides(smoke, duration_s=30.0)
    runs = {solver: inprocess.run(dataclasses.replace(short, controller=dataclasses.replace(
        short.controller, solver=solver))) for solver in outer.SOLVERS}
    gn, ip = runs["gauss-newton"]["followers"], runs["ipopt"]["followers"]
    for i in gn:
        assert abs(gn[i]["broadcasts"] - ip[i]["broadcasts"]) <= 3, i
        a, b = gn[i]["final_error_m"], ip[i]["final_error_m"]
        assert abs(a - b) <= max(5e-3, 0.1 * b), (i, a, b)
        assert gn[i]["solver_fallbacks"] == ip[i]["solver_fallbacks"] == 0
        assert ip[i]["outer_budget_hits"] == 0
    assert sum(f["outer_budget_hits"] for f in gn.values()) > 0
