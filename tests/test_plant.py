"""The ocean's plants: thrusters that saturate (a command beyond tau_max gets tau_max)."""

import numpy as np

from ocean.plant import DISTURBANCE_NU_LIMIT, FleetPlant
from uuvsim import model


def test_a_command_beyond_tau_max_is_saturated_and_counted(smoke):
    # Issue 21's attack: a finite but absurd command (1e4 N of surge, 30 times tau_max) used to
    # overflow the plant. The thrusters give tau_max, and the step says it clamped.
    plant, ref = FleetPlant(smoke), FleetPlant(smoke)
    tau_max = np.asarray(smoke.controller.tau_max)
    plant.step_one(0, 1, np.array([1e4, 0.0, -1e5, 0.0, 0.0]))
    ref.step_one(0, 1, np.array([tau_max[0], 0.0, -tau_max[2], 0.0, 0.0]))
    assert plant.plants[1].clamped
    np.testing.assert_array_equal(plant.plants[1].tau, [tau_max[0], 0, -tau_max[2], 0, 0])
    np.testing.assert_array_equal(plant.plants[1].state, ref.plants[1].state)
    for k in range(1, 50):                      # and keeps it up without overflowing
        plant.step_one(k, 1, np.full(model.DOF, 1e12))
    assert np.all(np.isfinite(plant.plants[1].state))


def test_a_command_within_bounds_is_applied_as_it_is(smoke):
    plant = FleetPlant(smoke)
    tau = 0.999 * np.asarray(smoke.controller.tau_max) * np.array([1, -1, 1, -1, 1])
    plant.step_one(0, 2, tau)
    assert not plant.plants[2].clamped
    np.testing.assert_array_equal(plant.plants[2].tau, tau)
    plant.step_one(1, 2, None)                  # silent: zero thrust, nothing clamped
    assert not plant.plants[2].clamped


def test_a_plant_held_at_tau_max_stays_finite(smoke):
    """Issue 21: eq. 42's disturbance is cubic in u; a vehicle held at tau_max surge (a member
    taken over that wins every command race) drove u past 2.3 m/s by step 10 and overflowed
    the ocean by step 15. Evaluated at nu saturated at twice nu_max, the plant settles."""
    plant = FleetPlant(smoke)
    for k in range(200):
        plant.step_one(k, 1, np.array([1e4, 0.0, 0.0, 0.0, 0.0]))
    nu = plant.plants[1].state[model.DOF:]
    assert np.all(np.isfinite(nu))
    assert nu[model.U] < DISTURBANCE_NU_LIMIT * smoke.controller.nu_max[model.U] * 1.5
