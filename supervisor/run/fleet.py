"""The supervisor's child processes, and the faults it injects into them.

:class:`Fleet` starts every process of a run with :mod:`subprocess` (never fork after Zenoh is
open), each in its own session so that a Ctrl-C in the terminal reaches the supervisor only, and
each told the supervisor's PID so that it ends itself if the supervisor dies (uuvsim.node).
Faults act on vehicles by PID: ``kill`` (SIGKILL), ``restart`` (kill if running, start again
with ``--join``), ``stop`` (SIGSTOP: a hung vehicle) and ``cont`` (SIGCONT). The same actions
come from the command line (``python -m supervisor kill 3 [--at S]``, through the queryable of
:meth:`Fleet.answer`) or from the scenario's ``[[faults]]``. Every fault lands on an exact step:
it is scheduled (:meth:`Fleet.schedule`), the ocean holds the clock at that step (``--hold-at``
for the scenario's, the ``fault`` query for the terminal's, "next" for "now"), and the launcher
carries it out when the run reaches that step, then tells the ocean it is done.

Runs announce themselves in a registry folder (``registry_dir()``, private to the user), so that
the fault commands find the running supervisor by run id, or the only one running, and its
credentials. Each child is handed the path of its own credentials file in the environment
(:data:`uuvsim.access.CREDENTIALS_ENV`), never a secret on its command line.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from supervisor.run.options import RunOptions
from uuvsim import access, membership, topics
from uuvsim.files import write_json
from uuvsim.scenario import Scenario

log = logging.getLogger("supervisor")
#: How long children get to exit after SIGTERM before SIGKILL (s).
TERM_GRACE_S = 5.0
INFRASTRUCTURE = ("ocean", "leader", "channel")


@dataclass(frozen=True, order=True)
class FaultRecord:
    """A fault the supervisor carries out at a step of the run: scheduled, or done."""

    step: int
    #: Its place among the faults scheduled (those of one step are carried out in this order).
    order: int
    action: str          # kill | restart | stop | cont
    target: int
    source: str          # "scenario" or "command"
    #: What happened, once done ("" while scheduled).
    result: str = ""


@dataclass
class Child:
    role: str
    ident: int
    popen: subprocess.Popen
    log_path: Path
    expected_exit: bool = False
    stopped: bool = False
    #: Whether its exit was told to the run (Fleet.announce_exits).
    exit_told: bool = False

    @property
    def name(self) -> str:
        return self.role if self.role != "vehicle" else f"vehicle-{self.ident}"

    def state(self) -> str:
        if self.popen.poll() is not None:
            return f"exited ({self.popen.returncode})"
        return "stopped" if self.stopped else "running"


class Fleet:
    """Every child process of one run, guarded by a lock (fault commands come from Zenoh's
    threads while the main loop polls)."""

    def __init__(self, scenario: Scenario, scenario_path: Path, endpoint: str, run_id: str,
                 out_dir: Path, options: RunOptions):
        deadline_s, realtime = options.deadline_s, options.realtime
        credentials, tls, paused = options.credentials, options.tls, options.paused
        self.scenario = scenario
        self.scenario_path = scenario_path
        self.endpoint = endpoint
        self.run_id = run_id
        self.out_dir = out_dir
        self.deadline_s = deadline_s
        self.realtime = realtime
        #: The run's credentials folder (uuvsim.access), or None (a router without login).
        self.credentials = credentials
        #: Every child's login, read once (a run's own folder keeps only ``cli`` after start),
        #: and the private folder of the files handed to children (one per start, removed by
        #: the child once read: uuvsim.access.hand_over).
        self.logins: dict[str, tuple[str, str]] = {}
        self.handoff: Path | None = None
        if credentials is not None:
            names = [access.user(r, 0) for r in INFRASTRUCTURE] + [
                access.user("vehicle", i) for i in scenario.follower_ids]
            self.logins = {n: access.read(Path(credentials) / f"{n}.json") for n in names}
            self.handoff = handoff_dir(run_id)
        #: The Zenoh ids the supervisor drew for the sessions of its children (every start's):
        #: on the run's own router, any other session but a fault command's is foreign.
        self.zids: set[str] = set()
        self.tls = tls
        self.children: dict[str, Child] = {}
        self.retired: list[Child] = []
        self.lock = threading.RLock()
        self.progress_step = 0
        #: Faults to carry out, sorted by step and order; every fault carried out.
        self.scheduled: list[FaultRecord] = []
        self.done: list[FaultRecord] = []
        #: Called with a vehicle id before it is restarted or continued, and whether only if
        #: the ocean has dropped it (the launcher asks the ocean to hold the clock until it has
        #: joined); None: nothing to tell.
        self.before_restart: Callable[[int, bool], None] | None = None
        #: Asks the ocean to hold the clock for a fault at a step ("next": the next one) and
        #: returns that step; raises ValueError when the step has passed.
        self.hold_for_fault: Callable[[str], int] | None = None
        #: ``up --paused``: the ocean holds the clock at topics.PAUSE_STEP until ``resume``
        #: sets ``resume_requested`` (the launcher then tells the ocean, and sets ``paused``
        #: False).
        self.paused = paused
        self.resume_requested = False
        #: Tells the run that (role, id)'s one process is now this PID (0: none; it exited),
        #: so that no other token of its login counts as its liveliness (uuvsim.node.Liveness).
        self.tell_incarnation: Callable[[str, int, int], None] | None = None

    # --- starting ----------------------------------------------------------------------------

    def command(self, role: str, ident: int | None, join: bool = False) -> list[str]:
        cmd = [sys.executable, "-m", role, "--connect", self.endpoint, "--run", self.run_id,
               "--scenario", str(self.scenario_path), "--deadline", repr(self.deadline_s),
               "--supervisor-pid", str(os.getpid())]
        if ident is not None:
            cmd += ["--id", str(ident)]
        if join:
            cmd.append("--join")
        if self.realtime is not None and role == "ocean":
            cmd += ["--realtime", repr(self.realtime)]
        steps = sorted({f.step for f in self.scheduled})
        if role == "ocean" and steps and self.realtime is None:
            cmd += ["--hold-at", ",".join(map(str, steps))]
        if role == "ocean" and self.paused:
            cmd.append("--paused")
        if self.realtime is not None and role in ("vehicle", "channel"):
            cmd.append("--realtime")
        if self.tls is not None:
            cmd += ["--tls", *map(str, self.tls)]
        return cmd

    def environment(self, role: str, ident: int | None) -> dict[str, str]:
        """The child's environment: ours, with the path of a credentials file written for this
        start (its login and the Zenoh id it opens with), which the child removes once read."""
        env = dict(os.environ)
        env.pop(access.CREDENTIALS_ENV, None)
        if self.handoff is not None:
            zid = access.new_zid()
            with self.lock:
                self.zids.add(zid)
            login = self.logins[access.user(role, 0 if ident is None else ident)]
            env[access.CREDENTIALS_ENV] = str(access.hand_over(self.handoff, login, zid))
        return env

    def spawn(self, role: str, ident: int | None, join: bool = False) -> Child:
        name = role if ident is None else f"{role}-{ident}"
        log_path = self.out_dir / f"{name}.log"
        with open(log_path, "ab") as handle:
            popen = subprocess.Popen(self.command(role, ident, join), stdout=handle,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     start_new_session=True,
                                     env=self.environment(role, ident))
        child = Child(role, 0 if ident is None else ident, popen, log_path)
        with self.lock:
            old = self.children.get(child.name)
            if old is not None:
                old.exit_told = True      # its successor's PID says it
                self.retired.append(old)
            self.children[child.name] = child
        self.write_processes()
        if self.tell_incarnation is not None:
            self.tell_incarnation(child.role, child.ident, popen.pid)
        return child

    def announce_exits(self) -> None:
        """Tells the run of every child that has exited since the last call (and has no
        successor yet): it has no process now, whatever tokens its login still holds."""
        with self.lock:
            gone = [c for c in self.children.values()
                    if not c.exit_told and c.popen.poll() is not None]
            for c in gone:
                c.exit_told = True
        if self.tell_incarnation is not None:
            for c in gone:
                self.tell_incarnation(c.role, c.ident, 0)

    def start_all(self, names: set[str] | None = None) -> None:
        """Starts every process of the run, or those of ``names`` (ocean, vehicle-3, ...)."""
        for role in INFRASTRUCTURE:
            if names is None or role in names:
                self.spawn(role, None)
        for i in self.scenario.follower_ids:
            if names is None or f"vehicle-{i}" in names:
                self.spawn("vehicle", i)

    def write_processes(self) -> None:
        """``processes.json``: run id, router endpoint and every child's PID (for the fault
        commands, and for tests that must clean up even after a supervisor crash)."""
        with self.lock:
            data = {"run": self.run_id, "endpoint": self.endpoint,
                    "credentials": None if self.credentials is None else str(self.credentials),
                    "supervisor_pid": os.getpid(),
                    "children": {c.name: c.popen.pid for c in self.children.values()},
                    "retired": [c.popen.pid for c in self.retired]}
        write_json(self.out_dir / "processes.json", data)

    # --- faults ------------------------------------------------------------------------------

    def _vehicle(self, i: int) -> Child:
        if i not in self.scenario.follower_ids:
            raise ValueError(f"no vehicle {i} in this run (followers: "
                             f"{list(self.scenario.follower_ids)})")
        if f"vehicle-{i}" not in self.children:
            raise ValueError(f"vehicle {i} was not started by this supervisor (another host's)")
        return self.children[f"vehicle-{i}"]

    def kill(self, i: int) -> str:
        with self.lock:
            c = self._vehicle(i)
            if c.popen.poll() is not None:
                return f"vehicle {i} is not running"
            c.expected_exit = True
            c.popen.kill()
        c.popen.wait()
        log.warning("fault: killed vehicle %d (pid %d)", i, c.popen.pid)
        return f"killed vehicle {i} (pid {c.popen.pid})"

    def restart(self, i: int) -> str:
        with self.lock:
            c = self._vehicle(i)
            if c.popen.poll() is None:
                self.kill(i)
            if self.before_restart is not None:
                self.before_restart(i, False)
            new = self.spawn("vehicle", i, join=True)
        log.warning("fault: restarted vehicle %d (pid %d)", i, new.popen.pid)
        return f"restarted vehicle {i} (pid {new.popen.pid})"

    def _signal(self, i: int, sig: signal.Signals, verb: str) -> str:
        with self.lock:
            c = self._vehicle(i)
            if c.popen.poll() is not None:
                return f"vehicle {i} is not running"
            c.popen.send_signal(sig)
            c.stopped = sig == signal.SIGSTOP
        log.warning("fault: %s vehicle %d (%s)", verb, i, sig.name)
        return f"{verb} vehicle {i} ({sig.name})"

    def stop(self, i: int) -> str:
        return self._signal(i, signal.SIGSTOP, "stopped")

    def cont(self, i: int) -> str:
        with self.lock:
            c = self._vehicle(i)
            if c.stopped and c.popen.poll() is None and self.before_restart is not None:
                self.before_restart(i, True)   # if it was dropped, it joins again: hold for it
        return self._signal(i, signal.SIGCONT, "continued")

    def status(self) -> dict:
        with self.lock:
            return {"run": self.run_id, "scenario": self.scenario.name,
                    "step": self.progress_step, "steps": self.scenario.steps,
                    "dt_s": self.scenario.dt_s, "paused": self.paused,
                    "processes": {c.name: {"pid": c.popen.pid, "state": c.state()}
                                  for c in self.children.values()},
                    "faults": [{"step": f.step, "action": f.action, "target": f.target,
                                "source": f.source, "result": f.result} for f in self.done]}

    ACTIONS = membership.VEHICLE_FAULTS

    def _check(self, action: str, target: int) -> None:
        if action not in self.ACTIONS:
            raise ValueError(f"unknown action {action!r} (one of {', '.join(self.ACTIONS)})")
        if target not in self.scenario.follower_ids:
            raise ValueError(f"no vehicle {target} in this run (followers: "
                             f"{list(self.scenario.follower_ids)})")

    def schedule(self, step: int, action: str, target: int, source: str) -> None:
        """Adds a fault to carry out when the run reaches ``step``."""
        self._check(action, target)
        with self.lock:
            self.scheduled.append(FaultRecord(step, len(self.scheduled), action, target, source))
            self.scheduled.sort()

    def due(self, step: int) -> list[FaultRecord]:
        """Takes the scheduled faults of steps up to ``step``, in order."""
        with self.lock:
            out = [f for f in self.scheduled if f.step <= step]
            self.scheduled = [f for f in self.scheduled if f.step > step]
        return out

    def act(self, fault: FaultRecord) -> str:
        """Carries out a scheduled fault now (the ocean holds the clock at its step)."""
        handlers = {"kill": self.kill, "restart": self.restart, "stop": self.stop,
                    "cont": self.cont}
        try:
            text = handlers[fault.action](fault.target)
        except ValueError as err:       # e.g. a vehicle another host runs
            text = f"not done: {err}"
        with self.lock:
            self.done.append(dataclasses.replace(fault, result=text))
        return text

    def answer(self, parameters: str) -> bytes:
        """The supervisor's queryable: ``action=status``, ``action=resume`` (a paused run), or
        ``action=kill&target=3`` with ``at=<step>|next`` (default next) and, for a stop,
        ``for=<steps>`` (then a cont)."""
        fields = topics.query_fields(parameters)
        try:
            action = fields.get("action", "")
            if action == "status":
                return json.dumps(self.status()).encode()
            if action == "resume":
                with self.lock:
                    if not self.paused or self.resume_requested:
                        raise ValueError("the run is not paused")
                    self.resume_requested = True
                return json.dumps({"ok": f"resumed at step {topics.PAUSE_STEP}"}).encode()
            target = int(fields.get("target", ""))
            duration = int(fields.get("for", "0"))
            self._check(action, target)
            if duration and action != "stop":
                raise ValueError("--for is for stop only")
            if self.hold_for_fault is None:
                raise ValueError("this run takes no faults from the terminal")
            step = self.hold_for_fault(fields.get("at", "next"))
            self.schedule(step, action, target, "command")
            if duration > 0:
                self.schedule(step + duration, "cont", target, "command")
                self.hold_for_fault(str(step + duration))
            t = step * self.scenario.dt_s
            return json.dumps({"ok": f"{action} vehicle {target} at step {step} (t = {t:g} s)",
                               "step": step}).encode()
        except (ValueError, KeyError) as err:
            return json.dumps({"error": str(err)}).encode()

    # --- health and the end ------------------------------------------------------------------

    def unexpected_exits(self) -> list[Child]:
        with self.lock:
            return [c for c in self.children.values()
                    if c.popen.poll() not in (None, 0) and not c.expected_exit]

    def end(self, grace_s: float = TERM_GRACE_S) -> None:
        """SIGCONT and SIGTERM every child still running, then SIGKILL those that outlive
        ``grace_s``; only our own children, by PID."""
        with self.lock:
            everyone = list(self.children.values()) + self.retired
        for c in everyone:
            if c.popen.poll() is None:
                c.expected_exit = True
                if c.stopped:
                    c.popen.send_signal(signal.SIGCONT)
                c.popen.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for c in everyone:
            try:
                c.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.popen.kill()
                c.popen.wait()


# --- the registry of running supervisors ----------------------------------------------------


def registry_dir() -> Path:
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    path = Path(base) / f"uuvf-{os.getuid()}"
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    return path


def register(run_id: str, endpoint: str, out_dir: Path,
             credentials: Path | None = None) -> Path:
    path = registry_dir() / f"{run_id}.json"
    write_json(path, {"run": run_id, "endpoint": endpoint, "pid": os.getpid(),
                       "out": str(out_dir.resolve()),
                       "credentials": None if credentials is None else str(credentials)})
    return path


def credentials_dir(run_id: str) -> Path:
    """Where a run's own router keeps its credentials: a private folder of the registry."""
    return registry_dir() / f"{run_id}.credentials"


