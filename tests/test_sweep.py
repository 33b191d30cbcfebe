"""supervisor sweep: a grid of cases equal to single runs, resumable, with clear errors, and the
same rows from a Dask cluster on loopback."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from supervisor.studies import sweep
from tests.test_integration import RUN_TIMEOUT_S
from uuvsim import threads

#: Whole-fleet runs: the slow tier (docs/running.md "Tests").
pytestmark = pytest.mark.slow

#: Long enough for errors after 30 s to exist (summary.SETTLE_S), short enough for the suite.
DURATION = "32"
GRID = ["--scenario", "smoke", "--set", "controller.hbar=1.5,3", "--seeds", "0-1",
        "--duration", DURATION]
#: What a case's numbers are compared on (wall time is the machine's).
SAME = ("broadcasts_uuv1", "broadcasts_uuv2", "broadcasts_uuv3", "max_error_m", "rms_error_m",
        "settle_time_s", "trajectory_sha256")


def _supervisor(*args):
    return subprocess.run([sys.executable, "-m", "supervisor", *args], capture_output=True,
                          text=True, timeout=3 * RUN_TIMEOUT_S)


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "grid"
    done = _supervisor("sweep", *GRID, "--jobs", "2", "--out", str(out))
    assert done.returncode == 0, done.stderr[-2000:]
    return out, pq.read_table(out / "sweep.parquet").to_pylist()


def test_the_grid_is_every_combination(swept):
    out, rows = swept
    assert [(r["controller.hbar"], r["seed"]) for r in rows] == [
        (1.5, 0), (1.5, 1), (3.0, 0), (3.0, 1)]
    assert (out / "sweep.csv").read_text().count("\n") == 5
    assert (out / "pareto.png").stat().st_size > 1000
    assert not (out / "airtime.png").exists()       # the paper's channel has no medium
    assert {r["airtime_use"] for r in rows} == {None}
    assert {r["lost_link_steps"] for r in rows} == {0}
    assert len({r["trajectory_sha256"] for r in rows}) == 4      # four different runs


def test_each_row_equals_a_single_run(swept, tmp_path):
    _, rows = swept
    folders = [tmp_path / f"{r['controller.hbar']}-{r['seed']}" for r in rows]
    # the four single runs at once (each is one process; the machine has two cores)
    runs = [subprocess.Popen([sys.executable, "-m", "supervisor", "up", "--scenario", "smoke",
                              "--in-process", "--no-record", "--duration", DURATION,
                              "--seed", str(r["seed"]),
                              "--set", f"controller.hbar={r['controller.hbar']}",
                              "--out", str(folder)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            for r, folder in zip(rows, folders, strict=True)]
    try:
        errors = [p.communicate(timeout=3 * RUN_TIMEOUT_S)[1] for p in runs]
    finally:
        for p in runs:               # ours, by PID, should a wait have failed
            if p.poll() is None:
                p.kill()
    for r, folder, p, err in zip(rows, folders, runs, errors, strict=True):
        assert p.returncode == 0, err[-2000:]
        single = sweep.row({"id": "", "params": {}, "seed": r["seed"], "scenario_name": "smoke",
                            "wall_s": 0.0,
                            "summary": json.loads((folder / "summary.json").read_text())})
        assert {k: single[k] for k in SAME} == {k: r[k] for k in SAME}


def test_a_second_call_runs_nothing(swept):
    out, rows = swept
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "cases").iterdir()}
    done = _supervisor("sweep", *GRID, "--out", str(out))
    assert done.returncode == 0, done.stderr[-2000:]
    assert "nothing to run" in done.stderr
    assert {p.name: p.stat().st_mtime_ns for p in (out / "cases").iterdir()} == stamps
    assert pq.read_table(out / "sweep.parquet").to_pylist() == rows


@pytest.mark.parametrize(("args", "message"), [
    (["--set", "controller.hbarr=1,2"], "--set: controller.hbarr: unknown key"),
    (["--set", "controller.hbar=1.5,two"], "--set: controller.hbar: expected a number"),
    (["--set", "controller.hbar=0.5"], "--set: controller.hbar: must be >= 1"),
    (["--set", "controller.hbar"], "expected KEY=VALUE"),
    (["--seeds", "4-1"], "--seeds 4-1"),
])
def test_bad_input_is_one_error_line(args, message, tmp_path):
    done = _supervisor("sweep", "--out", str(tmp_path / "bad"), *args)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], done.stderr
    assert not (tmp_path / "bad").exists()                  # nothing was started or written


def test_seeds_and_pareto_front():
    assert sweep.parse_seeds("0-2,7,1") == [0, 1, 2, 7]
    points = [(10.0, 0.5), (5.0, 1.0), (20.0, 0.1), (12.0, 0.6), (5.0, 2.0)]
    assert sweep.pareto_front(points) == [1, 0, 2]


@pytest.fixture
def dask_cluster():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None, env={v: "1" for v in threads.THREAD_VARIABLES})
    pids = []
    try:
        with distributed.Client(cluster) as client:
            pids = list(client.run(os.getpid).values())
        yield cluster.scheduler_address
    finally:
        cluster.close()
        for pid in pids:                       # the workers, should close() have left one
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def test_a_dask_cluster_gives_the_same_rows(swept, dask_cluster, tmp_path):
    _, rows = swept
    assert dask_cluster.startswith("tcp://127.0.0.1:")
    out = tmp_path / "on-dask"
    grid = [*GRID[:GRID.index("--seeds")], "--seeds", "0", "--duration", DURATION]
    done = _supervisor("sweep", *grid, "--cluster", dask_cluster, "--out", str(out))
    assert done.returncode == 0, done.stderr[-2000:]
    theirs = pq.read_table(out / "sweep.parquet").to_pylist()
    keys = ("controller.hbar", "seed", *SAME)
    assert len(theirs) == 2
    assert [{k: r[k] for k in keys} for r in theirs] == [
        {k: r[k] for k in keys} for r in rows if r["seed"] == 0]


def test_an_unreachable_cluster_is_a_clear_error(tmp_path):
    done = _supervisor("sweep", "--duration", "1", "--cluster", "tcp://127.0.0.1:1",
                       "--out", str(tmp_path / "x"))
    assert done.returncode == 2 and "cannot reach the scheduler" in done.stderr


def test_the_airtime_figure_plots_max_error_against_airtime_use(tmp_path):
    table = pa.table({"max_error_m": [0.02, 0.5, None, 0.03], "airtime_use": [0.7, 0.4, 0.5, None],
                      "steps": [7500] * 4, "scenario": ["sim2-acoustic"] * 4,
                      "channel.acoustic.mac": ["reservation", "aloha", "tdma", "csma"]})
    name, x, label = sweep.FIGURES[1]
    written = sweep.plot(table, ["channel.acoustic.mac"], tmp_path, name, x, label)
    assert [p.name for p in written] == ["airtime.png", "airtime.svg"]
    assert "airtime use" in (tmp_path / "airtime.svg").read_text()
    # a case with no airtime (or no error) is left out; with none at all, no figure
    assert sweep.plot(table.slice(2, 1), ["channel.acoustic.mac"], tmp_path / "none", name, x,
                      label) == []


def test_a_row_has_the_outer_solve_iterations_and_budget_hits_of_its_summary():
    solve = {"outer_per_trigger": {"median": 2.5, "p95": 7.0, "p99": 9.0, "max": 12.0, "n": 40},
             "inner_per_step": None}
    followers = {str(i): {"broadcasts": 10, "max_error_after_30s_m": 0.1,
                          "rms_error_after_30s_m": 0.05, "settle_time_s": 20.0,
                          "solver_fallbacks": 0, "outer_budget_hits": i} for i in (1, 2)}
    iterations = {"median": 4.0, "p95": 11.0, "p99": 11.0, "max": 12.0, "n": 40}
    summary = {"steps": 10, "followers": followers, "solve_ms": solve, "trajectory_sha256": "",
               "channel": {"sent": 0}, "outer_iterations_per_trigger": iterations}
    r = sweep.row({"id": "x", "params": {}, "seed": 0, "scenario_name": "smoke", "wall_s": 1.0,
                   "summary": summary})
    assert (r["outer_median_ms"], r["outer_p95_ms"], r["outer_max_ms"]) == (2.5, 7.0, 12.0)
    assert (r["outer_iterations_median"], r["outer_iterations_p95"],
            r["outer_iterations_max"]) == (4.0, 11.0, 12.0)
    assert r["outer_budget_hits"] == 3
    # a summary from before the iterations were counted has none
    del summary["outer_iterations_per_trigger"]
    r = sweep.row({"id": "x", "params": {}, "seed": 0, "scenario_name": "smoke", "wall_s": 1.0,
                   "summary": summary})
    assert r["outer_iterations_p95"] is None
    # a run without a trigger (or a summary from before solve_ms) has no solve figures
    r = sweep.row({"id": "x", "params": {}, "seed": 0, "scenario_name": "smoke", "wall_s": 1.0,
                   "summary": {**summary, "solve_ms": {"outer_per_trigger": None}}})
    assert r["outer_p95_ms"] is None
