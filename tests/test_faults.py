"""Robustness on loopback: killed, restarted and hung vehicles, a fuzzer, dying supervisors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import zlib
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh
from rerun.chunk import RrdReader

from tests.conftest import pid_alive
from uuvsim import access, bus, codec, scenario, topics

#: Whole-fleet runs: the slow tier (docs/running.md "Tests").
pytestmark = pytest.mark.slow

TIMEOUT_S = 240

#: Re-convergence after a restart (measured on 2 cores: 29.8 s from 21.9 m off, 20.8 s from
#: 14.3 m, 16.6 s from 10.4 m, 17.0 s from 10.0 m in smoke-faults; 0.6-0.7 m/s): the bound a
#: restarted vehicle is held to.
REJOIN_TRANSIENT_S = 5.0
REJOIN_CLOSING_M_S = 0.4


def _run_id(out) -> str:
    return json.loads((out / "processes.json").read_text())["run"]


def _cli(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    done = subprocess.run([sys.executable, "-m", "supervisor", *args], capture_output=True,
                          text=True, timeout=60)
    if check:
        assert done.returncode == 0, done.stderr
    return done


def _wait_step(out, step: int, timeout_s: float = 120.0) -> int:
    """Polls the supervisor's status until the run has passed ``step``.

    It asks over the bus, as ``supervisor status`` does, but without starting a process per
    poll: while a vehicle is dead the others race ahead, a hundred steps in one CLI call.
    """
    deadline = time.monotonic() + timeout_s
    while not (out / "processes.json").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    info = json.loads((out / "processes.json").read_text())
    login = Path(info["credentials"]) / f"{access.CLI}.json"
    with bus.Bus(info["endpoint"], info["run"], "supervisor", 1, login) as b:
        while time.monotonic() < deadline:
            reply = b.ask(topics.SUPERVISOR_QUERY, "action=status", timeout_s=2.0)
            now = json.loads(reply)["step"] if reply is not None else -1
            if now >= step:
                return now
            time.sleep(0.05)
    raise TimeoutError(f"the run did not reach step {step}")


def _finish(p) -> tuple[int, str]:
    _, err = p.communicate(timeout=TIMEOUT_S)
    return p.returncode, err


def _summary(out) -> dict:
    return json.loads((out / "summary.json").read_text())


def _longer_smoke(tmp_path, duration_s: float) -> str:
    """The smoke scenario run for longer: without a dead vehicle the others race ahead (a
    hundred steps during one CLI call, seen here), and the restarted one needs time to catch up."""
    text = scenario.resolve("smoke").read_text()
    assert "duration_s = 60.0" in text, "the smoke scenario changed: update this edit"
    path = tmp_path / "smoke-long.toml"
    path.write_text(text.replace("duration_s = 60.0", f"duration_s = {duration_s}", 1))
    return str(path)


def test_kill_9_and_restart(tmp_path, supervisors):
    out = tmp_path / "kill"
    # 150 s: the restart at 50 s leaves 100 s to rejoin. Where the kill lands (and so how far
    # vehicle 2 drifts dead) depends on the machine's speed, and from 40 m off the rejoin takes
    # 40-55 s: with 100 s in all, whether it had closed by the end was a matter of luck
    # (in-process, killed at 8, 10, 14 s: final error 0.03, 1.58, 0.007 m; settled 92-104 s
    # with 150 s).
    path = _longer_smoke(tmp_path, 150.0)
    long = scenario.load(path)
    # Paused at the start, so that the restart is scheduled before anything moves: where it
    # lands does not depend on the machine's speed.
    p = supervisors.start(out, "--scenario", path, "--paused")
    _wait_step(out, 1)
    run = _run_id(out)
    shown = _cli("status", "--run", run).stdout       # the command users type
    assert f"/{long.steps} (paused)" in shown and "vehicle-2" in shown
    assert "at step 250" in _cli("restart", "2", "--at", "250steps", "--run", run).stdout
    assert "resumed" in _cli("resume", "--run", run).stdout
    alive_at = _wait_step(out, 40)                    # vehicle 2 ran at least until here
    pid = supervisors.children(out)["vehicle-2"]
    # a crash, from outside the supervisor, long before step 250 (waiting polls every 0.3 s)
    os.kill(pid, signal.SIGKILL)
    status, err = _finish(p)
    assert status == 1, err[-2000:]                   # the crash is reported ...
    assert "vehicle-2 exited with status -9" in err
    s = _summary(out)                                 # ... and the run went on to the end
    assert s["faults"][0]["step"] == 250
    assert s["steps"] == long.steps
    f = s["followers"]
    assert f["1"]["max_error_after_30s_m"] < 0.07     # the others held formation
    assert f["3"]["settle_time_s"] < 45.0
    assert f["2"]["restarts"] == 1
    assert f["2"]["final_error_m"] < 0.1               # re-converged after the restart
    assert [x["action"] for x in s["faults"]] == ["restart"]
    # The recording shows the gap (no telemetry while dead) and the rejoin.
    reader = RrdReader(str(out / "run.rrd"))
    steps = sorted(_recorded(reader, "/plots/interval/uuv2"))
    gaps = np.diff(steps)
    assert gaps.max() >= 20 and steps[-1] == long.steps - 1
    # The gap starts between the kill and the restart. (Not "at most killed_at": that is the
    # supervisor's step when it saw the kill, and the vehicle's last messages, sent before the
    # kill, may be stamped a few steps later than what the supervisor had drained by then.)
    assert alive_at <= steps[int(np.argmax(gaps))] < s["faults"][0]["step"]
    # How long it takes depends on how far it drifted while dead (the machine's speed sets how
    # long that was): after a transient it closes in at REJOIN_CLOSING_M_S or faster.
    rejoined = steps[int(np.argmax(gaps)) + 1]
    drifted_m = _recorded(reader, "/plots/error/uuv2")[rejoined]
    assert f["2"]["settle_time_s"] is not None, f"UUV2 did not settle again: {f['2']}"
    reconverged_s = f["2"]["settle_time_s"] - rejoined * s["dt_s"]
    assert reconverged_s < REJOIN_TRANSIENT_S + drifted_m / REJOIN_CLOSING_M_S, (
        f"{drifted_m:.1f} m off at step {rejoined}, settled {reconverged_s:.1f} s later")


def _recorded(reader: RrdReader, entity: str) -> dict[int, float]:
    """step -> first component of a recorded scalar series."""
    out = {}
    for c in reader.stream().filter(content=entity, is_static=False).to_chunks():
        batch = c.to_record_batch()
        for step, value in zip(batch.column("step").to_pylist(),
                               batch.column("Scalars:scalars").to_pylist(), strict=True):
            out[step] = value[0] if value is not None else float("nan")
    return out


def test_stop_for_a_while_from_the_terminal(tmp_path, supervisors):
    """``stop 2 --at 60steps --for 10`` on a paused run: hung for 10 s of simulated time,
    caught by the deadline, then it joins again and converges; where it all happens does not
    depend on the machine's speed."""
    out = tmp_path / "stop"
    # Deadline 3 s: one missed deadline drops a vehicle until it joins again, and a vehicle that
    # has just rejoined far from its slot solves slowly at first (ipopt takes over; on a
    # loaded machine a 1 s deadline was missed again, seen)
    p = supervisors.start(out, "--scenario", _longer_smoke(tmp_path, 100.0), "--deadline",
                          "3.0", "--paused")
    _wait_step(out, 1)
    run = _run_id(out)
    answer = _cli("stop", "2", "--at", "60steps", "--for", "10", "--run", run).stdout
    assert "stop vehicle 2 at step 60" in answer
    assert "resumed" in _cli("resume", "--run", run).stdout
    assert "not paused" in _cli("resume", "--run", run, check=False).stderr
    status, err = _finish(p)
    assert status == 0, err[-2000:]
    s = _summary(out)
    stop, cont = s["faults"]
    assert (stop["action"], cont["action"]) == ("stop", "cont")
    assert (stop["step"], cont["step"]) == (60, 60 + 50)                   # 10 s of sim time
    f = s["followers"]["2"]
    assert f["deadline_misses"] == 1
    assert [e["event"] for e in f["membership"]] == ["left", "joined"]
    assert f["final_error_m"] < 0.1
    assert "joining again" in (out / "vehicle-2.log").read_text()


