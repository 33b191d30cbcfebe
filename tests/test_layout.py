"""The layout's rules (docs/architecture.md, "Layout"): the import rule, checked by
import-linter from the contract in ``.importlinter``."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("supervisor", "vehicle", "leader", "channel", "ocean", "uuvsim")
#: import-linter on the packages found first on the path (its own process: the graph is built
#: from the files).
LINT = ("import sys; from importlinter.cli import lint_imports; "
        "sys.exit(lint_imports(config_filename=sys.argv[1], no_cache=True, no_logo=True))")


def _lint(where: Path) -> subprocess.CompletedProcess:
    pytest.importorskip("importlinter")
    env = {**os.environ, "PYTHONPATH": str(where)}
    return subprocess.run([sys.executable, "-c", LINT, str(ROOT / ".importlinter")], cwd=where,
                          env=env, capture_output=True, text=True, timeout=120)


def test_the_import_rule_holds():
    run = _lint(ROOT)
    assert run.returncode == 0, run.stdout + run.stderr


def test_a_layer_that_imports_upwards_breaks_the_contract(tmp_path):
    """The check can fail: the same contract over a copy where uuvsim imports a process
    package."""
    for name in PACKAGES:
        shutil.copytree(ROOT / name, tmp_path / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.toml"))
    (tmp_path / "uuvsim" / "upwards.py").write_text("from vehicle import controller\n")
    run = _lint(tmp_path)
    assert run.returncode != 0
    assert "uuvsim.upwards -> vehicle.controller" in run.stdout


#: A run of ``supervisor up`` in this process, then whether rerun was imported by it.
_UP_THEN_RERUN = ("import sys; from supervisor.run import cli\n"
                  "try:\n    cli.main(['up', '--in-process', '--duration', '0.4', *sys.argv[1:]])\n"
                  "except SystemExit as done:\n    assert done.code == 0, done.code\n"
                  "print('rerun' in sys.modules)")


@pytest.mark.parametrize("record", [False, True])
def test_only_a_run_that_records_imports_rerun(tmp_path, record):
    """rerun's import costs about 0.45 s of CPU (supervisor.run.launcher._recorder), which a
    run with --no-record (most tests, most sweeps) does not pay; one that records does."""
    args = ["--out", str(tmp_path / "run")] + ([] if record else ["--no-record"])
    done = subprocess.run([sys.executable, "-c", _UP_THEN_RERUN, *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == str(record)
    assert (tmp_path / "run" / "run.rrd").exists() == record
