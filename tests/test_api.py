"""supervisor.api: the README's example runs as written, and the calls give what the command
line gives."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from supervisor import api

README = Path(__file__).resolve().parents[1] / "README.md"


def _example() -> str:
    text = README.read_text("utf-8")
    found = re.search(r"<!-- api-example -->\n```python\n(.*?)```", text, re.S)
    assert found, "README: no API example after <!-- api-example -->"
    return found.group(1)


def test_the_readme_example_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)                     # its runs/ folder is the test's
    namespace: dict = {}
    exec(compile(_example(), "README.md (api example)", "exec"), namespace)
    r, t = namespace["r"], namespace["t"]
    # one row per step for the leader (follower 0) and each of the three followers
    assert r.status == 0 and r.series.num_rows == namespace["steps"] == 4 * 100
    assert json.loads((r.folder / "summary.json").read_text()) == r.summary.to_dict()
    assert t.num_rows == 4 and sorted(t["seed"].to_pylist()) == [0, 0, 1, 1]
    assert str(r.folder) in capsys.readouterr().out


def test_a_run_is_the_command_lines_run(tmp_path):
    r = api.run("smoke", duration=4, out=tmp_path / "a")
    assert r.summary.steps == 20 and r.summary.mode == "in-process"
    assert sorted(r.summary.followers) == [1, 2, 3]
    assert r.scenario.seed == 0 and (tmp_path / "a" / "scenario.json").is_file()
    # bad input: the command line's errors and messages, nothing overwritten
    with pytest.raises(api.RunFolderError, match="not empty"):
        api.run("smoke", duration=4, out=tmp_path / "a")
    with pytest.raises(api.ScenarioError, match="expected a number"):
        api.run("smoke", set={"controller.hbar": "x"})
    with pytest.raises(api.SweepError, match="use --seeds"):
        api.sweep("smoke", set={"seed": [1, 2]}, out=tmp_path / "s")


def test_a_summary_reads_back_as_it_was_written(tmp_path):
    from supervisor.results import summary as summary_mod

    r = api.run("smoke-faults", duration=30, out=tmp_path / "f")
    assert summary_mod.read(r.folder) == r.summary
    assert r.summary.followers[2].restarts == 1 and r.summary.followers[2].membership
    # a summary of a version before the outer iterations were counted reads without them
    old = r.summary.to_dict()
    del old["outer_iterations_per_trigger"]
    for f in old["followers"].values():
        del f["outer_iterations"]
    read = summary_mod.Summary.from_dict(old)
    assert read.outer_iterations_per_trigger is None and read.followers[1].outer_iterations == 0
    assert r.summary.outer_iterations_per_trigger["n"] > 0
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "summary.json").write_text('{"followers": 3}')
    with pytest.raises(summary_mod.SummaryError, match="not a run summary"):
        summary_mod.read(tmp_path / "bad")
