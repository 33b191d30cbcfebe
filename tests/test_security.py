"""Only the run's own processes can speak on its bus (uuvsim.access), bad timestamps are
rejected (uuvsim.node.StepWindow), and a run across two linked routers needs nothing but the
package."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from supervisor import inprocess
from supervisor.launcher import FOREIGN_AFTER, SESSION_CHECK_S
from tests.conftest import pid_alive, wait_step
from tests.test_faults import _finish, _summary
from tests.test_integration import RUN_TIMEOUT_S, SAME
from uuvsim import access, bus, codec, scenario, topics

#: Whole-fleet runs: the slow tier (README "Tests").
pytestmark = pytest.mark.slow

#: How long an outsider tries to connect before giving up (ms).
OUTSIDER_TIMEOUT_MS = 1500


class Processes:
    """Subprocesses of one test, always ended by their PIDs."""

    def __init__(self):
        self.popens: list[subprocess.Popen] = []

    def start(self, *args: str, log: Path, env: dict | None = None) -> subprocess.Popen:
        with open(log, "ab") as handle:
            p = subprocess.Popen([sys.executable, "-m", *args], stdout=handle,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
        self.popens.append(p)
        return p

    def router(self, tmp: Path, name: str, *args: str) -> str:
        """Starts ``supervisor router`` on a free loopback port; returns its endpoint."""
        log = tmp / f"{name}.log"
        self.start("supervisor", "router", "--listen", "tcp/127.0.0.1:0", "--scenario", "smoke",
                   *args, log=log)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            text = log.read_text() if log.exists() else ""
            if "router on " in text:
                return text.split("router on ", 1)[1].split(";", 1)[0]
            time.sleep(0.1)
        raise TimeoutError(f"router {name} did not start: {log.read_text()}")

    def end(self) -> None:
        for p in self.popens:
            if pid_alive(p.pid):
                p.send_signal(signal.SIGTERM)
        for p in self.popens:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture
def processes():
    ps = Processes()
    try:
        yield ps
    finally:
        ps.end()


def _outsider(endpoint: str, login: tuple[str, str] | None) -> zenoh.Session:
    c = bus.config("client", connect=[endpoint], login=login)
    c.insert_json5("connect/timeout_ms", str(OUTSIDER_TIMEOUT_MS))
    return zenoh.open(c)


def _state(step: int) -> bytes:
    return codec.encode("ocean", 1, step, codec.State(eta=np.full(5, 40.0), nu=np.zeros(5)))


def test_forgery_is_refused_and_bad_timestamps_are_counted(tmp_path, supervisors):
    """The forged-state attack of issue 10, and insiders with bad clocks. The run is held at
    its first step (--paused) while they attack, and resumed after: on a fast machine the whole
    run would otherwise be over before the last forgery is put."""
    clean = inprocess.run(scenario.load("smoke"))
    out = tmp_path / "attacked"
    p = supervisors.start(out, "--scenario", "smoke", "--no-record", "--paused")
    now = wait_step(out, topics.PAUSE_STEP)
    info = json.loads((out / "processes.json").read_text())
    creds, run = Path(info["credentials"]), info["run"]
    keys = topics.Keys(run)
    assert (creds.stat().st_mode & 0o777) == 0o700
    assert (creds / "ocean.json").stat().st_mode & 0o777 == 0o600
    cmdlines = " ".join(Path(f"/proc/{pid}/cmdline").read_text()
                        for pid in info["children"].values())
    for user in access.users([int(i) for i in clean["followers"]]):   # no secret on a
        assert access.read(creds / f"{user}.json")[1] not in cmdlines      # command line
    # vehicle 2's credentials: it may not speak for the ocean, nor for vehicle 1
    intruder = _outsider(info["endpoint"], access.read(creds / "vehicle-2.json"))
    try:
        for step in range(150, 171, 10):
            intruder.put(keys.key(topics.STATE, 1), _state(step))
            intruder.put(keys.key(topics.COMMAND, 1), codec.encode(
                "vehicle", 1, step, codec.Command(tau=np.full(5, 300.0))))
        time.sleep(0.5)
    finally:
        intruder.close()
    # the ocean's and the channel's own credentials, with timestamps 100 steps ahead
    bad = 0
    for user, key, body in (("ocean", keys.key(topics.STATE, 1), _state(now + 100)),
                            ("channel", keys.key(topics.INBOX, 1), codec.encode(
                                "channel", 1, now + 100, codec.Inbox(packets=())))):
        s = _outsider(info["endpoint"], access.read(creds / f"{user}.json"))
        try:
            s.put(key, body, congestion_control=zenoh.CongestionControl.BLOCK)
            bad += 1
            time.sleep(0.3)
        finally:
            s.close()
    # no credentials, or a wrong password: no session at all
    for login in (None, ("vehicle-2", "guess")):
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            _outsider(info["endpoint"], login)
    resumed = subprocess.run([sys.executable, "-m", "supervisor", "resume", "--run", run],
                             capture_output=True, text=True, timeout=60)
    assert resumed.returncode == 0, resumed.stderr
    status, err = _finish(p)
    assert status == 0, err[-2000:]
    s = _summary(out)
    assert s["trajectory_sha256"] == clean["trajectory_sha256"]
    assert s["followers"] == clean["followers"]
    assert s["rejected_messages"] == bad == 2          # the forgeries never arrived
    assert "fell behind" not in (out / "vehicle-1.log").read_text()
    assert not creds.exists()                          # the run's credentials are gone with it


def test_someone_holding_the_credentials_is_reported(tmp_path, supervisors):
    """A session with a process's credentials that is none of the run's processes is logged
    and counted. In real time (60 s of smoke at x5: 12 s of wall time, whatever the machine's
    speed), so that the run outlasts the watch's three looks."""
    out = tmp_path / "watched"
    p = supervisors.start(out, "--scenario", "smoke", "--no-record", "--realtime", "--speed",
                          "5")
    wait_step(out, 1)
    info = json.loads((out / "processes.json").read_text())
    creds = Path(info["credentials"])
    intruder = _outsider(info["endpoint"], access.read(creds / "vehicle-2.json"))
    try:
        time.sleep((FOREIGN_AFTER + 1) * SESSION_CHECK_S)
    finally:
        intruder.close()
    status, err = _finish(p)
    assert status == 0, err[-2000:]
    assert _summary(out)["foreign_sessions"] == 1
    assert "none of this run's processes" in err


