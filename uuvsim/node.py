"""What every process shell shares: its command-line flags, logging, signals and the step barrier.

A process is ``python -m <role> --connect ENDPOINT --run RUN --scenario NAME|PATH [...]``. It
builds its pure core, opens a :class:`uuvsim.bus.Bus`, subscribes, declares its liveliness
token (only then can others count on it), and steps in lockstep (docs/architecture.md section 2).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path

from uuvsim import access, bus, codec, membership, scenario, topics

#: Default wall-clock deadline of one wait (s): a producer silent for longer is skipped.
DEFAULT_DEADLINE_S = 5.0
#: How long processes wait at start for the others to appear (s).
START_TIMEOUT_S = 60.0
#: How often a child checks that its supervisor is still there (s).
PARENT_POLL_S = 0.2
#: A process reports its count of rejected messages every this many steps, and at its end.
HEALTH_EVERY = 25


class Parser(argparse.ArgumentParser):
    """argparse with one clear error line (no usage dump) and exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def parser(role: str, description: str) -> argparse.ArgumentParser:
    p = Parser(prog=f"python -m {role}", description=description)
    p.add_argument("--connect", required=True, help="Zenoh endpoint of the router, "
                   "e.g. tcp/127.0.0.1:7447")
    p.add_argument("--run", required=True, type=run_id_arg,
                   help="run id (key namespace)")
    p.add_argument("--scenario", required=True, help="scenario name, TOML path, or a run's "
                   "scenario.json (what the supervisor passes: the scenario resolved)")
    p.add_argument("--seed", type=int, help="override the scenario's seed")
    p.add_argument("--duration", type=float, help="cut the scenario short (s)")
    p.add_argument("--solver", choices=scenario.SOLVERS,
                   help="override the scenario's outer NMPC solver (controller.solver)")
    p.add_argument("--deadline", type=float, default=DEFAULT_DEADLINE_S,
                   help="wall-clock deadline of every wait (s)")
    p.add_argument("--start-step", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--supervisor-pid", type=int, help="end when this process (the parent "
                   "that started us) is gone")
    p.add_argument("--credentials", type=Path, default=os.environ.get(access.CREDENTIALS_ENV),
                   help=f"this process's credentials file (default: ${access.CREDENTIALS_ENV}; "
                   f"none: connect without logging in)")
    p.add_argument("--tls", nargs=3, type=Path, metavar=("CERT", "KEY", "CA"),
                   help="mutual TLS for a tls/ endpoint: this side's certificate and key, "
                   "and the CA")
    p.add_argument("--log-level", default="INFO")
    return p


def run_id_arg(text: str) -> str:
    """argparse type of a run id (topics.check_run_id)."""
    try:
        return topics.check_run_id(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def load_scenario(args: argparse.Namespace, p: argparse.ArgumentParser) -> scenario.Scenario:
    """The scenario with overrides; a bad one ends the process with one line and status 2."""
    try:
        return scenario.with_overrides(scenario.load(args.scenario), args.seed, args.duration,
                                       args.solver)
    except scenario.ScenarioError as err:
        p.exit(2, f"{p.prog}: error: {err}\n")


def setup_logging(level: str, role: str, ident: int | None = None) -> logging.Logger:
    name = role if ident is None else f"{role}-{ident}"
    logging.basicConfig(level=level.upper(), stream=sys.stderr,
                        format=f"%(asctime)s {name} %(levelname)s %(message)s")
    return logging.getLogger(name)


class Stopper:
    """Turns SIGTERM and SIGINT into a flag the step loop polls, so the session always closes.

    With ``parent_pid`` (the supervisor that started us) it also sets the flag when that parent
    is gone, so that a SIGKILLed supervisor leaves no orphan behind.
    """

    def __init__(self, parent_pid: int | None = None):
        self.event = threading.Event()
        signal.signal(signal.SIGTERM, self._handle)
        signal.signal(signal.SIGINT, self._handle)
        if parent_pid is not None:
            threading.Thread(target=self._watch, args=(parent_pid,), daemon=True).start()

    def _watch(self, parent_pid: int) -> None:
        while not self.event.is_set():
            if os.getppid() != parent_pid:
                logging.getLogger(__name__).error("the supervisor (pid %d) is gone: ending",
                                                  parent_pid)
                self.event.set()
                return
            time.sleep(PARENT_POLL_S)

    def _handle(self, *_):
        self.event.set()

    def __bool__(self) -> bool:
        return self.event.is_set()


#: How long a producer that just died is still waited for (s): its last messages and the news
#: of its death travel on different Zenoh threads, and the death may be seen first.
DEATH_GRACE_S = 0.25
#: How long a process that has lost sight of the ocean or the channel waits for them to come
#: back (s) before it ends: its own Zenoh session may just have been reset (a process that was
#: stopped loses its session; on SIGCONT every token is first seen to leave, then to return).
RECONNECT_GRACE_S = 5.0


#: Steps beyond T_max by which a message may lead the step its receiver is at (a join a few
#: steps ahead, the channel's inbox of the next step, a publication racing its clock).
STEP_LEAD_MARGIN = 10


class StepWindow:
    """The steps a lockstep process accepts messages for: 0 to its reference step + T_max +
    STEP_LEAD_MARGIN. The reference is the process's own step, or the newest step of the
    ocean's clock it has heard (:meth:`advance`), whichever is later.

    A message stamped beyond can only be forged or corrupt: it is rejected and counted
    (Bus.subscribe ``steps``), never taken for "the run went on without me".
    """

    def __init__(self, scenario, start_step: int):
        self.lead = scenario.channel.t_max + STEP_LEAD_MARGIN
        self.reference = start_step
        #: The newest step of the ocean's clock heard (-1: none yet).
        self.clock = -1

    def advance(self, step: int) -> None:
        self.reference = max(self.reference, step)

    def on_clock(self, step: int) -> None:
        self.clock = max(self.clock, step)
        self.advance(step)

    def __call__(self, step: int) -> bool:
        return 0 <= step <= self.reference + self.lead


class Liveness:
    """Which processes of the run are alive now, from their liveliness tokens.

    A process is alive while at least one of its incarnations' tokens is: the tokens are kept
    as sets, so that a token seen twice (a session reset replays them) is counted once.
    """

    def __init__(self, mailbox: bus.Mailbox, on_death=None):
        self.mailbox = mailbox
        self.on_death = on_death
        self._tokens: dict[tuple[str, int], set[str]] = {}
        self._died_at: dict[tuple[str, int], float] = {}
        #: (role, id) -> the PID of its one process, as its supervisor said (0: none now).
        self._pid: dict[tuple[str, int], int] = {}

    def _counts(self, key: tuple[str, int], incarnation: str) -> bool:
        pid = self._pid.get(key)
        return pid is None or incarnation.split("-", 1)[0] == str(pid)

    def on_change(self, role: str, ident: int, incarnation: str, alive: bool) -> None:
        with self.mailbox.cond:
            key = (role, ident)
            tokens = self._tokens.setdefault(key, set())
            before = bool(tokens)
            if alive and self._counts(key, incarnation):
                tokens.add(incarnation)
            else:
                tokens.discard(incarnation)
            self._settle(key, before)

    def incarnation(self, role: str, ident: int, pid: int) -> None:
        """The supervisor says that (role, id)'s one process is ``pid`` (0: it has none now,
        it exited): only that process's token counts (uuvsim.bus.Bus.declare_alive names it by
        its PID), so that an extra token of the same login cannot hide a death (issue 21)."""
        with self.mailbox.cond:
            key = (role, ident)
            self._pid[key] = pid
            tokens = self._tokens.get(key, set())
            self._tokens[key] = {t for t in tokens if self._counts(key, t)}
            self._settle(key, bool(tokens))

    def _settle(self, key: tuple[str, int], before: bool) -> None:
        if before and not self._tokens[key]:
            self._died_at[key] = time.monotonic()
            if self.on_death is not None:
                self.on_death(*key)
        self.mailbox.cond.notify_all()

    def recently_died(self, role: str, ident: int) -> bool:
        died = self._died_at.get((role, ident))
        return died is not None and time.monotonic() - died < DEATH_GRACE_S

    def alive(self, role: str, ident: int) -> bool:
        return bool(self._tokens.get((role, ident)))

    def expected(self, role: str, ident: int) -> bool:
        """Alive, or died less than DEATH_GRACE_S ago: a producer to wait for."""
        return self.alive(role, ident) or self.recently_died(role, ident)

    def wait_for(self, members: list[tuple[str, int]], timeout_s: float) -> bool:
        """Waits until every (role, id) in ``members`` is alive; True if they all are."""
        return self.mailbox.wait(lambda: all(self.alive(r, i) for r, i in members), timeout_s)

    def gone(self, members: list[tuple[str, int]],
             grace_s: float = RECONNECT_GRACE_S) -> list[tuple[str, int]]:
        """The members that are not alive and do not come back within ``grace_s``."""
        self.wait_for(members, grace_s)
        return [m for m in members if not self.alive(*m)]


class Membership:
    """Which vehicles take part in step k (for the ocean and the channel), by the rules of
    uuvsim.membership, under the mailbox's lock (Zenoh's threads call in).

    Every vehicle of the scenario is a member from the first step. One whose process exits
    leaves (after the grace period for its last messages); one that misses a deadline is
    dropped (:meth:`drop`); one that (re)starts, or comes back, takes part again only from the
    step it was given when it asked to join (:data:`uuvsim.topics.JOIN_QUERY`). Every departure
    is a membership.Change stamped with the step ``now()`` gives (the process's current step),
    and ``on_left`` is told of it.
    """

    def __init__(self, live: Liveness, ids, start_step: int, now, on_left=None):
        self.live = live
        self.members = membership.Members(ids, start_step)
        self.on_left = on_left
        self.now = now
        live.on_death = self._on_death

    @property
    def left(self) -> set[int]:
        return self.members.left

    def _leave(self, i: int, cause: str) -> None:
        with self.live.mailbox.cond:
            change = self.members.leave(i, self.now(), cause)
        if change is not None and self.on_left is not None:
            self.on_left(change)

    def _on_death(self, role: str, ident: int) -> None:
        if role == "vehicle":
            self._leave(ident, topics.EXITED)

    def drop(self, i: int) -> None:
        """Vehicle i missed a deadline: it is no member until it joins again."""
        self._leave(i, topics.HUNG)

    def join(self, i: int, step: int, cause: str) -> membership.Change:
        """Vehicle i takes part again from ``step`` (uuvsim.membership.join_step)."""
        with self.live.mailbox.cond:
            change = self.members.join(i, step, cause)
            self.live.mailbox.cond.notify_all()
        return change

    def expected(self, i: int, k: int) -> bool:
        """Whether vehicle i's message of step k is to be waited for."""
        start = self.members.join_step.get(i)
        if start is None or k < start:
            return False
        if i in self.members.left:
            return self.live.recently_died("vehicle", i)
        return self.live.expected("vehicle", i)


def fleet(scenario) -> list[tuple[str, int]]:
    """Every process of a run but the supervisor: whom the ocean waits for before step 0."""
    return ([("leader", 0), ("channel", 0)]
            + [("vehicle", i) for i in scenario.follower_ids])


def query_id(parameters: str, ids) -> int:
    """The vehicle id of a query's ``id=I`` parameter; ValueError for anything else."""
    fields = topics.query_fields(parameters)
    try:
        i = int(fields["id"])
    except (KeyError, ValueError):
        raise ValueError(f"expected id=<vehicle>, got {parameters!r}") from None
    if i not in ids:
        raise ValueError(f"no vehicle {i} in this run")
    return i


def join(b: bus.Bus, ident: int, log: logging.Logger, cause: str,
         timeout_s: float = START_TIMEOUT_S) -> int:
    """Asks the ocean for the step this vehicle (re)joins at (request/reply); ``cause``:
    topics.RESTARTED or topics.FELL_BEHIND."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        reply = b.ask(topics.join_query(ident), f"cause={cause.replace(' ', '-')}",
                      timeout_s=2.0)
        if reply is not None:
            answer = json.loads(reply)
            if "step" in answer:
                log.info("joining at step %d", answer["step"])
                return int(answer["step"])
            raise RuntimeError(f"join refused: {answer}")
        time.sleep(0.2)
    raise TimeoutError("the ocean did not answer the join request")


def report_health(b: bus.Bus, step: int, final: bool = False) -> None:
    """Publishes this process's rejected-message counts by cause and its CPU time (every
    HEALTH_EVERY steps, and last)."""
    if final or step % HEALTH_EVERY == 0:
        b.publish(topics.HEALTH, None, step, codec.Health(
            rejected=tuple(b.rejected_by[c] for c in codec.REJECT_CAUSES),
            cpu_s=time.process_time(), zid=str(b.session.zid())))


def lease_for(deadline_s: float) -> int:
    """The session lease (ms) of a run whose waits have this deadline: twice the deadline."""
    return max(bus.LEASE_MS, int(2000 * deadline_s))


def connect(args, role: str, ident: int, log: logging.Logger) -> bus.Bus:
    """This process's session, with a lease of twice its deadline: a hang shorter than the
    deadline keeps the session (and so costs nothing but the wait)."""
    tls = bus.Tls(*args.tls) if args.tls else None
    lease_ms = lease_for(args.deadline)
    try:
        login, zid = (access.take(args.credentials) if args.credentials is not None
                      else (None, None))
        b = bus.Bus(args.connect, args.run, role, ident, login, tls, lease_ms, zid)
        report_health(b, args.start_step, final=True)   # at once: the supervisor learns our id
        return b
    except ValueError as err:   # a credentials or TLS file that cannot be used
        log.error("%s", err)
        sys.exit(2)
    except Exception as err:  # zenoh raises its own ZError
        log.error("cannot connect to %s%s: %s", args.connect,
                  "" if args.credentials else " (without credentials)", err)
        sys.exit(1)
