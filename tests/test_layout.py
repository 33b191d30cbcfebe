"""The layout's rules (docs/architecture.md, "Layout"): the import rule, checked by
import-linter from the contract in ``.importlinter``; and what a supervisor imports at its
start (rerun only for a run that records, the controllers only for an in-process run)."""

from __future__ import annotations

import json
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


#: A run of ``supervisor up`` in this process, then which of rerun and casadi it imported.
_UP_THEN_MODULES = ("import json, sys; from supervisor.run import cli\n"
                    "try:\n    cli.main(['up', '--duration', '0.4', *sys.argv[1:]])\n"
                    "except SystemExit as done:\n    assert done.code == 0, done.code\n"
                    "print(json.dumps({m: m in sys.modules for m in ('rerun', 'casadi')}))")


def _up_then_modules(supervisors, out: Path, *args: str) -> dict[str, bool]:
    p = subprocess.Popen([sys.executable, "-c", _UP_THEN_MODULES, "--out", str(out), *args],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    supervisors.started.append((p, out))     # its children are ended by PID if it fails
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 0, stderr[-2000:]
    return json.loads(stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("record", [False, True])
def test_only_a_run_that_records_imports_rerun(tmp_path, supervisors, record):
    """rerun's import costs about 0.45 s of CPU (supervisor.run.launcher._recorder), which a
    run with --no-record (most tests, most sweeps) does not pay; one that records does."""
    out = tmp_path / "run"
    imported = _up_then_modules(supervisors, out, "--in-process",
                                *([] if record else ["--no-record"]))
    assert imported["rerun"] == record
    assert (out / "run.rrd").exists() == record


@pytest.mark.slow
def test_the_supervisor_of_a_run_through_the_processes_imports_no_controller(tmp_path,
                                                                             supervisors):
    """Through the processes the controllers (and casadi) are the vehicles': the supervisor,
    whose start every child waits for, does not import them."""
    imported = _up_then_modules(supervisors, tmp_path / "run", "--no-record")
    assert imported == {"rerun": False, "casadi": False}