def _garbage(stream: topics.Stream, ident: int | None) -> list[bytes]:
    """Five bad messages for one key: random bytes, oversize, non-finite, wrong version,
    and a spoofed sender (or a wrong role where the key names no vehicle)."""
    # a stable seed (hash() of a str changes with PYTHONHASHSEED)
    rng = np.random.default_rng(zlib.crc32(f"{stream.name}/{ident}".encode()))
    envelope_id = 0 if ident is None else ident
    role = stream.roles[0]
    nan_body = {
        "state": codec.State(eta=np.full(5, np.nan), nu=np.zeros(5)),
        "cmd": codec.Command(tau=np.array([np.inf, 0, 0, 0, 0])),
        "tx": codec.Tx(packet=codec.Packet(envelope_id, 0, 1, np.full((16, 5), np.nan),
                                           np.zeros((15, 5)))),
        "rx": codec.Inbox(packets=(codec.Packet(0, 0, 1, np.full((16, 5), np.nan),
                                                np.zeros((15, 5))),)),
        "telemetry": codec.Telemetry(True, 1, False, 0, 0, 0, False, np.full(5, np.nan),
                                     np.zeros(5), np.zeros(5), np.zeros(2), np.zeros(3)),
        "clock": None, "held": None, "plant": None, "channel": None, "health": None,
        "control": None,
    }[stream.name]
    valid = {"state": codec.State(eta=np.zeros(5), nu=np.zeros(5)),
             "cmd": codec.Command(tau=np.zeros(5)), "tx": codec.Tx(packet=None),
             "rx": codec.Inbox(packets=()),
             "telemetry": codec.Telemetry(True, 1, False, 0, 0, 0, False, *[np.zeros(5)] * 3,
                                          np.zeros(2), np.zeros(3)),
             "clock": codec.Clock(t_s=0.0), "held": codec.Clock(t_s=0.0),
             "plant": codec.PlantTruth((1,), *[np.zeros((1, 5))] * 4, np.zeros((1, 3)), (), (),
                                       ()),
             "channel": codec.ChannelReport(codec.ChannelTotals(), 0, ()),
             "health": codec.Health((0,) * len(codec.REJECT_CAUSES)),
             "control": codec.Control("join", 2, 0, "")}[stream.name]
    raw = codec.encode(role, envelope_id, 5, valid)
    table = msgpack.unpackb(raw)
    wrong_version = msgpack.packb({**table, "v": 99}, use_bin_type=True)
    if nan_body is not None:
        non_finite = codec.encode(role, envelope_id, 5, nan_body)
    else:
        non_finite = msgpack.packb({**table, "kind": "nonsense"}, use_bin_type=True)
    if ident is not None:
        spoofed = codec.encode(role, ident + 100, 5, valid)
    else:
        stranger = next(r for r in codec.ROLES if r not in stream.roles)
        spoofed = codec.encode(stranger, 0, 5, valid)      # a role this stream is not for
    # above the codec's limit, below a fragment (test_bus: a bigger one the router drops)
    oversize = b"\x00" * (codec.MAX_MESSAGE_BYTES + 1000)
    return [rng.bytes(64), oversize, non_finite, wrong_version, spoofed]