def test_router_command_and_two_linked_routers(tmp_path, processes):
    """``supervisor router`` (no zenohd), ``up --connect``, and a fleet split across two linked
    routers as if on two hosts: the same run as in-process."""
    creds = tmp_path / "credentials"
    a = processes.router(tmp_path, "router-a", "--credentials", str(creds))
    b = processes.router(tmp_path, "router-b", "--credentials", str(creds), "--connect", a)
    assert (creds / access.DICTIONARY).is_file() and (creds.stat().st_mode & 0o777) == 0o700
    # the whole fleet through router A, and at the same time a fleet split across the two
    # routers as if on two hosts (host A: the supervisor with the ocean, leader and channel;
    # host B: the vehicles), while the in-process reference runs
    one = subprocess.Popen([sys.executable, "-m", "supervisor", "up", "--scenario", "smoke",
                            "--no-record", "--connect", a, "--credentials", str(creds),
                            "--out", str(tmp_path / "one")],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    processes.popens.append(one)
    sup = subprocess.Popen([sys.executable, "-m", "supervisor", "up", "--scenario", "smoke",
                            "--no-record", "--connect", a, "--credentials", str(creds),
                            "--run", "split", "--start", "ocean,leader,channel",
                            "--out", str(tmp_path / "split")],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    processes.popens.append(sup)
    for i in (1, 2, 3):
        env = {**os.environ, access.CREDENTIALS_ENV: str(creds / f"vehicle-{i}.json")}
        processes.start("vehicle", "--connect", b, "--run", "split", "--scenario", "smoke",
                        "--id", str(i), log=tmp_path / f"vehicle-{i}.log", env=env)
    ref = subprocess.run([sys.executable, "-m", "supervisor", "up", "--scenario", "smoke",
                          "--in-process", "--no-record", "--out", str(tmp_path / "ref")],
                         capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert ref.returncode == 0, ref.stderr[-2000:]
    expected = json.loads((tmp_path / "ref" / "summary.json").read_text())
    for run, name in ((one, "one"), (sup, "split")):
        _, err = run.communicate(timeout=RUN_TIMEOUT_S)
        assert run.returncode == 0, f"{name}: {err[-2000:]}"
        got = json.loads((tmp_path / name / "summary.json").read_text())
        assert {k: got[k] for k in SAME} == {k: expected[k] for k in SAME}, name


def test_a_process_without_its_credentials_says_so(tmp_path, processes):
    creds = tmp_path / "credentials"
    a = processes.router(tmp_path, "router", "--credentials", str(creds))
    env = {k: v for k, v in os.environ.items() if k != access.CREDENTIALS_ENV}
    done = subprocess.run([sys.executable, "-m", "ocean", "--connect", a, "--run", "r",
                           "--scenario", "smoke", "--credentials", str(tmp_path / "nope.json")],
                          capture_output=True, text=True, timeout=60, env=env)
    assert done.returncode == 2 and "nope.json: cannot be used" in done.stderr


def _attack_held_run(supervisors, out: Path, user: str, attack, *up_args: str) -> dict:
    """Starts smoke through the processes held at its first step (--paused), lets ``attack(
    session, keys)`` act with ``user``'s own login, resumes the run and returns its summary
    (the run must end with exit 0). Held, so that where an attack lands does not depend on
    the machine's speed."""
    p = supervisors.start(out, "--scenario", "smoke", "--no-record", "--paused", *up_args)
    wait_step(out, topics.PAUSE_STEP)
    info = json.loads((out / "processes.json").read_text())
    creds, run = Path(info["credentials"]), info["run"]
    s = _outsider(info["endpoint"], access.read(creds / f"{user}.json"))
    try:
        attack(s, topics.Keys(run))
        time.sleep(0.5)
    finally:
        s.close()
    resumed = subprocess.run([sys.executable, "-m", "supervisor", "resume", "--run", run],
                             capture_output=True, text=True, timeout=60)
    assert resumed.returncode == 0, resumed.stderr
    status, err = _finish(p)
    assert status == 0, err[-2000:]
    return _summary(out)


def test_a_members_absurd_command_is_saturated_not_fatal(tmp_path, supervisors):
    """Issue 21, row 1: vehicle 1's own login puts cmd/1 with 1e4 N of surge (finite, 30 times
    tau_max) for the next steps, ahead of the real ones, while the run is held at its first
    step. The ocean integrates a command as soon as it is in, so it flies the forged ones; it
    used to die of an overflow there. The thrusters now saturate at tau_max: the run ends
    normally and the clamped commands are counted, for vehicle 1 only."""

    def attack(s, keys):
        for step in range(topics.PAUSE_STEP + 1, topics.PAUSE_STEP + 4):
            s.put(keys.key(topics.COMMAND, 1), codec.encode(
                "vehicle", 1, step, codec.Command(tau=np.array([1e4, 0.0, 0.0, 0.0, 0.0]))),
                congestion_control=zenoh.CongestionControl.BLOCK)

    f = _attack_held_run(supervisors, tmp_path / "absurd", "vehicle-1", attack,
                         "--duration", "20")["followers"]
    assert f["1"]["clamped_commands"] >= 1
    assert f["2"]["clamped_commands"] == f["3"]["clamped_commands"] == 0


def test_a_member_cannot_ask_another_vehicles_join(tmp_path, supervisors):
    """Issue 21, row 4: any vehicle could ask ``join?id=2`` and the ocean dropped vehicle 2 to
    let it join again (37 asks: 51 silent steps). The join query is keyed by the asker now
    (``join/<i>``), and the router lets vehicle i's login ask only its own: vehicle 1's asks
    for vehicle 2 get no answer, and the run is the unattacked one, bit for bit."""
    clean = inprocess.run(scenario.with_overrides(scenario.load("smoke"), duration_s=10.0))

    def attack(s, keys):
        for selector in (f"{keys.query(topics.join_query(2))}?cause=restarted",
                         f"{keys.query(topics.JOIN_QUERY)}?id=2&cause=restarted"):
            for _ in range(3):
                replies = [r for r in s.get(selector, timeout=1.0) if r.ok is not None]
                assert replies == [], selector

    got = _attack_held_run(supervisors, tmp_path / "join", "vehicle-1", attack,
                           "--duration", "10")
    assert got["trajectory_sha256"] == clean["trajectory_sha256"]
    assert got["followers"]["2"]["silent_steps"] == 0
    assert got["followers"]["2"]["membership"] == clean["followers"]["2"]["membership"]


def test_a_members_copies_of_its_telemetry_count_once(tmp_path, supervisors):
    """Issue 21, row 8: 50 copies of one telemetry message counted as 50 broadcasts. With
    vehicle 1's login, 50 copies of a triggering telemetry of step 0 (already taken, while the
    run is held at step 1): the supervisor takes one telemetry per vehicle and step, so the
    summary is the unattacked run's and the 50 are rejected."""
    clean = inprocess.run(scenario.with_overrides(scenario.load("smoke"), duration_s=10.0))
    body = codec.encode("vehicle", 1, 0, codec.Telemetry(
        True, 1, False, 0, 0, np.zeros(5), np.zeros(5), np.zeros(5), np.zeros(2),
        np.full(3, np.nan)))

    def attack(s, keys):
        for _ in range(50):
            s.put(keys.key(topics.TELEMETRY, 1), body,
                  congestion_control=zenoh.CongestionControl.BLOCK)

    got = _attack_held_run(supervisors, tmp_path / "copies", "vehicle-1", attack,
                           "--duration", "10")
    assert got["trajectory_sha256"] == clean["trajectory_sha256"]
    for i, f in clean["followers"].items():
        assert got["followers"][i]["broadcasts"] == f["broadcasts"], i
    assert got["rejected_messages"] >= 50