def handoff_dir(run_id: str) -> Path:
    """The private folder of the credentials files a run's supervisor hands its children."""
    path = registry_dir() / f"{run_id}.handoff"
    path.mkdir(mode=0o700, exist_ok=True)
    os.chmod(path, 0o700)
    (path / OWNER).write_text(str(os.getpid()))
    return path


#: The file in a run's private folders that holds its supervisor's PID.
OWNER = "owner.pid"


def remove_stale_secrets() -> list[Path]:
    """Removes the credentials and hand-over folders of runs whose supervisor is gone (killed
    before it could clean up); returns them. A folder without an owner file is left alone."""
    removed = []
    for path in sorted(registry_dir().glob("*.credentials")) + sorted(
            registry_dir().glob("*.handoff")):
        try:
            os.kill(int((path / OWNER).read_text()), 0)
        except ProcessLookupError:
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
        except (OSError, ValueError):
            continue
    return removed


def running() -> list[dict]:
    """The registered runs whose supervisor is still alive (stale entries, and the credentials
    a killed supervisor left behind, are removed)."""
    out = []
    for path in sorted(registry_dir().glob("*.json")):
        try:
            entry = json.loads(path.read_text())
            os.kill(int(entry["pid"]), 0)
        except ProcessLookupError:
            path.unlink(missing_ok=True)
            shutil.rmtree(credentials_dir(path.stem), ignore_errors=True)
            continue
        except (OSError, ValueError, KeyError):
            continue
        out.append(entry)
    return out