def _sender(stream: topics.Stream, ident: int | None) -> tuple[str, int]:
    """The (role, id) whose login the router lets put on ``stream``'s key for ``ident``."""
    if stream is topics.CONTROL:
        return "supervisor", 0
    if stream is topics.HEALTH:
        return "vehicle", 1
    role = topics.sender_role(stream, ident) or stream.roles[0]
    return role, ident if role == "vehicle" else 0


def _fuzz(endpoint: str, run: str, ids, credentials: Path) -> int:
    """Garbage on every stream, each key's sent with the login of the process that may put it
    there (so that the garbage passes the router and reaches the receivers' own checks)."""
    by_login: dict[tuple[str, int], list] = {}
    for stream in topics.STREAMS:
        for ident in (ids if stream.per_id else [None]):
            by_login.setdefault(_sender(stream, ident), []).append((stream, ident))
    sent = 0
    for (role, sender_id), keys in by_login.items():
        login = credentials / f"{access.user(role, sender_id)}.json"
        # the bus's own role and id are not used: it only puts raw bytes (no token)
        with bus.Bus(endpoint, run, "supervisor", 99, login) as b:
            for stream, ident in keys:
                key = b.keys.key(stream, ident,
                                 (role, sender_id) if stream.by_sender else None)
                for payload in _garbage(stream, ident):
                    # BLOCK: with the default DROP a loaded machine may lose some of them.
                    b.session.put(key, payload,
                                  congestion_control=zenoh.CongestionControl.BLOCK)
                    sent += 1
    return sent


