"""The summary's formation errors: the position part and the full eta error of eq. 3."""

from __future__ import annotations

import math

import numpy as np
import pytest

from supervisor.results.summary import SETTLE_S, SummaryBuilder, table


def test_the_full_eta_error_wraps_angles_and_the_position_error_ignores_them(smoke):
    b = SummaryBuilder(smoke, "in-process")
    k = int(round(SETTLE_S / smoke.dt_s))
    eta0 = np.array([10.0, 20.0, 5.0, 0.1, 3.0])
    etas = {}
    for i in smoke.follower_ids:
        eta = eta0 + np.asarray(smoke.follower(i).offset)
        eta[:3] += [0.03, 0.0, -0.04]                  # 5 cm off in position
        eta[4] += 2 * math.pi - 0.12                   # 0.12 rad off in yaw, one turn around
        etas[i] = eta
    errors = b.add_step(k, etas, eta0)
    f = b.build(1.0)["followers"]
    for i in smoke.follower_ids:
        assert errors[i] == pytest.approx(0.05)
        assert f[str(i)]["max_error_after_30s_m"] == pytest.approx(0.05)
        assert f[str(i)]["max_eta_error_after_30s"] == pytest.approx(math.hypot(0.05, 0.12))
        assert f[str(i)]["rms_eta_error_after_30s"] == pytest.approx(math.hypot(0.05, 0.12))


def test_errors_before_30s_do_not_count(smoke):
    b = SummaryBuilder(smoke, "in-process")
    eta0 = np.zeros(5)
    b.add_step(0, {i: eta0 + 1.0 for i in smoke.follower_ids}, eta0)
    f = b.build(1.0)["followers"]
    assert all(v["max_eta_error_after_30s"] is None for v in f.values())


def _run(smoke, off_m):
    """Summary of 200 steps: every follower 1 m off its slot until step 100, then ``off_m[i]``
    (m) off."""
    b = SummaryBuilder(smoke, "in-process")
    eta0 = np.zeros(5)
    for k in range(200):
        b.add_step(k, {i: eta0 + np.asarray(smoke.follower(i).offset)
                       + [1.0 if k < 100 else off_m[i], 0, 0, 0, 0]
                       for i in smoke.follower_ids}, eta0)
    return b.build(1.0)


def test_the_first_table_leads_with_what_happened(smoke):
    # every follower settles at step 100 (20 s) and ends within 0.02 m: a success, said first
    lines = table(_run(smoke, dict.fromkeys(smoke.follower_ids, 0.02))).splitlines()
    assert lines[0] == ("formation: all 3 followers settled within 0.1 m of their slots (the "
                        "last, UUV1, at 20.0 s) and ended within 0.0200 m")
    assert lines[2].split() == ["settled", "(<", "0.1", "m)", "at", "20.0", "s", "20.0", "s",
                                "20.0", "s"]
    # one that is still 0.5 m off is named, and its column says so
    off = {**dict.fromkeys(smoke.follower_ids, 0.02), 3: 0.5}
    lines = table(_run(smoke, off)).splitlines()
    assert lines[0] == ("formation: not settled after 40.0 s: UUV3 (0.50 m off); the others "
                        "within 0.1 m")
    assert lines[2].endswith("not yet")


def test_a_follower_that_has_not_settled_has_no_settle_time(smoke):
    # UUV3 is still 0.5 m off at the end: no settle time (not the run's end, which would read
    # as "settled at the last step"); the others settled at step 100 (20 s)
    f = _run(smoke, {**dict.fromkeys(smoke.follower_ids, 0.02), 3: 0.5})["followers"]
    assert f["3"]["settle_time_s"] is None
    assert f["1"]["settle_time_s"] == f["2"]["settle_time_s"] == pytest.approx(20.0)


def test_a_run_that_ended_before_its_first_step_still_has_a_summary(smoke):
    # nothing to settle: no settle time, no final error, and the file can still be written
    f = SummaryBuilder(smoke, "processes").build(0.5)["followers"]
    assert all(v["settle_time_s"] is None and v["final_error_m"] is None for v in f.values())
