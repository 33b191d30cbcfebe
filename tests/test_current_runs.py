"""Ocean currents through the real processes: the same run as in-process, and a killed vehicle
that drifts with the water, as the recording shows it."""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from rerun.chunk import RrdReader

from supervisor.results.recording import CURRENT_ARROW_S
from tests.test_integration import RUN_TIMEOUT_S, SAME

#: Whole-fleet runs: the slow tier (docs/running.md "Tests").
pytestmark = pytest.mark.slow

KILLED_AT_S = 30.0


def _up(out, *args):
    done = subprocess.run([sys.executable, "-m", "supervisor", "up", "--out", str(out), *args],
                          capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


def _column(reader: RrdReader, entity: str, column: str) -> dict[int, np.ndarray]:
    out = {}
    for c in reader.stream().filter(content=entity, is_static=False).to_chunks():
        batch = c.to_record_batch()
        for step, value in zip(batch.column("step").to_pylist(),
                               batch.column(column).to_pylist(), strict=True):
            out[step] = np.asarray(value[0], dtype=float)
    return out


def test_smoke_current_through_processes_equals_in_process(tmp_path):
    with ThreadPoolExecutor(2) as pool:   # the two runs at once
        runs = pool.submit(_up, tmp_path / "processes", "--scenario", "smoke-current",
                           "--no-record")
        b = _up(tmp_path / "in-process", "--scenario", "smoke-current", "--in-process",
                "--no-record")
        a = runs.result()
    assert {k: a[k] for k in (*SAME, "ocean")} == {k: b[k] for k in (*SAME, "ocean")}
    assert [c["kind"] for c in a["ocean"]["currents"]] == ["gauss-markov", "vortex"]
    assert 0.2 < a["ocean"]["speed_m_s"]["mean"] < a["ocean"]["speed_m_s"]["max"] < 0.6
    # the observer takes the current for a disturbance and the formation holds
    assert max(f["final_error_m"] for f in a["followers"].values()) < 0.1


def test_a_killed_vehicle_drifts_with_the_current(tmp_path):
    scenario = tmp_path / "kill.toml"
    # without eq. 42's force, which would push the drifting vehicle through the water
    scenario.write_text(f'extends = "smoke-current"\nname = "smoke-current-kill"\n'
                        f'[plant]\ndisturbance = "none"\n'
                        f'[[faults]]\nat_s = {KILLED_AT_S}\naction = "kill"\ntarget = 2\n')
    out = tmp_path / "kill"
    summary = _up(out, "--scenario", str(scenario))
    reader = RrdReader(str(out / "run.rrd"))
    position = _column(reader, "/world/uuv2", "Points3D:positions")
    current = _column(reader, "/world/uuv2/current", "Arrows3D:vectors")
    dt = summary["dt_s"]
    killed = next(f["step"] for f in summary["faults"] if f["action"] == "kill")
    # five damping time constants (m / d ~ 3 s) after the kill, it moves with the water
    steps = [k for k in sorted(position) if k > killed + 75 and k + 1 in position]
    assert len(steps) > 50
    for k in steps:
        ground = (position[k + 1] - position[k]) / dt
        assert np.linalg.norm(ground - current[k] / CURRENT_ARROW_S) < 0.02, k
    # while vehicle 1, alive, holds its slot against the same water
    assert summary["followers"]["1"]["final_error_m"] < 0.1
    assert summary["followers"]["2"]["final_error_m"] > 1.0
