"""Faults in simulated time: a hang shorter than the deadline costs nothing, every absence is
counted, scheduled and terminal faults land on exact steps, and a session can be replayed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from supervisor.reference import inprocess
from supervisor.results import summary
from tests.test_faults import _cli, _finish, _run_id, _summary, _wait_step
from tests.test_integration import RUN_TIMEOUT_S
from uuvsim import scenario, topics

#: Whole-fleet runs: the slow tier (docs/running.md "Tests").
pytestmark = pytest.mark.slow


def _long_smoke(tmp_path, name: str = "smoke-long", faults: str = "") -> str:
    """Smoke for 100 s (time to give faults from the terminal), with ``faults`` (TOML)."""
    path = tmp_path / f"{name}.toml"
    path.write_text(f'extends = "smoke"\nname = "{name}"\nduration_s = 100.0\n' + faults)
    return str(path)


def test_a_hang_shorter_than_the_deadline_costs_nothing(tmp_path, supervisors, smoke_summary):
    clean = smoke_summary
    out = tmp_path / "hang"
    p = supervisors.start(out, "--scenario", "smoke", "--no-record")   # deadline 5 s
    _wait_step(out, 60)
    pid = supervisors.children(out)["vehicle-2"]
    os.kill(pid, signal.SIGSTOP)
    time.sleep(2.0)
    os.kill(pid, signal.SIGCONT)
    status, err = _finish(p)
    assert status == 0, err[-2000:]
    s = _summary(out)
    assert s["trajectory_sha256"] == clean["trajectory_sha256"]
    assert s["followers"] == clean["followers"]
    assert all(f["silent_steps"] == 0 and f["membership"] == [] for f in s["followers"].values())


def test_a_hang_past_the_deadline_is_dropped_counted_and_rejoins(tmp_path):
    """A stop of 10 s of simulated time (SIGSTOP at t = 20 s, SIGCONT at 30 s): the ocean waits
    the deadline (3 s of wall time: see test_faults.test_stop_for_a_while_from_the_terminal),
    drops it, and it joins again after the SIGCONT; the same run as in-process, whatever the
    machine's speed."""
    path = _long_smoke(tmp_path, "smoke-stop", faults='[[faults]]\nat_s = 20.0\naction = "stop"'
                       '\ntarget = 2\n[[faults]]\nat_s = 30.0\naction = "cont"\ntarget = 2\n')
    with ThreadPoolExecutor(1) as pool:   # the in-process reference alongside
        reference = pool.submit(inprocess.run, scenario.load(path))
        s = _up(tmp_path / "stop", "--scenario", path, "--deadline", "3.0")
        ref = reference.result()
    assert s["trajectory_sha256"] == ref["trajectory_sha256"]
    assert s["followers"] == ref["followers"]
    f = s["followers"]["2"]
    assert [(e["step"], e["event"], e["cause"]) for e in f["membership"]] == [
        (100, "left", topics.HUNG), (150 + topics.JOIN_MARGIN, "joined", topics.FELL_BEHIND)]
    assert f["deadline_misses"] == 1
    assert f["silent_steps"] == 50 + topics.JOIN_MARGIN
    assert f["final_error_m"] < 0.1                           # it converged again
    assert "silent steps" in summary.table(s)


def _up(out, *args) -> dict:
    done = subprocess.run([sys.executable, "-m", "supervisor", "up", "--out", str(out),
                           "--no-record", *args], capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads((out / "summary.json").read_text())


def test_scheduled_faults_land_on_their_step(tmp_path):
    """smoke-faults (a kill, a restart, an outage) through processes, twice and at once (each
    competing with the other for the cores): one hash, the in-process run's."""
    with ThreadPoolExecutor(3) as pool:
        reference = pool.submit(inprocess.run, scenario.load("smoke-faults"))
        runs = list(pool.map(lambda n: _up(tmp_path / f"run{n}", "--scenario", "smoke-faults"),
                             (1, 2)))
        ref = reference.result()
    for s in runs:
        assert s["trajectory_sha256"] == ref["trajectory_sha256"]
        assert s["followers"] == ref["followers"]
        assert s["faults"] == ref["faults"]
    f = runs[0]["followers"]["2"]
    assert [(e["step"], e["event"], e["cause"]) for e in f["membership"]] == [
        (75, "left", topics.KILLED), (125 + topics.JOIN_MARGIN, "joined", topics.RESTARTED)]
    assert f["silent_steps"] == 125 + topics.JOIN_MARGIN - 75


def test_terminal_faults_at_a_sim_time_and_their_replay(tmp_path, supervisors):
    """``kill 2 --at 40`` and ``restart 2 --at 50`` from the terminal give the run of the same
    faults written in the scenario; ``--faults-from`` its summary replays it."""
    path = _long_smoke(tmp_path)
    written = _long_smoke(tmp_path, "written", faults='[[faults]]\nat_s = 40.0\naction = "kill"\n'
                          'target = 2\n[[faults]]\nat_s = 50.0\naction = "restart"\ntarget = 2\n')
    pool = ThreadPoolExecutor(1)    # the in-process run of the written faults, alongside
    scheduled = pool.submit(inprocess.run, scenario.load(written))
    pool.shutdown(wait=False)
    out = tmp_path / "terminal"
    # paused until the faults are scheduled: the machine's speed cannot make them late
    p = supervisors.start(out, "--scenario", path, "--no-record", "--paused")
    supervisors.children(out)
    _wait_step(out, 1)
    run = _run_id(out)
    assert "at step 200" in _cli("kill", "2", "--at", "40", "--run", run).stdout
    assert "at step 250" in _cli("restart", "2", "--at", "250steps", "--run", run).stdout
    assert "resumed" in _cli("resume", "--run", run).stdout
    _wait_step(out, 10)
    late = _cli("kill", "1", "--at", "0.2", "--run", run, check=False)
    assert late.returncode == 1 and "has passed" in late.stderr
    status, err = _finish(p)
    assert status == 0, err[-2000:]
    terminal = _summary(out)
    assert [(f["at_s"], f["action"], f["target"], f["source"]) for f in terminal["faults"]] == [
        (40.0, "kill", 2, "command"), (50.0, "restart", 2, "command")]
    assert terminal["trajectory_sha256"] == scheduled.result()["trajectory_sha256"]
    replay = _up(tmp_path / "replay", "--scenario", path, "--in-process",
                 "--faults-from", str(out / "summary.json"))
    assert replay["trajectory_sha256"] == terminal["trajectory_sha256"]
    assert replay["followers"] == terminal["followers"]


def test_faults_from_a_file_that_is_not_a_summary(tmp_path):
    bad = tmp_path / "summary.json"
    bad.write_text(json.dumps({"faults": [{"at_s": 10.0, "action": "explode", "target": 2}]}))
    done = subprocess.run([sys.executable, "-m", "supervisor", "up", "--scenario", "smoke",
                           "--in-process", "--out", str(tmp_path / "x"), "--faults-from",
                           str(bad)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert f"{bad}: faults[0].action: must be one of" in done.stderr
    assert not (tmp_path / "x").exists()
