"""Shared fixtures: scenarios, and process cleanup by PID for the integration tests."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from supervisor.reference import inprocess
from uuvsim import access, bus, scenario, topics


def pytest_addoption(parser):
    parser.addoption("--bless", action="store_true",
                     help="re-make tests/golden/*.json from this run (tests/test_golden.py)")


@pytest.fixture(scope="session")
def smoke():
    return scenario.load("smoke")


@pytest.fixture(scope="session")
def smoke_summary(smoke):
    """The in-process run of smoke (its summary), the reference of several tests: read it,
    never change it."""
    return inprocess.run(smoke)


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # A zombie is dead for our purposes.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


class Supervisors:
    """Starts ``python -m supervisor up`` runs and always ends them and their children."""

    def __init__(self):
        self.started: list[tuple[subprocess.Popen, Path]] = []

    def start(self, out: Path, *args: str) -> subprocess.Popen:
        cmd = [sys.executable, "-m", "supervisor", "up", "--out", str(out), *args]
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             stdin=subprocess.DEVNULL, text=True)
        self.started.append((p, out))
        return p

    @staticmethod
    def children(out: Path, timeout_s: float = 60.0) -> dict[str, int]:
        """Waits for processes.json and returns the child PIDs by name."""
        path = out / "processes.json"
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if path.exists():
                return json.loads(path.read_text())["children"]
            time.sleep(0.1)
        raise TimeoutError(f"{path} never appeared")

    def cleanup(self) -> None:
        for p, out in self.started:
            if p.poll() is None:
                p.send_signal(signal.SIGKILL)
                p.wait()
            pids = []
            with contextlib.suppress(OSError, ValueError, KeyError):
                pids = list(json.loads((out / "processes.json").read_text())["children"].values())
            for pid in pids:
                if pid_alive(pid):
                    os.kill(pid, signal.SIGKILL)


@pytest.fixture
def supervisors():
    s = Supervisors()
    try:
        yield s
    finally:
        s.cleanup()


def wait_step(out: Path, step: int, timeout_s: float = 120.0) -> int:
    """Polls the supervisor until the run has passed ``step``, one short session per look (a
    session held for seconds would be reported as foreign)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if (out / "processes.json").exists():
            info = json.loads((out / "processes.json").read_text())
            login = Path(info["credentials"]) / f"{access.CLI}.json"
            with bus.Bus(info["endpoint"], info["run"], "supervisor", 1, login) as b:
                reply = b.ask(topics.SUPERVISOR_QUERY, "action=status", timeout_s=2.0)
            if reply is not None and json.loads(reply)["step"] >= step:
                return json.loads(reply)["step"]
        time.sleep(0.3)
    raise TimeoutError(f"the run did not reach step {step}")
