"""series.parquet: one row per follower and step, the summary's numbers from it, and the same
file from the processes and in-process."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from supervisor.results.summary import SETTLE_S
from tests.test_integration import RUN_TIMEOUT_S

#: Whole-fleet runs: the slow tier (docs/running.md "Tests").
pytestmark = pytest.mark.slow


def _up(out, *args):
    done = subprocess.run([sys.executable, "-m", "supervisor", "up", "--out", str(out),
                           "--scenario", "smoke", "--no-record", *args],
                          capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-2000:]
    assert not (out / "run.rrd").exists()                  # --no-record records nothing
    assert "open the recording" not in done.stdout and "no recording" in done.stdout
    return json.loads((out / "summary.json").read_text()), pq.read_table(out / "series.parquet")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("series")
    return _up(tmp / "in-process", "--in-process"), _up(tmp / "processes")


def test_one_row_per_follower_and_step_and_the_leader(runs):
    (summary, table), _ = runs
    steps, ids = summary["steps"], [int(i) for i in summary["followers"]]
    assert table.num_rows == steps * (len(ids) + 1)
    rows = table.select(["step", "follower"]).to_pylist()
    assert [(r["step"], r["follower"]) for r in rows] == [
        (k, i) for k in range(steps) for i in [0, *ids]]
    leader = table.filter(pc.equal(table["follower"], 0)).to_pydict()
    assert leader["error_m"] == [None] * steps and leader["x"][0] is not None


def test_the_errors_give_back_the_summary(runs):
    (summary, table), _ = runs
    data = table.to_pydict()
    dt = summary["dt_s"]
    for i, f in summary["followers"].items():
        errs = [e for e, k, j in zip(data["error_m"], data["step"], data["follower"],
                                     strict=True) if j == int(i) and k * dt >= SETTLE_S - 1e-9]
        sq = 0.0
        for e in errs:
            sq += e * e
        assert max(errs) == f["max_error_after_30s_m"]
        assert math.sqrt(sq / len(errs)) == f["rms_error_after_30s_m"]
        triggered = [t for t, j in zip(data["triggered"], data["follower"], strict=True)
                     if j == int(i)]
        assert sum(bool(t) for t in triggered) == f["broadcasts"]
        iterations = [n for n, j in zip(data["outer_iterations"], data["follower"], strict=True)
                      if j == int(i)]
        assert sum(iterations) == f["outer_iterations"] > 0


def test_processes_and_in_process_write_the_same_file(runs):
    (_, a), (_, b) = runs
    assert a.schema == b.schema
    assert a.equals(b)
    received = a.filter(pc.greater(a["follower"], 0))["packets_received"].to_pylist()
    assert sum(received) > 0


def test_deliveries_name_their_sender_and_a_bounded_delay(runs):
    from uuvsim import scenario

    sc = scenario.load("smoke")
    (_, table), _ = runs
    rows = table.filter(pc.greater(table["follower"], 0)).to_pylist()
    delays = [d for r in rows for d in r["delay_steps"]]
    assert len(delays) == sum(r["packets_received"] for r in rows) > 0
    assert sc.channel.min_delay <= min(delays) and max(delays) <= sc.channel.t_max
    assert len(set(delays)) > 1                             # drawn, not one constant
    for r in rows:
        assert len(r["received_from"]) == r["packets_received"]
        assert set(r["received_from"]) <= {0, *sc.neighbours(r["follower"])}
