"""Loopback integration: the real processes of a run, against the in-process reference.

Each run gets its own folder, run namespace and router port; every process started is ended by
PID when the test finishes (conftest.Supervisors), even when it fails.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
from rerun.chunk import RrdReader

from tests.conftest import pid_alive, wait_step

#: Whole-fleet runs: the slow tier (docs/running.md "Tests").
pytestmark = pytest.mark.slow

RUN_TIMEOUT_S = 240
#: Fields that must be equal between a multi-process run and the in-process reference.
SAME = ("schema", "scenario", "seed", "steps", "dt_s", "followers", "channel",
        "trajectory_sha256", "outer_iterations_per_trigger")


def _up(tmp_path, name, *args):
    out = tmp_path / name
    cmd = [sys.executable, "-m", "supervisor", "up", "--out", str(out), *args]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    return done, out


@pytest.fixture(scope="module")
def smoke_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("smoke")
    with ThreadPoolExecutor(2) as pool:   # the two runs at once
        runs = pool.submit(_up, tmp, "processes", "--scenario", "smoke")
        ref, ref_out = _up(tmp, "in-process", "--scenario", "smoke", "--in-process")
        procs, out = runs.result()
    return procs, out, ref, ref_out


def test_processes_match_the_in_process_reference(smoke_runs):
    procs, out, ref, ref_out = smoke_runs
    assert procs.returncode == 0, procs.stderr[-3000:]
    assert ref.returncode == 0, ref.stderr[-3000:]
    a = json.loads((out / "summary.json").read_text())
    b = json.loads((ref_out / "summary.json").read_text())
    assert (a["mode"], b["mode"]) == ("processes", "in-process")
    assert {k: a[k] for k in SAME} == {k: b[k] for k in SAME}
    assert "Self-triggered" in procs.stdout            # the Table-1 printout
    assert "Periodic (1 per step)" in procs.stdout
    for role in ("ocean", "leader", "channel", "vehicle-1", "vehicle-2", "vehicle-3"):
        assert (out / f"{role}.log").exists()


def test_recording_holds_entities_timelines_and_blueprint(smoke_runs):
    _, out, _, _ = smoke_runs
    reader = RrdReader(str(out / "run.rrd"))
    assert [r.application_id for r in reader.recordings()] == ["uuv-formation"]
    assert len(reader.blueprints()) == 1
    entities = {c.entity_path for c in reader.stream().to_chunks()}
    for i in (1, 2, 3):
        for e in (f"/world/uuv{i}", f"/world/uuv{i}/slot", f"/world/uuv{i}/path",
                  f"/plots/error/uuv{i}", f"/plots/interval/uuv{i}", f"/plots/trigger/uuv{i}",
                  f"/plots/uuv{i}/eta", f"/plots/uuv{i}/nu", f"/plots/uuv{i}/tau",
                  f"/plots/uuv{i}/disturbance/estimate", f"/plots/uuv{i}/disturbance/true"):
            assert e in entities, e
    assert {"/world/leader", "/world/leader/path", "/plots/channel/delay"} <= entities
    chunks = reader.stream().filter(content="/plots/error/uuv1", is_static=False).to_chunks()
    assert {"step", "sim_time"} <= set(chunks[0].timeline_names)
    rows = sum(c.num_rows for c in chunks)
    assert rows == 300


def test_sigint_leaves_a_readable_recording_and_no_child(tmp_path, supervisors):
    out = tmp_path / "interrupted"
    # On the wall clock (--realtime), so that the run cannot be over before the interrupt on a
    # fast machine: 300 steps take 15 s at --speed 4 on any machine, step 40 comes after 2 s.
    p = supervisors.start(out, "--scenario", "smoke", "--realtime", "--speed", "4")
    children = supervisors.children(out)
    wait_step(out, 40)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert 0 < summary["steps"] < 300
    reader = RrdReader(str(out / "run.rrd"))
    assert any(c.entity_path == "/plots/error/uuv1" for c in reader.stream().to_chunks())
    time.sleep(0.5)
    assert [n for n, pid in children.items() if pid_alive(pid)] == []


def test_two_runs_at_once_do_not_see_each_other(tmp_path, supervisors):
    runs = {seed: supervisors.start(tmp_path / f"seed{seed}", "--scenario", "smoke",
                                    "--duration", "8", "--seed", str(seed))
            for seed in (3, 4)}
    for p in runs.values():
        _, err = p.communicate(timeout=RUN_TIMEOUT_S)
        assert p.returncode == 0, err[-2000:]
    for seed in runs:
        ref, ref_out = _up(tmp_path, f"ref{seed}", "--scenario", "smoke", "--duration", "8",
                           "--seed", str(seed), "--in-process", "--no-record")
        assert ref.returncode == 0
        a = json.loads((tmp_path / f"seed{seed}" / "summary.json").read_text())
        b = json.loads((ref_out / "summary.json").read_text())
        assert a["rejected_messages"]["total"] == 0
        assert a["trajectory_sha256"] == b["trajectory_sha256"]
        assert a["followers"] == b["followers"]


def test_realtime_ticks_on_the_wall_clock(tmp_path):
    """``--realtime --speed 1.5``: 12 s of simulated time take at least 8 s of wall time,
    however fast the machine (in lockstep, start-up included, they take about 4.5 s here)."""
    start = time.monotonic()
    done, out = _up(tmp_path, "realtime", "--scenario", "smoke", "--duration", "12",
                    "--realtime", "--speed", "1.5", "--no-record")
    elapsed = time.monotonic() - start
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 60 and summary["mode"] == "processes"
    assert elapsed >= 12 / 1.5
    assert all(f["broadcasts"] > 0 for f in summary["followers"].values())


def test_bad_arguments_exit_2_with_one_line(tmp_path):
    for args in (["--scenario", "atlantis"], ["--duration", "-3"], ["--seed", "x"],
                 ["--paused", "--in-process"], ["--set", "controller.hbar=1,2"],
                 ["--set", "channel.min_delay=0"]):
        done, _ = _up(tmp_path, "bad", *args)
        assert done.returncode == 2
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and "error:" in lines[0], done.stderr
        assert not (tmp_path / "bad").exists()            # refused before anything was made
