"""Only the run's own processes can speak on its bus (uuvsim.access), bad timestamps are
rejected (uuvsim.node.StepWindow), and a run across two linked routers needs nothing but the
package."""

from __future__ import annotations

import dataclasses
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

from supervisor.reference import inprocess
from supervisor.run.launcher import SESSION_CHECK_S
from tests.conftest import pid_alive, wait_step
from tests.test_faults import _finish, _summary
from tests.test_integration import RUN_TIMEOUT_S, SAME
from uuvsim import access, bus, codec, model, scenario, topics

#: Whole-fleet runs: the slow tier (docs/running.md "Tests").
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
    creds = _logins(tmp_path / "credentials")
    p = supervisors.start(out, "--scenario", "smoke", "--no-record", "--paused",
                          "--credentials", str(creds))
    now = wait_step(out, topics.PAUSE_STEP)
    info = json.loads((out / "processes.json").read_text())
    run = info["run"]
    keys = topics.Keys(run)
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
    assert s["rejected_messages"]["total"] == bad == 2          # the forgeries never arrived
    assert "fell behind" not in (out / "vehicle-1.log").read_text()
    assert sorted(p.name for p in creds.iterdir()) == sorted(   # a user's own are kept
        [access.DICTIONARY, *(f"{u}.json" for u in access.users(_smoke_ids()))])


def test_a_runs_own_logins_are_gone_once_its_processes_have_theirs(tmp_path, supervisors):
    """Issue 21, item 4: one folder held every login, so a child taken over could read the
    ocean's and the router's. Now the run's own folder keeps only the fault commands' login
    once the run is going (private: 0700 and 0600), each child's file for its start is gone
    once it has read it, and everything is gone with the run."""
    out = tmp_path / "own"
    p = supervisors.start(out, "--scenario", "smoke", "--no-record", "--paused")
    wait_step(out, topics.PAUSE_STEP)
    info = json.loads((out / "processes.json").read_text())
    creds = Path(info["credentials"])
    assert (creds.stat().st_mode & 0o777) == 0o700
    assert sorted(p.name for p in creds.iterdir()) == [f"{access.CLI}.json", "owner.pid"]
    assert (creds / f"{access.CLI}.json").stat().st_mode & 0o777 == 0o600
    handoff = creds.with_suffix(".handoff")
    assert [p.name for p in handoff.iterdir()] == ["owner.pid"]     # every child took its own
    for pid in info["children"].values():
        environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        handed = [e for e in environ if e.startswith(access.CREDENTIALS_ENV.encode() + b"=")]
        assert handed and not Path(handed[0].split(b"=", 1)[1].decode()).exists()
    resumed = subprocess.run([sys.executable, "-m", "supervisor", "resume", "--run",
                              info["run"]], capture_output=True, text=True, timeout=60)
    assert resumed.returncode == 0, resumed.stderr
    status, err = _finish(p)
    assert status == 0, err[-2000:]
    assert not creds.exists() and not handoff.exists()
    assert _summary(out)["foreign_sessions"] == 0       # the resume command's is known