def test_fuzzer_changes_nothing_but_the_reject_count(tmp_path, supervisors, smoke,
                                                    smoke_summary):
    clean = smoke_summary
    out = tmp_path / "fuzz"
    creds = access.write(tmp_path / "credentials", access.users(smoke.follower_ids))
    p = supervisors.start(out, "--scenario", "smoke", "--paused", "--credentials", str(creds))
    _wait_step(out, topics.PAUSE_STEP)
    info = json.loads((out / "processes.json").read_text())
    sent = _fuzz(info["endpoint"], info["run"], smoke.follower_ids, creds)
    time.sleep(0.5)
    resumed = subprocess.run([sys.executable, "-m", "supervisor", "resume", "--run",
                              info["run"]], capture_output=True, text=True, timeout=60)
    assert resumed.returncode == 0, resumed.stderr
    status, err = _finish(p)
    assert status == 0, err[-2000:]
    s = _summary(out)
    # every garbage message is rejected by each of its receivers: one per key, but the clock's
    # five pieces reach the leader and the channel, held's every vehicle, and control's the
    # channel, the ocean and the supervisor
    assert sent == 105
    extra_clock, extra_held, extra_control = 1, len(smoke.follower_ids) - 1, 2
    assert s["rejected_messages"]["total"] == sent + 5 * (extra_clock + extra_held
                                                          + extra_control), (
        s["rejected_messages"])
    assert s["trajectory_sha256"] == clean["trajectory_sha256"]
    assert s["followers"] == clean["followers"]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_killing_the_supervisor_leaves_no_orphan(tmp_path, supervisors, sig):
    out = tmp_path / sig.name
    p = supervisors.start(out, "--scenario", "smoke")
    _wait_step(out, 20)
    children = supervisors.children(out)
    p.send_signal(sig)
    p.wait(timeout=60)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(pid_alive(pid) for pid in children.values()):
        time.sleep(0.2)
    assert [n for n, pid in children.items() if pid_alive(pid)] == []
    if sig == signal.SIGTERM:
        assert (out / "summary.json").exists()


@pytest.mark.parametrize("role", ["ocean", "channel"])
def test_killing_the_ocean_or_the_channel_ends_the_run(tmp_path, supervisors, role):
    out = tmp_path / role
    p = supervisors.start(out, "--scenario", "smoke")
    _wait_step(out, 40)
    os.kill(supervisors.children(out)[role], signal.SIGKILL)
    status, err = _finish(p)
    assert status == 1
    assert f"{role} exited with status -9" in err and f"cannot go on without the {role}" in err
    s = _summary(out)
    assert 40 <= s["steps"] < 300
    reader = RrdReader(str(out / "run.rrd"))
    assert any(c.entity_path == "/plots/error/uuv1" for c in reader.stream().to_chunks())


def test_scheduled_faults_run_end_to_end(tmp_path):
    out = tmp_path / "scheduled"
    done = subprocess.run([sys.executable, "-m", "supervisor", "up", "--scenario", "smoke-faults",
                           "--out", str(out)], capture_output=True, text=True, timeout=TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-2000:]
    s = _summary(out)
    actions = [(f["action"], f.get("target"), f["source"]) for f in s["faults"]]
    assert actions == [("outage", None, "scenario"), ("kill", 2, "scenario"),
                       ("restart", 2, "scenario")]
    assert s["followers"]["2"]["restarts"] == 1
    assert s["channel"]["dropped"] > 0                  # the outage of link 1 -> 3
    assert s["followers"]["2"]["final_error_m"] < 0.1
    assert s["followers"]["3"]["final_error_m"] < 0.1
    sc = scenario.load("smoke-faults")
    assert s["steps"] == sc.steps
    # The ocean held the clock while vehicle 2's process started: it rejoins a fixed number of
    # steps after the restart, however long the start took (14-180 steps without the hold).
    reader = RrdReader(str(out / "run.rrd"))
    events = sum(c.num_rows for c in reader.stream().filter(content="/events",
                                                            is_static=False).to_chunks())
    assert events == 5          # the three faults, vehicle 2 leaving and joining again
    steps = sorted(_recorded(reader, "/plots/interval/uuv2"))
    rejoined = steps[int(np.argmax(np.diff(steps))) + 1]
    assert rejoined - s["faults"][2]["step"] == topics.JOIN_MARGIN
