"""One thread per process: a run's result does not depend on the machine's thread settings."""

import json
import os
import subprocess
import sys

import pytest

from uuvsim import threads

#: Whole-fleet runs: the slow tier (docs/running.md "Tests").
pytestmark = pytest.mark.slow


def test_importing_uuvsim_pins_every_library_to_one_thread():
    for name in threads.THREAD_VARIABLES:
        assert os.environ[name] == "1", name


def _smoke_hash(tmp_path, thread_count: int) -> str:
    out = tmp_path / f"threads-{thread_count}"
    env = {**os.environ, "OPENBLAS_NUM_THREADS": str(thread_count),
           "OMP_NUM_THREADS": str(thread_count)}
    subprocess.run([sys.executable, "-m", "supervisor", "up", "--in-process", "--no-record",
                    "--duration", "20", "--out", str(out)], env=env, check=True,
                   stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, timeout=600)
    return json.loads((out / "summary.json").read_text())["trajectory_sha256"]


def test_trajectory_hash_is_the_same_under_two_threads_and_one(tmp_path):
    # Without the pin, 20 s of smoke already gave different hashes under 2 and 1 threads.
    assert _smoke_hash(tmp_path, 2) == _smoke_hash(tmp_path, 1)


def _zenoh_runtime_seen(env: dict) -> str:
    done = subprocess.run([sys.executable, "-c", "import os, uuvsim; "
                           "print(os.environ['ZENOH_RUNTIME'])"],
                          env=env, capture_output=True, text=True, check=True, timeout=60)
    return done.stdout.strip()


def test_zenoh_gets_one_runtime_worker_unless_the_user_says_otherwise():
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    assert _zenoh_runtime_seen(env) == threads.ZENOH_RUNTIME
    mine = "(app: (worker_threads: 2))"
    assert _zenoh_runtime_seen({**env, "ZENOH_RUNTIME": mine}) == mine
