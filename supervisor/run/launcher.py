"""``supervisor up``: runs a scenario as one OS process per role, or in-process, and records it.

The supervisor opens the Zenoh router on 127.0.0.1 (kernel-chosen port), with per-run
credentials and the run's access control (uuvsim.access), unless ``--connect`` names an
existing router (then ``--credentials`` is that router's folder, from ``supervisor router``). It
starts ``ocean``, ``leader``, ``channel`` and one ``vehicle`` per follower (supervisor.run.fleet),
and subscribes to ``plant``, ``telemetry``, ``channel`` and ``health`` (supervisor.run.collector):
it is the only writer of ``run.rrd`` and ``summary.json``. Children are ended by their PIDs
(SIGTERM, then SIGKILL), also when the supervisor is interrupted; their logs are ``<role>.log``
in the run folder.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from supervisor.results import summary as summary_mod
from supervisor.results.series import SeriesWriter
from supervisor.run.collector import Collector, Progress
from supervisor.run.fleet import OWNER, Fleet, credentials_dir, register, remove_stale_secrets
from supervisor.run.options import RunOptions
from uuvsim import access, bus, codec, node, topics
from uuvsim import scenario as scenario_mod
from uuvsim.scenario import Scenario

if TYPE_CHECKING:   # imported by _recorder, for a run that records
    from supervisor.results.recording import Recorder

log = logging.getLogger("supervisor")
#: How often the supervisor lists the sessions on its router (s); one that is none of the
#: run's processes is reported at the first look (SessionWatch).
SESSION_CHECK_S = 2.0


def _recorder(out_dir: Path, scenario: Scenario, run_id: str,
              record: bool) -> Recorder | None:
    """The run's Recorder (``out_dir/run.rrd``), or None for a run without a recording. rerun
    is imported here, not with this module: its import takes about 0.45 s of CPU, which a run
    without a recording (most of the tests, sweeps with ``--no-record``) need not spend."""
    if not record:
        return None
    from supervisor.results.recording import Recorder

    return Recorder(out_dir / "run.rrd", scenario, run_id)


def run_in_process(scenario: Scenario, out_dir: Path, run_id: str, stop: threading.Event,
                   record: bool = True) -> dict:
    # imported here: the controllers' modules (casadi among them) are the supervisor's only
    # for an in-process run; through the processes they are the vehicles'
    from supervisor.reference import inprocess

    recorder = _recorder(out_dir, scenario, run_id, record)
    progress = Progress(scenario)
    series = SeriesWriter(scenario)
    broadcasts = {i: 0 for i in scenario.follower_ids}

    def on_step(rec: inprocess.StepRecord) -> None:
        series.add_plant(rec.k, rec.eta0, rec.truth, rec.errors, rec.silent, rec.late)
        series.add_deliveries(rec.k, rec.deliveries)
        for i, out in rec.outputs.items():
            series.add_control(rec.k, i, out.triggered, out.interval, out.fallback,
                               out.nu_ref, out.disturbance, out.costs, out.lost_link,
                               out.outer_iterations)
            broadcasts[i] += int(out.triggered)
            if recorder is not None:
                recorder.add_telemetry(rec.k, i, out.triggered, out.interval, out.nu_ref,
                                       out.disturbance, out.lost_link)
        if recorder is not None:
            recorder.add_plant(rec.k, rec.eta0, rec.truth, rec.errors)
            recorder.add_channel(rec.k, rec.deliveries, rec.totals, rec.in_flight, rec.events)
        progress.show(rec.k + 1, broadcasts, rec.in_flight)

    result = None
    try:
        result = inprocess.run(scenario, on_step, stop=stop.is_set)
        series.write(out_dir / "series.parquet")
    finally:
        progress.done()
        if recorder is not None:
            if result is not None:
                recorder.add_events(result)
            recorder.close()
    return result


def run_processes(scenario: Scenario, scenario_path: Path, out_dir: Path, run_id: str,
                  stop: threading.Event, options: RunOptions) -> tuple[dict, int]:
    """Runs the fleet as processes; returns (summary, exit status).

    The run ends when the ocean finishes, on Ctrl-C/SIGTERM (status 130), or when the ocean or
    the channel dies (status 1). A vehicle that dies unexpectedly is logged and the run goes on
    without it (status 1 at the end); the leader likewise. ``options.only``: the names of the
    processes to start (None: all); the others are someone else's (other hosts), and the run
    ends when the ocean's last plant message has come. ``options.paused``: the ocean holds the
    clock at topics.PAUSE_STEP until ``supervisor resume``.
    """
    connect, deadline_s, record = options.connect, options.deadline_s, options.record
    realtime, credentials, only = options.realtime, options.credentials, options.only
    start = time.perf_counter()
    for path in remove_stale_secrets():
        log.warning("removed %s, left by a supervisor that was killed", path)
    router = own_credentials = None
    if connect is None:
        if credentials is None:
            own_credentials = credentials = access.write(credentials_dir(run_id),
                                                         access.users(scenario.follower_ids))
            (credentials / OWNER).write_text(str(os.getpid()))
        router, endpoint = bus.open_router(credentials=credentials,
                                           acl=access.acl(run_id, scenario.follower_ids),
                                           lease_ms=node.lease_for(deadline_s))
    else:
        endpoint = connect
    status = 0
    recorder = _recorder(out_dir, scenario, run_id, record)
    collector = Collector(scenario, summary_mod.SummaryBuilder(scenario, "processes"), recorder,
                          SeriesWriter(scenario), lockstep=realtime is None)
    progress = Progress(scenario)
    if realtime is not None:
        deadline_s = min(deadline_s, scenario.dt_s / realtime)  # nobody waits past a tick
    fleet = Fleet(scenario, scenario_path, endpoint, run_id, out_dir,
                  dataclasses.replace(options, deadline_s=deadline_s, credentials=credentials))
    login = None if credentials is None else credentials / "supervisor.json"
    for f in scenario.faults:
        if f.action != "outage":   # outages are the channel's (channel.core)
            fleet.schedule(f.step(scenario.dt_s), f.action, f.target, "scenario")
    registration = result = None
    reported: set[int] = set()
    try:
        with bus.Bus(endpoint, run_id, "supervisor", 0, login,
                     bus.Tls(*options.tls) if options.tls else None) as b:
            b.subscribe(topics.PLANT, collector.on_plant)
            b.subscribe(topics.TELEMETRY, collector.on_telemetry)
            b.subscribe(topics.CHANNEL, collector.on_channel)
            b.subscribe(topics.HEALTH, collector.on_health)
            b.subscribe(topics.CONTROL, collector.on_control)
            b.queryable(topics.SUPERVISOR_QUERY, fleet.answer)
            fleet.before_restart = lambda i, if_dropped: _hold_clock(b, i, if_dropped)
            fleet.hold_for_fault = lambda at: _hold_for_fault(b, at)
            fleet.tell_incarnation = lambda role, i, pid: b.publish(
                topics.CONTROL, None, collector.next_step,
                codec.Control(action=topics.INCARNATION, target=i, value=pid, text=role))
            b.declare_alive()
            if own_credentials is not None:
                # the router, this session and the fleet have read what they need: a child
                # taken over later finds only the fault commands' login (and its own is gone)
                for path in own_credentials.iterdir():
                    if path.name not in (f"{access.CLI}.json", OWNER):
                        path.unlink()
            fleet.start_all(only)
            registration = register(run_id, endpoint, out_dir, credentials)
            cli_login = None if credentials is None else access.read(
                credentials / f"{access.CLI}.json")
            sessions = SessionWatch(router, fleet, str(b.session.zid()),
                                    None if cli_login is None else cli_login[1])
            log.info("run %s on %s: %d processes, logs in %s", run_id, endpoint,
                     len(fleet.children), out_dir)
            if options.paused:
                log.warning("paused at step %d: schedule faults, then 'python -m supervisor "
                            "resume --run %s'", topics.PAUSE_STEP, run_id)
            while not stop.is_set():
                collector.drain()
                fleet.announce_exits()
                sessions.check()
                fleet.progress_step = collector.next_step
                progress.show(collector.next_step, collector.builder.broadcasts,
                              collector.in_flight)
                acted = set()
                for fault in fleet.due(collector.next_step):
                    log.warning("fault at step %d (t = %.1f s, %s): %s vehicle %d", fault.step,
                                fault.step * scenario.dt_s, fault.source, fault.action,
                                fault.target)
                    fleet.act(fault)
                    acted.add(fault.step)
                if fleet.resume_requested and fleet.paused:
                    log.warning("resumed at step %d", topics.PAUSE_STEP)
                    acted.add(topics.PAUSE_STEP)
                    fleet.paused = False
                for step in sorted(acted):   # the ocean holds the clock there until now
                    b.publish(topics.CONTROL, None, step,
                              codec.Control(action=topics.FAULT_DONE, target=0, value=step,
                                            text=""))
                failed = [c for c in fleet.unexpected_exits() if c.popen.pid not in reported]
                for c in failed:
                    reported.add(c.popen.pid)
                    log.error("%s exited with status %s (see %s)", c.name,
                              c.popen.returncode, c.log_path)
                    status = 1
                if any(c.role in ("ocean", "channel") for c in failed):
                    log.error("the run cannot go on without the %s: ending it at step %d",
                              " and the ".join(c.role for c in failed
                                               if c.role in ("ocean", "channel")),
                              collector.next_step)
                    break
                ocean = fleet.children.get("ocean")
                if ocean is not None and ocean.popen.poll() is not None:
                    break
                if ocean is None and collector.next_step >= scenario.steps:
                    break
                time.sleep(0.05)
            if stop.is_set():
                log.warning("interrupted at step %d", collector.next_step)
                status = 130
            # Let the last messages arrive, then end whoever is left.
            wait_until = time.monotonic() + 2.0
            while time.monotonic() < wait_until and any(
                    c.popen.poll() is None for c in fleet.children.values()):
                collector.drain()
                time.sleep(0.05)
            fleet.end()
            for cause, n in b.rejected_by.items():
                collector.own_rejected[cause] += n
            collector.builder.foreign_sessions = len(sessions.reported)
            for f in fleet.done:
                collector.builder.add_fault(f.step, f.action, f.target, f.source)
            collector.finish({(f.step, f.target) for f in fleet.done
                              if f.action in ("kill", "restart")})
            result = collector.builder.build(time.perf_counter() - start)
            collector.series.write(out_dir / "series.parquet")
    finally:
        fleet.end()
        progress.done()
        if recorder is not None:
            if result is not None:
                recorder.add_events(result)
            recorder.close()
        if router is not None:
            router.close()
        if own_credentials is not None:
            shutil.rmtree(own_credentials, ignore_errors=True)
        if fleet.handoff is not None:
            shutil.rmtree(fleet.handoff, ignore_errors=True)
        if registration is not None:
            registration.unlink(missing_ok=True)
    if status == 0 and collector.next_step < scenario.steps:
        log.error("the run ended at step %d of %d", collector.next_step, scenario.steps)
        status = 1
    return result, status


class SessionWatch:
    """Reports sessions on the run's own router that are none of the run's processes, from the
    first look: someone logged in with a process's credentials (Zenoh's access control drops
    what they may not say without telling anyone; this at least says that they are there).
    The run's own are known by the ids the supervisor drew for its children (Fleet.zids), its
    own, and those that prove the ``cli`` password (a fault command's: access.cli_zid), never
    by what a session says of itself."""

    def __init__(self, router, fleet: Fleet, own_zid: str, cli_password: str | None):
        self.router, self.fleet, self.own = router, fleet, own_zid
        self.cli_password = cli_password
        self.reported: list[str] = []
        self.next_check = time.monotonic()

    def _known(self, zid: str) -> bool:
        with self.fleet.lock:
            if zid == self.own or zid in self.fleet.zids:
                return True
        return self.cli_password is not None and access.is_cli_zid(zid, self.cli_password)

    def check(self) -> None:
        if self.router is None or time.monotonic() < self.next_check:
            return
        self.next_check = time.monotonic() + SESSION_CHECK_S
        for zid in sorted(bus.router_sessions(self.router)):
            if zid not in self.reported and not self._known(zid):
                self.reported.append(zid)
                log.warning("a session that is none of this run's processes is on its router "
                            "(zenoh id %s): someone holds this run's credentials", zid)


def _hold_clock(b: bus.Bus, i: int, if_dropped: bool) -> None:
    """Asks the ocean to hold the clock until vehicle i has (re)joined (topics.HOLD_QUERY);
    ``if_dropped``: only if the ocean has dropped it (a continued vehicle that was not)."""
    query = f"id={i}" + ("&if=dropped" if if_dropped else "")
    if b.ask(topics.HOLD_QUERY, query, timeout_s=2.0) is None:
        log.warning("the ocean did not answer the hold request for vehicle %d", i)


def _hold_for_fault(b: bus.Bus, at: str) -> int:
    """Asks the ocean to hold the clock at step ``at`` ("next": its next step) for a fault;
    returns the step, or raises ValueError with the ocean's reason."""
    reply = b.ask(topics.FAULT_QUERY, f"step={at}", timeout_s=5.0)
    if reply is None:
        raise ValueError("the ocean did not answer (is the run still going?)")
    answer = json.loads(reply)
    if "error" in answer:
        raise ValueError(answer["error"])
    return int(answer["step"])


class RunFolderError(ValueError):
    """A run folder that would overwrite something."""


def start(scenario: Scenario, out_dir: Path | None = None, *, in_process: bool = False,
          options: RunOptions | None = None, stop: threading.Event | None = None,
          run_id: str | None = None) -> tuple[Path, dict, int]:
    """What ``supervisor up`` does with a resolved scenario, for the command line and
    supervisor.api alike: a new run folder (``out_dir``, by default runs/<time>-<name>; one
    that holds anything is refused with RunFolderError, nothing overwritten), the scenario it
    ran (``scenario.json``, which the processes load), the run in-process or through the
    processes (run_in_process, which takes only ``options.record``, or run_processes), and
    ``summary.json``.
    Returns (the folder, the summary, the exit status)."""
    options = options or RunOptions()
    out_dir = out_dir or default_out_dir(scenario)
    if out_dir.exists() and any(out_dir.iterdir()):
        raise RunFolderError(f"{out_dir}: folder exists and is not empty (choose another; "
                             f"nothing was overwritten)")
    out_dir.mkdir(parents=True, exist_ok=True)
    path = scenario_mod.write_json(scenario, out_dir / "scenario.json")
    run_id = run_id or run_id_for(out_dir)
    stop = stop or threading.Event()
    if in_process:
        result = run_in_process(scenario, out_dir, run_id, stop, options.record)
        status = 130 if stop.is_set() else 0
    else:
        result, status = run_processes(scenario, path, out_dir, run_id, stop, options)
    summary_mod.write(result, out_dir)
    return out_dir, result, status


def default_out_dir(scenario: Scenario) -> Path:
    return Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{scenario.name}"


def run_id_for(out_dir: Path) -> str:
    base = "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in out_dir.name)[:40]
    return f"{base or 'run'}-{os.getpid():x}{time.monotonic_ns() % 65536:04x}"
