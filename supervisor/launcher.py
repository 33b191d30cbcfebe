"""``supervisor up``: runs a scenario as one OS process per role, or in-process, and records it.

The supervisor opens the Zenoh router on 127.0.0.1 (kernel-chosen port) unless ``--connect``
names an existing one, starts ``ocean``, ``leader``, ``channel`` and one ``vehicle`` per
follower with :mod:`subprocess` (never fork after Zenoh is open), and subscribes to ``plant``,
``telemetry`` and ``channel``: it is the only writer of ``run.rrd`` and ``summary.json``.
Children are ended by their PIDs (SIGTERM, then SIGKILL), also when the supervisor is
interrupted; their logs are ``<role>.log`` in the run folder.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from leader.path import ReferencePath
from supervisor import inprocess
from supervisor import summary as summary_mod
from supervisor.recording import Recorder
from uuvsim import bus, codec, topics
from uuvsim.scenario import Scenario

log = logging.getLogger("supervisor")
#: How long children get to exit after SIGTERM before SIGKILL (s).
TERM_GRACE_S = 5.0
PROGRESS_EVERY_S = 2.0


@dataclass
class Child:
    role: str
    ident: int
    popen: subprocess.Popen
    log_path: Path
    expected_exit: bool = False

    @property
    def name(self) -> str:
        return self.role if self.role != "vehicle" else f"vehicle-{self.ident}"


def child_command(role: str, ident: int | None, endpoint: str, run_id: str, scenario_path: Path,
                  scenario: Scenario, deadline_s: float, start_step: int = 0) -> list[str]:
    cmd = [sys.executable, "-m", role, "--connect", endpoint, "--run", run_id,
           "--scenario", str(scenario_path), "--seed", str(scenario.seed),
           "--duration", repr(scenario.duration_s), "--deadline", repr(deadline_s)]
    if ident is not None:
        cmd += ["--id", str(ident)]
    if start_step:
        cmd += ["--start-step", str(start_step)]
    return cmd


def spawn(role: str, ident: int | None, cmd: list[str], out_dir: Path) -> Child:
    name = role if ident is None else f"{role}-{ident}"
    log_path = out_dir / f"{name}.log"
    handle = open(log_path, "ab")  # noqa: SIM115 - the child owns it from here on
    try:
        popen = subprocess.Popen(cmd, stdout=handle, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, start_new_session=True)
    finally:
        handle.close()
    return Child(role, 0 if ident is None else ident, popen, log_path)


def write_processes(out_dir: Path, run_id: str, endpoint: str, children: list[Child]) -> None:
    """``processes.json``: the run id, the router endpoint and every child's PID, for the
    fault commands and for tests that must clean up even after a supervisor crash."""
    data = {"run": run_id, "endpoint": endpoint, "supervisor_pid": os.getpid(),
            "children": {c.name: c.popen.pid for c in children}}
    tmp = out_dir / "processes.json.tmp"
    tmp.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    tmp.replace(out_dir / "processes.json")


def end_children(children: list[Child], grace_s: float = TERM_GRACE_S) -> None:
    """SIGTERM every child still running, then SIGKILL those that outlive ``grace_s``."""
    for c in children:
        if c.popen.poll() is None:
            c.expected_exit = True
            c.popen.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for c in children:
        left = max(0.0, deadline - time.monotonic())
        try:
            c.popen.wait(timeout=left)
        except subprocess.TimeoutExpired:
            c.popen.kill()
            c.popen.wait()


@dataclass
class Collector:
    """What the supervisor hears, put in step order for the summary and the recording."""

    scenario: Scenario
    builder: summary_mod.SummaryBuilder
    recorder: Recorder | None
    lock: threading.Lock = field(default_factory=threading.Lock)
    plants: dict[int, codec.PlantTruth] = field(default_factory=dict)
    next_step: int = 0
    delivered: int = 0
    channel_sent: int = 0
    channel_dropped: int = 0
    in_flight: int = 0
    rejected_by: dict[str, int] = field(default_factory=dict)
    own_rejected: int = 0

    def __post_init__(self):
        self.path = ReferencePath(self.scenario.leader)

    def on_plant(self, m: codec.Message, _i) -> None:
        with self.lock:
            if m.step >= self.next_step:
                self.plants[m.step] = m.body

    def on_telemetry(self, m: codec.Message, i: int) -> None:
        t = m.body
        with self.lock:
            if i in self.builder.broadcasts:
                self.builder.add_telemetry(i, t.triggered, t.fallback)
            if self.recorder is not None:
                self.recorder.add_telemetry(m.step, i, t.triggered, t.interval, t.nu_ref,
                                            t.disturbance)

    def on_channel(self, m: codec.Message, _i) -> None:
        r = m.body
        with self.lock:
            self.delivered += len(r.delivered)
            self.channel_sent, self.channel_dropped = r.sent, r.dropped
            self.in_flight = r.in_flight
            if self.recorder is not None:
                self.recorder.add_channel(m.step, [d.delay for d in r.delivered], r.dropped,
                                          r.in_flight)

    def on_health(self, m: codec.Message, _i) -> None:
        with self.lock:
            key = f"{m.role}-{m.id}"
            self.rejected_by[key] = max(self.rejected_by.get(key, 0), m.body.rejected)

    def drain(self) -> None:
        """Adds every plant message that is next in step order."""
        with self.lock:
            while self.next_step in self.plants:
                k = self.next_step
                p = self.plants.pop(k)
                eta0, _ = self.path.sample(k * self.scenario.dt_s)
                etas = {i: p.eta[n] for n, i in enumerate(p.ids)}
                errors = self.builder.add_step(k, etas, eta0)
                for i in p.late:
                    self.builder.deadline_misses[i] += 1
                if self.recorder is not None:
                    truth = {i: (p.eta[n], p.nu[n], p.tau[n], p.tau_d[n])
                             for n, i in enumerate(p.ids)}
                    self.recorder.add_plant(k, eta0, truth, errors)
                self.next_step += 1

    def finish(self) -> None:
        self.drain()
        self.builder.channel = {"sent": self.channel_sent, "delivered": self.delivered,
                                "dropped": self.channel_dropped}
        self.builder.rejected = sum(self.rejected_by.values()) + self.own_rejected


class Progress:
    """A one-line live display: sim time, steps/s, real-time factor, broadcasts, in flight."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.start = time.monotonic()
        self.last = 0.0
        self.tty = sys.stderr.isatty()

    def show(self, step: int, broadcasts: dict[int, int], in_flight: int,
             force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self.last < (0.5 if self.tty else PROGRESS_EVERY_S):
            return
        self.last = now
        wall = max(now - self.start, 1e-9)
        sim = step * self.scenario.dt_s
        text = (f"step {step}/{self.scenario.steps}  t={sim:7.1f} s  {step / wall:6.1f} steps/s"
                f"  x{sim / wall:5.1f} real time  broadcasts "
                + " ".join(f"{i}:{n}" for i, n in broadcasts.items())
                + f"  in flight {in_flight}")
        if self.tty:
            sys.stderr.write("\r" + text[:200].ljust(120))
        else:
            sys.stderr.write(text + "\n")
        sys.stderr.flush()

    def done(self) -> None:
        if self.tty:
            sys.stderr.write("\n")


def run_in_process(scenario: Scenario, out_dir: Path, run_id: str, stop: threading.Event,
                   record: bool = True) -> dict:
    recorder = Recorder(out_dir / "run.rrd", scenario, run_id) if record else None
    progress = Progress(scenario)
    broadcasts = {i: 0 for i in scenario.follower_ids}

    def on_step(rec: inprocess.StepRecord) -> None:
        for i, out in rec.outputs.items():
            broadcasts[i] += int(out.triggered)
            if recorder is not None:
                recorder.add_telemetry(rec.k, i, out.triggered, out.interval, out.nu_ref,
                                       out.disturbance)
        if recorder is not None:
            recorder.add_plant(rec.k, rec.eta0, rec.truth, rec.errors)
            recorder.add_channel(rec.k, [d.delay for d in rec.deliveries], 0, rec.in_flight)
        progress.show(rec.k + 1, broadcasts, rec.in_flight)

    try:
        result = inprocess.run(scenario, on_step, stop=stop.is_set)
    finally:
        progress.done()
        if recorder is not None:
            recorder.close()
    return result


def run_processes(scenario: Scenario, scenario_path: Path, out_dir: Path, run_id: str,
                  stop: threading.Event, connect: str | None, deadline_s: float,
                  record: bool = True) -> tuple[dict, int]:
    """Runs the fleet as processes; returns (summary, exit status)."""
    start = time.perf_counter()
    router = None
    if connect is None:
        router, endpoint = bus.open_router()
    else:
        endpoint = connect
    children: list[Child] = []
    status = 0
    recorder = Recorder(out_dir / "run.rrd", scenario, run_id) if record else None
    collector = Collector(scenario, summary_mod.SummaryBuilder(scenario, "processes"), recorder)
    progress = Progress(scenario)
    try:
        with bus.Bus(endpoint, run_id, "supervisor", 0) as b:
            b.subscribe(topics.PLANT, collector.on_plant)
            b.subscribe(topics.TELEMETRY, collector.on_telemetry)
            b.subscribe(topics.CHANNEL, collector.on_channel)
            b.subscribe(topics.HEALTH, collector.on_health)
            b.declare_alive()
            roles = [("ocean", None), ("leader", None), ("channel", None)]
            roles += [("vehicle", i) for i in scenario.follower_ids]
            for role, ident in roles:
                cmd = child_command(role, ident, endpoint, run_id, scenario_path, scenario,
                                    deadline_s)
                children.append(spawn(role, ident, cmd, out_dir))
            write_processes(out_dir, run_id, endpoint, children)
            log.info("run %s on %s: %d processes, logs in %s", run_id, endpoint,
                     len(children), out_dir)
            ocean = children[0]
            while not stop.is_set():
                collector.drain()
                progress.show(collector.next_step, collector.builder.broadcasts,
                              collector.in_flight)
                failed = [c for c in children if c.popen.poll() not in (None, 0)
                          and not c.expected_exit]
                if failed:
                    for c in failed:
                        log.error("%s exited with status %s (see %s)", c.name,
                                  c.popen.returncode, c.log_path)
                    status = 1
                    break
                if ocean.popen.poll() is not None:
                    break
                time.sleep(0.05)
            if stop.is_set():
                log.warning("interrupted at step %d", collector.next_step)
                status = 130
            # Let the last messages arrive, then end whoever is left.
            wait_until = time.monotonic() + 2.0
            while time.monotonic() < wait_until and any(c.popen.poll() is None
                                                        for c in children):
                collector.drain()
                time.sleep(0.05)
            end_children(children)
            collector.own_rejected = b.rejected
            collector.finish()
    finally:
        end_children(children)
        progress.done()
        if recorder is not None:
            recorder.close()
        if router is not None:
            router.close()
    if status == 0 and collector.next_step < scenario.steps:
        log.error("the run ended at step %d of %d", collector.next_step, scenario.steps)
        status = 1
    result = collector.builder.build(time.perf_counter() - start)
    return result, status


def default_out_dir(scenario: Scenario) -> Path:
    return Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{scenario.name}"


def run_id_for(out_dir: Path) -> str:
    base = "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in out_dir.name)[:40]
    return f"{base or 'run'}-{os.getpid():x}{time.monotonic_ns() % 65536:04x}"