def test_the_secrets_of_a_killed_supervisor_are_removed_by_the_next_up(tmp_path, supervisors):
    out = tmp_path / "killed"
    p = supervisors.start(out, "--scenario", "smoke", "--no-record", "--paused")
    wait_step(out, topics.PAUSE_STEP)
    info = json.loads((out / "processes.json").read_text())
    creds = Path(info["credentials"])
    p.kill()
    p.wait(timeout=30)
    for pid in info["children"].values():       # its children follow it (they poll it)
        _wait_gone(pid)
    assert creds.exists()
    again = subprocess.run([sys.executable, "-m", "supervisor", "up", "--scenario", "smoke",
                            "--duration", "1", "--no-record", "--out", str(tmp_path / "next")],
                           capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr[-2000:]
    assert not creds.exists() and not creds.with_suffix(".handoff").exists()
    assert f"removed {creds}" in again.stderr


def _wait_gone(pid: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    raise AssertionError(f"process {pid} outlived its supervisor")


def test_someone_holding_the_credentials_is_reported(tmp_path, supervisors):
    """A session with a process's credentials that is none of the run's processes is logged
    and counted. In real time (60 s of smoke at x5: 12 s of wall time, whatever the machine's
    speed), so that the run outlasts the watch's looks."""
    out = tmp_path / "watched"
    creds = _logins(tmp_path / "credentials")
    p = supervisors.start(out, "--scenario", "smoke", "--no-record", "--realtime", "--speed",
                          "5", "--credentials", str(creds))
    wait_step(out, 1)
    info = json.loads((out / "processes.json").read_text())
    keys = topics.Keys(info["run"])
    # issue 21, row 6: a session that says it is one of the run's (a health report with its
    # own Zenoh id) was never reported, nor one shorter than three looks: now both are, at
    # the first look
    intruder = _outsider(info["endpoint"], access.read(creds / "vehicle-2.json"))
    try:
        intruder.put(keys.key(topics.HEALTH, None, ("vehicle", 2)), codec.encode(
            "vehicle", 2, 0, codec.Health((0,) * len(codec.REJECT_CAUSES),
                                          zid=str(intruder.zid()))))
        time.sleep(1.5 * SESSION_CHECK_S)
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


def _logins(folder: Path) -> Path:
    """A credentials folder for smoke's fleet that the test keeps (``up --credentials``): the
    logins a member taken over would hold. A run's own folder keeps none but the fault
    commands' once its processes have theirs."""
    return access.write(folder, access.users(_smoke_ids()))


def _smoke_ids() -> tuple[int, ...]:
    return scenario.load("smoke").follower_ids


def _attack_held_run(supervisors, out: Path, user: str, attack, *up_args: str) -> dict:
    """Starts smoke through the processes held at its first step (--paused), lets ``attack(
    session, keys)`` act with ``user``'s own login, resumes the run and returns its summary
    (the run must end with exit 0). Held, so that where an attack lands does not depend on
    the machine's speed."""
    creds = _logins(out.parent / f"{out.name}-credentials")
    p = supervisors.start(out, "--scenario", "smoke", "--no-record", "--paused",
                          "--credentials", str(creds), *up_args)
    wait_step(out, topics.PAUSE_STEP)
    info = json.loads((out / "processes.json").read_text())
    run = info["run"]
    s = _outsider(info["endpoint"], access.read(creds / f"{user}.json"))
    try:
        kept = attack(s, topics.Keys(run))    # e.g. a subscriber that acts during the run
        time.sleep(0.5)
        resumed = subprocess.run([sys.executable, "-m", "supervisor", "resume", "--run", run],
                                 capture_output=True, text=True, timeout=60)
        assert resumed.returncode == 0, resumed.stderr
        status, err = _finish(p)
        del kept
    finally:
        s.close()
    assert status == 0, err[-2000:]
    return _summary(out)


def _same_run(got: dict, clean: dict) -> None:
    """The attacked run's trajectory is the clean one's, bit for bit; where it is not, what
    each follower went through says why (a deadline missed, a departure)."""
    fields = ("deadline_misses", "silent_steps", "restarts", "membership", "broadcasts",
              "final_error_m")
    assert got["trajectory_sha256"] == clean["trajectory_sha256"], {
        i: {f: (got["followers"][i].get(f), c.get(f)) for f in fields}
        for i, c in clean["followers"].items()}


def test_a_members_absurd_command_is_saturated_not_fatal(tmp_path, supervisors):
    """Issue 21, row 1: vehicle 1's own login puts cmd/1 with 1e4 N of surge (finite, 30 times
    tau_max); the ocean used to die of an overflow. Put ahead of the real ones (while the run
    is held), they are ``early`` now: no command exists before its state. So the attacker
    answers each state the moment it is out, racing vehicle 1, whose solve takes
    milliseconds (steps 2-40): the ocean takes the first one of a step at once. The
    thrusters saturate at tau_max: the run ends normally, the clamped commands are counted
    for vehicle 1 only, and every loser of a race (the forged one or the real one) is
    rejected as ``conflicting`` (or ``stale``, once the step is over)."""
    sent: set[int] = set()

    def forge(step):
        return codec.encode("vehicle", 1, step, codec.Command(
            tau=np.array([1e4, 0.0, 0.0, 0.0, 0.0])))

    def attack(s, keys):
        for step in (topics.PAUSE_STEP + 1, topics.PAUSE_STEP + 2):       # pre-placed
            s.put(keys.key(topics.COMMAND, 1), forge(step),
                  congestion_control=zenoh.CongestionControl.BLOCK)
        return _answer(s, keys, keys.key(topics.STATE, 1), topics.COMMAND, 1, forge, sent)

    got = _attack_held_run(supervisors, tmp_path / "absurd", "vehicle-1", attack,
                           "--duration", "10")
    f = got["followers"]
    assert len(sent) >= 10                  # the attacker heard the states it answered
    assert f["1"]["clamped_commands"] >= 1
    assert f["2"]["clamped_commands"] == f["3"]["clamped_commands"] == 0
    rejected = got["rejected_messages"]
    assert rejected["early"] == 2
    # per answered step the loser of the race, the forged one or the real one: conflicting,
    # or stale once the step is over; and where the forged ones let the ocean go on before
    # vehicle 1 had answered, vehicle 1 fell behind and rejoined (its own to ruin), and the
    # states and inboxes it then had no use for are stale too. The others are untouched.
    assert rejected["conflicting"] + rejected["stale"] >= len(sent), (rejected, len(sent))
    assert f["2"]["membership"] == f["3"]["membership"] == []


def test_a_members_commands_stamped_ahead_are_early_and_change_nothing(tmp_path,
                                                                      supervisors):
    """Issue 21, row 1 as the table has it: cmd/1 with 1e4 N of surge stamped 2-3 steps ahead
    (here: put while the run is held at step 1, for steps 2-4). A command exists only once
    its state is out, so the ocean rejects them as ``early``: the run is the unattacked one,
    bit for bit, vehicle 1's included."""
    clean = inprocess.run(scenario.with_overrides(scenario.load("smoke"), duration_s=10.0))

    def attack(s, keys):
        for step in range(topics.PAUSE_STEP + 1, topics.PAUSE_STEP + 4):
            s.put(keys.key(topics.COMMAND, 1), codec.encode(
                "vehicle", 1, step, codec.Command(tau=np.array([1e4, 0.0, 0.0, 0.0, 0.0]))),
                congestion_control=zenoh.CongestionControl.BLOCK)

    got = _attack_held_run(supervisors, tmp_path / "ahead", "vehicle-1", attack,
                           "--duration", "10")
    _same_run(got, clean)
    assert got["followers"] == clean["followers"]
    assert got["rejected_messages"]["early"] == got["rejected_messages"]["total"] == 3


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
    _same_run(got, clean)
    assert got["followers"]["2"]["silent_steps"] == 0
    assert got["followers"]["2"]["membership"] == clean["followers"]["2"]["membership"]


def test_a_members_copies_of_its_telemetry_count_once(tmp_path, supervisors):
    """Issue 21, row 8: 50 copies of one telemetry message counted as 50 broadcasts. With
    vehicle 1's login, 50 copies of a triggering telemetry of step 0 (already taken, while the
    run is held at step 1): the supervisor takes one telemetry per vehicle and step, so the
    summary is the unattacked run's and the 50 are rejected."""
    clean = inprocess.run(scenario.with_overrides(scenario.load("smoke"), duration_s=10.0))
    body = codec.encode("vehicle", 1, 0, codec.Telemetry(
        True, 1, False, 0, 0, 0, False, np.zeros(5), np.zeros(5), np.zeros(5), np.zeros(2),
        np.full(3, np.nan)))

    def attack(s, keys):
        for _ in range(50):
            s.put(keys.key(topics.TELEMETRY, 1), body,
                  congestion_control=zenoh.CongestionControl.BLOCK)

    got = _attack_held_run(supervisors, tmp_path / "copies", "vehicle-1", attack,
                           "--duration", "10")
    _same_run(got, clean)
    for i, f in clean["followers"].items():
        assert got["followers"][i]["broadcasts"] == f["broadcasts"], i
    rejected = got["rejected_messages"]
    assert rejected["conflicting"] + rejected["duplicate"] == 50


#: The steps the attacks that answer messages act on: well inside a 10 s smoke run (50 steps),
#: so that every forgery arrives while its receiver is still there.
ATTACKED_STEPS = range(2, 41)


def _answer(s, keys, heard, stream, ident: int, forge, sent: set[int]):
    """A subscriber on ``heard`` (a key) that answers the first message of each step of
    ATTACKED_STEPS with ``forge(step)`` (bytes), put on ``stream``/``ident`` at once (once per
    step: an attacker that copies a key hears its own copies too); ``sent`` collects the
    steps answered."""
    def on_sample(sample):
        step = codec.decode(sample.payload.to_bytes()).step
        if step in ATTACKED_STEPS and step not in sent:
            sent.add(step)
            s.put(keys.key(stream, ident), forge(step),
                  congestion_control=zenoh.CongestionControl.BLOCK)
    return s.declare_subscriber(heard, on_sample)


def _copy_after(s, keys, stream, ident: int, forge, sent: set[int]):
    """Answers each message on ``stream``/``ident`` with ``forge(step)`` just after it."""
    return _answer(s, keys, keys.key(stream, ident), stream, ident, forge, sent)


def _empty_packet(sender: int, step: int) -> codec.Packet:
    return codec.Packet(sender, step, 1, np.zeros((0, 5)), np.zeros((0, 5)))


def test_a_members_broken_broadcast_after_its_real_one_changes_nothing(tmp_path, supervisors):
    """Issue 21, rows 2 and 3: tx/1 with zero-length arrays put just after the real one
    killed vehicle 3 (IndexError), and one with absurd poses steered it off (the mailbox kept
    the last write). The channel now takes the first broadcast of a sender and step: each
    copy after it is rejected as ``conflicting`` (or ``stale``, once the step is over), and
    the run is the unattacked one, bit for bit."""
    clean = inprocess.run(scenario.with_overrides(scenario.load("smoke"), duration_s=10.0))
    absurd = codec.Packet(1, 0, 1, np.full((16, 5), 1e6), np.zeros((15, 5)))

    def forge(step):
        packet = _empty_packet(1, step) if step % 2 else dataclasses.replace(absurd,
                                                                             sent_step=step)
        return codec.encode("vehicle", 1, step, codec.Tx(packet=packet))

    sent: set[int] = set()
    got = _attack_held_run(supervisors, tmp_path / "tx-after", "vehicle-1",
                           lambda s, keys: _copy_after(s, keys, topics.TX, 1, forge, sent),
                           "--duration", "10")
    _same_run(got, clean)
    assert got["followers"] == clean["followers"]
    rejected = got["rejected_messages"]
    assert len(sent) == len(ATTACKED_STEPS)
    assert rejected["conflicting"] + rejected["stale"] == len(sent), rejected


def test_a_members_broken_broadcast_before_its_real_one_cannot_raise_in_a_neighbour(
        tmp_path, supervisors):
    """Issue 21, row 2, the other way round: the attacker answers each state of vehicle 1 at
    once with a broadcast of zero-length arrays, racing vehicle 1's own solve, so the forged
    one is the first of its step and the channel delivers it. A neighbour drops each as
    ``implausible`` and goes on with what it had: nobody dies or falls behind, and the run
    ends normally. What vehicle 1's neighbours lose is vehicle 1's real broadcasts (its own
    to ruin)."""
    sent: set[int] = set()

    def forge(step):
        return codec.encode("vehicle", 1, step, codec.Tx(packet=_empty_packet(1, step)))

    got = _attack_held_run(
        supervisors, tmp_path / "tx-before", "vehicle-1",
        lambda s, keys: _answer(s, keys, keys.key(topics.STATE, 1), topics.TX, 1, forge, sent),
        "--duration", "10")
    assert len(sent) >= 10
    assert got["rejected_messages"]["implausible"] >= 1
    for i in ("1", "2", "3"):
        f = got["followers"][i]
        assert f["membership"] == [] and f["deadline_misses"] == 0, (i, f)


def test_the_leaders_and_the_channels_copies_after_theirs_change_nothing(tmp_path,
                                                                         supervisors):
    """Issue 21, item 5, with the leader's and the channel's logins: a copy of each leader
    broadcast with an empty packet, and of each of vehicle 2's inboxes with a packet of
    absurd poses, put just after the real one. The channel takes the leader's first, vehicle
    2 the channel's first: the run is the unattacked one, bit for bit."""
    clean = inprocess.run(scenario.with_overrides(scenario.load("smoke"), duration_s=10.0))

    def leader_copy(step):
        return codec.encode("leader", 0, step, codec.Tx(packet=_empty_packet(0, step)))

    def inbox_copy(step):
        lie = codec.Packet(0, max(step - 1, 0), 1, np.full((16, 5), 1e6), np.zeros((15, 5)))
        return codec.encode("channel", 2, step, codec.Inbox(packets=(lie,)))

    out = tmp_path / "infrastructure"
    creds = _logins(tmp_path / "credentials")
    p = supervisors.start(out, "--scenario", "smoke", "--no-record", "--paused",
                          "--credentials", str(creds), "--duration", "10")
    wait_step(out, topics.PAUSE_STEP)
    info = json.loads((out / "processes.json").read_text())
    keys = topics.Keys(info["run"])
    leader = _outsider(info["endpoint"], access.read(creds / "leader.json"))
    channel = _outsider(info["endpoint"], access.read(creds / "channel.json"))
    sent_tx: set[int] = set()
    sent_rx: set[int] = set()
    try:
        kept = [_copy_after(leader, keys, topics.TX, 0, leader_copy, sent_tx),
                _copy_after(channel, keys, topics.INBOX, 2, inbox_copy, sent_rx)]
        time.sleep(0.5)
        resumed = subprocess.run([sys.executable, "-m", "supervisor", "resume", "--run",
                                  info["run"]], capture_output=True, text=True, timeout=60)
        assert resumed.returncode == 0, resumed.stderr
        status, err = _finish(p)
        del kept
    finally:
        leader.close()
        channel.close()
    assert status == 0, err[-2000:]
    got = _summary(out)
    _same_run(got, clean)
    assert got["followers"] == clean["followers"]
    rejected = got["rejected_messages"]
    assert len(sent_tx) == len(sent_rx) == len(ATTACKED_STEPS)
    assert rejected["conflicting"] + rejected["stale"] == len(sent_tx) + len(sent_rx), rejected


def test_an_extra_liveliness_token_cannot_hide_a_kill(tmp_path, supervisors):
    """Issue 21, row 5: with vehicle 1's login, an extra token ``alive/vehicle/1/x``, then
    vehicle 1 killed at t = 4 s: the kill was hidden (the ocean waited for it, a 5 s stall,
    and called it a hang). The supervisor now tells the run when its child has exited, and
    only the token of the process it started counts: the run is the in-process one with the
    same kill, a kill and not a hang."""
    path = tmp_path / "smoke-kill.toml"
    path.write_text('extends = "smoke"\nname = "smoke-kill"\nduration_s = 10.0\n'
                    '[[faults]]\nat_s = 4.0\naction = "kill"\ntarget = 1\n')
    clean = inprocess.run(scenario.load(path))

    def attack(s, keys):
        return s.liveliness().declare_token(keys.alive("vehicle", 1, "x"))

    got = _attack_held_run(supervisors, tmp_path / "token", "vehicle-1", attack,
                           "--scenario", str(path))
    _same_run(got, clean)
    assert got["followers"] == clean["followers"]
    assert [e["cause"] for e in got["followers"]["1"]["membership"]] == [topics.KILLED]


def test_a_single_router_run_has_no_router_login():
    """Issue 21, row 7: the ``router`` login may put every key; only routers that link hosts
    (``supervisor router``) need it, so a run's own router has no such user."""
    ids = _smoke_ids()
    assert access.ROUTER not in access.users(ids)
    subjects = [s["id"] for s in access.acl("run", ids)["subjects"]]
    assert access.ROUTER not in subjects
    assert access.ROUTER in access.users(ids, linked=True)
    assert access.ROUTER in [s["id"] for s in access.acl("*", ids, linked=True)["subjects"]]


def test_a_members_plausible_lie_moves_only_its_listeners_and_at_their_speed(tmp_path,
                                                                            supervisors):
    """Issue 21, row 3, the bounded case: vehicle 1's login answers each state of vehicle 1 at
    once with a packet of its true pose shifted 100 m north (still inside the operating area,
    velocities zero: plausible), racing vehicle 1's own broadcast. Only vehicle 3 hears vehicle
    1 in smoke (edges 0->1, 0->2, 1->3): vehicles 1 and 2 fly the unattacked run, and vehicle
    3 follows the lie no faster than eq. 19 lets it (measured over 60 s, seed 5: 12.9 m at the
    end against 0.011 m; a lie of 2000 m is dropped as implausible)."""
    duration = 40.0      # vehicle 3 has settled by then (smoke: 35.6 s)
    clean = inprocess.run(scenario.with_overrides(scenario.load("smoke"), duration_s=duration))
    sc = scenario.load("smoke")
    n = sc.controller.horizon
    sent: set[int] = set()

    def attack(s, keys):
        def on_state(sample):
            m = codec.decode(sample.payload.to_bytes())
            if m.step >= ATTACKED_STEPS.start:
                eta = np.array(m.body.eta)
                eta[model.X] += 100.0
                lie = codec.Packet(1, m.step, 1, np.tile(eta, (n + 1, 1)), np.zeros((n, 5)))
                s.put(keys.key(topics.TX, 1), codec.encode("vehicle", 1, m.step,
                                                           codec.Tx(packet=lie)),
                      congestion_control=zenoh.CongestionControl.BLOCK)
                sent.add(m.step)
        return s.declare_subscriber(keys.key(topics.STATE, 1), on_state)

    got = _attack_held_run(supervisors, tmp_path / "lie", "vehicle-1", attack,
                           "--duration", str(duration))
    assert len(sent) >= 10
    assert got["followers"]["1"] == clean["followers"]["1"]
    assert got["followers"]["2"] == clean["followers"]["2"]
    f3 = got["followers"]["3"]
    assert f3["final_error_m"] > clean["followers"]["3"]["final_error_m"] + 1.0   # it did lie
    speed = float(np.linalg.norm(np.asarray(sc.controller.nu_max)[:3]))
    assert f3["final_error_m"] <= clean["followers"]["3"]["final_error_m"] + speed * duration
