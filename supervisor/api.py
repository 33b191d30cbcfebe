"""The Python API, for notebooks and scripts: the calls ``python -m supervisor up`` and
``sweep`` make, with keyword arguments instead of flags.

    from supervisor import api
    r = api.run("sim2", seed=1, set={"controller.hbar": 3}, duration=60)
    r.summary.followers[1].max_error_after_30s_m
    r.series.to_pandas()          # where pandas is installed
    r.report()                    # the paper's figures (the ``report`` extra)
    table = api.sweep("smoke", set={"controller.hbar": [1.5, 3]}, seeds=[0, 1], out="runs/s")

A run writes its folder as ``supervisor up`` does (``out``, by default runs/<time>-<name>):
``scenario.json``, ``summary.json``, ``series.parquet`` and, with ``record=True``, ``run.rrd``.
Bad input raises ScenarioError (a scenario, a key or a value), SweepError (a
sweep's grid) or RunFolderError (a folder that holds something), with the message the command
line prints.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from supervisor.results.summary import Summary
from supervisor.run import launcher
from supervisor.run.launcher import RunFolderError
from supervisor.run.options import RunOptions
from supervisor.studies import report as report_mod
from supervisor.studies import sweep as sweep_mod
from supervisor.studies.sweep import SweepError
from uuvsim import scenario as scenario_mod
from uuvsim.scenario import Scenario, ScenarioError

__all__ = ["Run", "RunFolderError", "ScenarioError", "SweepError", "run", "sweep"]


@dataclass(frozen=True)
class Run:
    """A finished run: its folder, what it ran and what it left."""

    folder: Path
    scenario: Scenario
    #: summary.json, typed (supervisor.results.summary.Summary; ``.to_dict()`` gives the
    #: file's contents; docs/architecture.md section 1 lists its fields).
    summary: Summary
    #: 0: it ran to its end; 1: a process died; 130: interrupted.
    status: int

    @property
    def series(self) -> pa.Table:
        """series.parquet: one row per follower and step (supervisor.results.series)."""
        return pq.read_table(self.folder / "series.parquet")

    def report(self, out: str | Path | None = None) -> list[Path]:
        """Writes the paper's figures and Table 1 (``supervisor report``; needs matplotlib,
        the ``report`` extra) into ``out`` (default: the run folder's ``report/``); the files
        written."""
        return report_mod.write(report_mod.Run(self.folder), None if out is None else Path(out))


def run(scenario: str | Path = "smoke", *, seed: int | None = None,
        duration: float | None = None, set: dict[str, object] | None = None,  # noqa: A002
        solver: str | None = None, in_process: bool = True, record: bool = False,
        out: str | Path | None = None, deadline: float | None = None) -> Run:
    """Runs ``scenario`` (a shipped name or a TOML path) as ``supervisor up`` does: ``set``
    holds dotted scenario keys and one value each (``--set``); ``in_process=False`` starts the
    processes on loopback (``deadline``: their lockstep waits, s); ``record`` writes run.rrd."""
    sc = scenario_mod.with_overrides(scenario_mod.load(str(scenario), dict(set or {})), seed,
                                     duration, solver)
    options = RunOptions(record=record, **({} if deadline is None else {"deadline_s": deadline}))
    folder, summary, status = launcher.start(sc, None if out is None else Path(out),
                                             in_process=in_process, options=options)
    return Run(folder, sc, Summary.from_dict(summary), status)


def sweep(scenario: str | Path = "smoke", *, set: dict[str, list] | None = None,  # noqa: A002
          seeds: list[int] | None = None, duration: float | None = None,
          out: str | Path, jobs: int = 1) -> pa.Table:
    """A grid of runs as ``supervisor sweep`` does: every combination of the values in ``set``
    (dotted key -> list of values) and ``seeds``, in-process, ``jobs`` at once; the cases
    done are kept in ``out`` (run it again to resume). The sweep's table (sweep.parquet: one
    row per case)."""
    cases = sweep_mod.cases_of(str(scenario), {k: list(v) for k, v in (set or {}).items()},
                               seeds, duration)
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    records = sweep_mod.execute(cases, folder, jobs)
    return sweep_mod.write_tables(records, folder)
