"""supervisor report: every figure and report.md from a run folder, and clear errors."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from supervisor.studies import report
from tests.test_integration import RUN_TIMEOUT_S

#: Whole-fleet runs: the slow tier (docs/running.md "Tests").
pytestmark = pytest.mark.slow


def _supervisor(*args):
    return subprocess.run([sys.executable, "-m", "supervisor", *args], capture_output=True,
                          text=True, timeout=RUN_TIMEOUT_S)


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "run"
    done = _supervisor("up", "--scenario", "smoke", "--duration", "40", "--in-process",
                       "--no-record", "--out", str(out))
    assert done.returncode == 0, done.stderr[-2000:]
    return out


def test_report_writes_every_figure_and_the_markdown(run_folder):
    done = _supervisor("report", str(run_folder))
    assert done.returncode == 0, done.stderr[-2000:]
    folder = run_folder / "report"
    for stem, _ in report.FIGURES:
        for fmt in report.FORMATS:
            assert (folder / f"{stem}.{fmt}").stat().st_size > 1000, (stem, fmt)
        with Image.open(folder / f"{stem}.png") as img:
            assert img.size[0] == int(report.WIDTH_IN * report.DPI), stem
            pixels = np.asarray(img.convert("RGB"), dtype=float)
        # not blank: more than a few colours, and some of the page is not white
        assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 20, stem
        assert (pixels.min(axis=2) < 200).mean() > 0.005, stem
    md = (folder / "report.md").read_text()
    for stem, _ in report.FIGURES:
        assert f"({stem}.png)" in md
    assert "| Self-triggered |" in md and "| Periodic (1 per step) | 200 | 200 | 200 |" in md


def test_report_table_is_the_summarys(run_folder):
    run = report.Run(run_folder)
    md = report.markdown(run)
    for i, f in run.summary["followers"].items():
        assert f"{f['max_error_after_30s_m']:.4f}" in md, i
    assert sum(len(run.rows[i]["step"]) for i in run.ids) == run.summary["steps"] * len(run.ids)
    assert len(run.delays) == run.summary["channel"]["delivered"]


def test_report_on_a_folder_that_is_not_a_run(tmp_path):
    done = _supervisor("report", str(tmp_path))
    assert done.returncode == 2
    assert "no series.parquet" in done.stderr and len(done.stderr.strip().splitlines()) == 1


def test_report_without_scenario_json_asks_for_it(run_folder, tmp_path):
    folder = tmp_path / "old"
    folder.mkdir()
    for name in ("series.parquet", "summary.json"):
        (folder / name).write_bytes((run_folder / name).read_bytes())
    done = _supervisor("report", str(folder))
    assert done.returncode == 2 and "--scenario" in done.stderr
    # what --scenario does (the figures themselves are the test above's)
    run = report.Run(folder, run_folder / "scenario.json")
    assert run.scenario == report.Run(run_folder).scenario
    assert "| Self-triggered |" in report.markdown(run)


def test_report_on_a_series_of_an_older_version_says_so(run_folder, tmp_path):
    import pyarrow.parquet as pq

    folder = tmp_path / "older"
    folder.mkdir()
    for name in ("summary.json", "scenario.json"):
        (folder / name).write_bytes((run_folder / name).read_bytes())
    table = pq.read_table(run_folder / "series.parquet")
    pq.write_table(table.drop_columns(["cost_v1", "delay_steps"]), folder / "series.parquet")
    done = _supervisor("report", str(folder))
    assert done.returncode == 2
    assert "has no cost_v1, delay_steps" in done.stderr and "older version" in done.stderr
