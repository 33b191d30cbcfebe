"""The in-process reference runner on the smoke scenario: the controller really converges."""

import dataclasses

import numpy as np
import pytest

from supervisor.reference import inprocess
from uuvsim import scenario


def test_smoke_converges(smoke_summary, smoke):
    assert smoke_summary["steps"] == smoke.steps
    for i, f in smoke_summary["followers"].items():
        assert f["solver_fallbacks"] == 0, (i, f)
        # A run is a pure function of (scenario, seed), so these bounds do not depend on the
        # machine. Measured: final errors 0.012-0.015 m; the bound is the paper's 0.07 m of
        # Fig. 15 with room left.
        assert f["final_error_m"] < 0.05, (i, f)
        if 0 in smoke.neighbours(int(i)):
            # Hears the leader: in formation by 30 s, as in the paper (Fig. 15: < 0.07 m).
            assert f["max_error_after_30s_m"] < 0.07, (i, f)
        else:
            # Hears a follower only: its reference is that follower's (still converging)
            # prediction, so it settles later (measured 36.0 s, against 20-24 s for the others).
            # 45 s: the paper's 30 s (Fig. 15) and half again for the extra hop; a stated bound
            # with room, not a derivation.
            assert f["settle_time_s"] < 45.0, (i, f)


def test_self_triggering_saves_broadcasts(smoke_summary, smoke):
    floor = smoke.steps // smoke.controller.h_max
    for f in smoke_summary["followers"].values():
        assert floor <= f["broadcasts"] < 0.5 * smoke.steps


def test_the_outer_iterations_per_trigger_are_counted_and_bounded(smoke_summary, smoke):
    # Every trigger is a broadcast and takes at least one iteration; the budget bounds a
    # trigger's iterations (each variant past it takes one: vehicle.outer.OuterNmpc.solve_all).
    c = smoke.controller
    per_trigger = smoke_summary["outer_iterations_per_trigger"]
    followers = smoke_summary["followers"].values()
    assert per_trigger["n"] == sum(f["broadcasts"] for f in followers)
    assert sum(f["outer_iterations"] for f in followers) >= per_trigger["n"]
    assert 1 <= per_trigger["median"] <= per_trigger["p95"] <= per_trigger["max"]
    assert per_trigger["max"] <= c.outer_budget + c.h_max - 1


def test_periodic_baseline_broadcasts_every_step(smoke):
    short = scenario.with_overrides(smoke, duration_s=10.0)
    periodic = dataclasses.replace(short, controller=dataclasses.replace(
        short.controller, trigger="periodic"))
    triggered = {i: [] for i in short.follower_ids}

    def on_step(rec):
        for i, out in rec.outputs.items():
            triggered[i].append(out.triggered)

    result = inprocess.run(periodic, on_step)
    # Until the first packet with the leader's reference arrives there is nothing to plan on;
    # from then on every step broadcasts.
    for i, flags in triggered.items():
        first = flags.index(True)
        assert 1 <= first <= 2 * short.channel.t_max
        assert all(flags[first:])
        assert result["followers"][str(i)]["broadcasts"] == short.steps - first


def test_runs_are_pure_functions_of_scenario_and_seed(smoke):
    short = scenario.with_overrides(smoke, duration_s=8.0)
    a = inprocess.run(short)["trajectory_sha256"]
    b = inprocess.run(short)["trajectory_sha256"]
    c = inprocess.run(scenario.with_overrides(short, seed=1))["trajectory_sha256"]
    assert a == b != c


@pytest.mark.parametrize("policy", ["zero", "hold"])
def test_a_killed_vehicle_gets_the_silent_thrust_policy(smoke, policy):
    """plant.silent_thrust: after a kill the plant's thrust is zero, or the last command held."""
    sc = scenario.load("smoke", {"plant.silent_thrust": policy,
                                 "duration_s": 8.0})
    sc = scenario.with_faults(sc, [{"at_s": 5.0, "action": "kill", "target": 2}], "test")
    kill_step = int(round(5.0 / sc.dt_s))
    taus = {}

    def on_step(rec):
        taus[rec.k] = rec.truth[2][2].copy()         # the thrust applied over step k

    inprocess.run(sc, on_step)
    last = taus[kill_step - 1]
    assert np.abs(last).max() > 1.0                     # it was pushing when it died
    for k in range(kill_step, sc.steps):
        expected = last if policy == "hold" else np.zeros(5)
        np.testing.assert_array_equal(taus[k], expected)
