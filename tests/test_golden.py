"""Golden summaries: short in-process runs whose whole summary (every count, error and the
trajectory hash) must not change unless a commit means it to.

Each case runs ``python -m supervisor up --in-process --no-record`` (so the command line is
covered too) and compares its summary.json, less the fields that measure the machine
(``MACHINE_FIELDS``), with ``tests/golden/<case>.json``. A change that moves a result fails
here, naming every field that moved, old and new; a change meant to move them re-makes the
files with ``python -m pytest -m slow tests/test_golden.py --bless`` and says, in its commit,
which numbers moved and why (docs/running.md "Tests").
"""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

GOLDEN = Path(__file__).parent / "golden"
#: case -> (scenario, --duration or None for the scenario's own).
CASES: dict[str, tuple[str, float | None]] = {
    "smoke": ("smoke", None),
    "smoke-faults": ("smoke-faults", None),
    "smoke-current": ("smoke-current", None),
    "smoke-acoustic": ("smoke-acoustic", None),
    "chain-turns": ("chain-turns", None),
    "sim2-300s": ("sim2", 300.0),
}
#: Summary fields that depend on the machine's speed, not on the run's results.
MACHINE_FIELDS = ("wall_time_s", "realtime_factor", "solve_ms", "cpu_s")

def comparable(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in MACHINE_FIELDS}


def _run(case: str, out: Path) -> dict:
    name, duration = CASES[case]
    cmd = [sys.executable, "-m", "supervisor", "up", "--in-process", "--no-record",
           "--scenario", name, "--out", str(out)]
    if duration is not None:
        cmd += ["--duration", str(duration)]
    done = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True)
    assert done.returncode == 0, f"{' '.join(cmd)}:\n{done.stderr[-3000:]}"
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def summaries(tmp_path_factory) -> dict[str, dict]:
    """Every case's summary, two runs at a time (each is one process; two cores)."""
    root = tmp_path_factory.mktemp("golden")
    with ThreadPoolExecutor(2) as pool:
        futures = {case: pool.submit(_run, case, root / case) for case in CASES}
        return {case: f.result() for case, f in futures.items()}


def differences(want, got, path: str = "") -> list[str]:
    """Every leaf where ``got`` differs from ``want``: 'path: old -> new'."""
    if isinstance(want, dict) and isinstance(got, dict):
        out = []
        for key in sorted(set(want) | set(got), key=str):
            here = f"{path}.{key}" if path else str(key)
            if key not in got:
                out.append(f"{here}: {want[key]!r} -> (missing)")
            elif key not in want:
                out.append(f"{here}: (missing) -> {got[key]!r}")
            else:
                out += differences(want[key], got[key], here)
        return out
    if isinstance(want, list) and isinstance(got, list) and len(want) == len(got):
        return [d for i, (a, b) in enumerate(zip(want, got, strict=True))
                for d in differences(a, b, f"{path}[{i}]")]
    return [] if want == got else [f"{path}: {want!r} -> {got!r}"]


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_summary_is_the_golden_one(case, summaries, request):
    got = comparable(summaries[case])
    path = GOLDEN / f"{case}.json"
    if request.config.getoption("--bless"):
        name, duration = CASES[case]
        path.write_text(json.dumps({"scenario": name, "duration_s": duration, "summary": got},
                                   indent=1, sort_keys=True) + "\n")
        return
    assert path.exists(), (f"{path} is missing: make it with pytest --bless "
                           f"(docs/running.md 'Tests')")
    want = json.loads(path.read_text())["summary"]
    moved = differences(want, got)
    assert not moved, (f"{case}: {len(moved)} field(s) moved from {path.name} (if meant, "
                       "re-bless with pytest --bless and say why in the commit):\n"
                       + "\n".join(moved[:60]))


def test_differences_names_what_moved():
    want = {"a": 1, "b": {"c": [1.0, 2.0]}, "h": "x"}
    got = {"a": 1, "b": {"c": [1.0, 2.5]}, "h": "y", "new": 3}
    assert differences(want, want) == []
    assert differences(want, got) == ["b.c[1]: 2.0 -> 2.5", "h: 'x' -> 'y'",
                                      "new: (missing) -> 3"]
