"""``supervisor bench`` on a short smoke run: both modes, their numbers, the same trajectory."""

import json
import subprocess
import sys

import pytest

from supervisor.studies import bench


# The commands' runs are the slow tier (docs/running.md "Tests"); the last test is pure.
@pytest.mark.slow
def test_bench_runs_both_modes_and_writes_their_numbers(tmp_path):
    out = tmp_path / "bench"
    done = subprocess.run([sys.executable, "-m", "supervisor", "bench", "--scenario", "smoke",
                           "--duration", "10", "--out", str(out)], capture_output=True,
                          text=True, stdin=subprocess.DEVNULL, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "same trajectory: True" in done.stdout and "default solver / ipopt" in done.stdout
    for word in ("== smoke", " p99 ", " max ", "outer budget hits", "outer iterations/trigger"):
        assert word in done.stdout, word
    bench = json.loads((out / "bench.json").read_text())["smoke"]
    ip, procs = bench["in-process"]["summary"], bench["processes"]["summary"]
    assert ip["trajectory_sha256"] == procs["trajectory_sha256"]
    assert ip["outer_iterations_per_trigger"] == procs["outer_iterations_per_trigger"]
    for s in (ip, procs):
        assert s["solve_ms"]["inner_per_step"]["n"] == s["steps"] * len(s["followers"])
        outer = s["solve_ms"]["outer_per_trigger"]
        assert outer["n"] == sum(f["broadcasts"] for f in s["followers"].values())
        assert outer["median"] <= outer["p95"] <= outer["p99"] <= outer["max"]
    # Every process reported its CPU time in its last health message.
    assert set(procs["cpu_s"]) == {"ocean", "leader", "channel", "supervisor",
                                   *(f"vehicle-{i}" for i in procs["followers"])}
    assert all(v > 0 for v in procs["cpu_s"].values())
    assert bench["ratio"] > 0
    # The reference run used ipopt alone: every outer solve, and the same fleet.
    ref = bench["in-process-ipopt"]["summary"]
    assert ref["followers"].keys() == ip["followers"].keys()
    assert ref["solve_ms"]["outer_per_trigger"]["n"] > 0


@pytest.mark.slow
def test_bench_refuses_a_used_folder(tmp_path):
    (tmp_path / "keep.txt").write_text("data")
    done = subprocess.run([sys.executable, "-m", "supervisor", "bench", "--out", str(tmp_path)],
                          capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=60)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "not empty" in done.stderr
    assert (tmp_path / "keep.txt").read_text() == "data"


@pytest.mark.slow
def test_reproduce_runs_its_cases_and_writes_their_numbers(tmp_path):
    """``supervisor reproduce``, cut to 3 s per case: the table and reproduce.json."""
    out = tmp_path / "reproduce"
    done = subprocess.run([sys.executable, "-m", "supervisor", "reproduce", "--cases",
                           "sim1,no-aux", "--duration", "3", "--jobs", "2", "--out", str(out)],
                          capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads((out / "reproduce.json").read_text())
    assert [c["case"] for c in report["cases"]] == ["sim1", "no-aux"]
    for c in report["cases"]:
        assert c["summary"]["steps"] == 15 and len(c["summary"]["followers"]) == 6
        assert 0.0 <= c["saturated_share"]["all"] <= 1.0
        assert c["saturated_share"]["after_30s"] is None      # a 3 s run has no "after 30 s"
    assert "thrust saturated" in done.stdout and done.stdout.count("no-aux ") >= 6
    bad = subprocess.run([sys.executable, "-m", "supervisor", "reproduce", "--cases", "sim9",
                          "--out", str(tmp_path / "x")], capture_output=True, text=True)
    assert bad.returncode == 2 and "unknown cases ['sim9']" in bad.stderr


def test_the_transient_is_set_against_the_steady_state_in_time_and_iterations():
    def run(p95_ms, median_ms, p95_iterations, median_iterations):
        return {"in-process": {"summary": {
            "solve_ms": {"outer_per_trigger": {"p95": p95_ms, "median": median_ms}},
            "outer_iterations_per_trigger": {"p95": p95_iterations,
                                             "median": median_iterations}}}}
    results = {bench.TRANSIENT: run(8.0, 3.0, 11.0, 8.0), bench.STEADY: run(5.0, 2.0, 11.0, 4.0)}
    line = bench.transient_against_steady(results)
    assert "8.00 / 2.00 ms = 4.00" in line and "11 / 4 = 2.75" in line
    # only one of the two, or a summary from before the iterations were counted: no line
    assert bench.transient_against_steady({bench.TRANSIENT: results[bench.TRANSIENT]}) is None
    del results[bench.STEADY]["in-process"]["summary"]["outer_iterations_per_trigger"]
    assert bench.transient_against_steady(results) is None
