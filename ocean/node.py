"""The ocean process: owns every true plant and the clock, and paces the lockstep.

Per step k: publish ``clock`` and ``state/i`` for every follower (the vehicles learn the step
from it); wait for ``cmd/i`` of step k
from every member vehicle (wall-clock deadline), integrating each vehicle's plant as soon as
its command is in (the others are still computing), and the silent ones at the end; publish
``plant`` (the truth of step k, for the supervisor). A vehicle without a command for step k is
silent: its thrust is zeroed or held (scenario ``plant.silent_thrust``); its plant drifts on.

With ``--realtime SPEED`` the ocean ticks on the wall clock instead (one step every T / SPEED
seconds) and waits for nobody: a command that misses its tick is counted late, and applied from
the step in which it arrived.

A (re)started vehicle asks the ``join`` queryable; the ocean answers with the step it joins at
(a few steps ahead, so that the channel hears of it in time), and tells the channel on
``control``. Before a restart the supervisor asks the ``hold`` queryable: in lockstep the ocean
then holds the clock until that vehicle has joined (at most START_TIMEOUT_S), so that where it
rejoins does not depend on how long its process takes to start. In real time nothing is held.

Faults land on exact steps: the ocean holds the clock at every step of ``--hold-at`` (the
supervisor's scheduled faults) and of the ``fault`` queries (faults given from the terminal),
before publishing that step, until the supervisor says ``done`` on ``control``; while it holds,
it repeats its last step on ``held``.

Membership (lockstep): a vehicle whose process exits leaves at once (its session closes); one
that is alive but misses the deadline is dropped, and takes part again only when it asks to
join (a hang shorter than the deadline costs nothing: the clock waits). Every departure and
every join is announced on ``control`` (topics.ANNOUNCE_LEFT / ANNOUNCE_JOIN, with its cause)
for the summary.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from ocean.plant import FleetPlant
from uuvsim import bus, codec, membership, node, topics
from uuvsim.scenario import Scenario

ROLE = "ocean"
#: While it holds the clock, the ocean repeats its last step on ``held`` this often (s): a
#: vehicle whose session was reset during a hang learns from it that it fell behind.
CLOCK_REPEAT_S = 0.5


class Ocean:
    """The ocean process's state and one method per event: the bus's callbacks (commands,
    control, the fault, hold and join queries; Zenoh's threads, under the mailbox's lock) and
    the clock's steps (lockstep or real time)."""

    def __init__(self, args, scenario: Scenario, log):
        self.args, self.scenario, self.log = args, scenario, log
        self.plant = FleetPlant(scenario)
        self.ids = scenario.follower_ids
        self.mailbox = bus.Mailbox()
        self.live = node.Liveness(self.mailbox)
        self.stop = node.Stopper(args.supervisor_pid)
        #: The step being stepped, and the newest step whose state is out (or about to be: set
        #: just before it is published), the newest a command may answer.
        self.step_now = args.start_step
        self.opened = args.start_step - 1
        self.window = node.StepWindow(scenario, args.start_step)
        #: Vehicles being restarted, that the clock waits for.
        self.holds: set[int] = set()
        #: Steps the clock waits at for the supervisor's faults, and those it has carried out.
        self.fault_steps: set[int] = (set(args.hold_at)
                                      | ({topics.PAUSE_STEP} if args.paused else set()))
        self.done: set[int] = set()
        #: Each vehicle's newest step with a valid command.
        self.last_command: dict[int, int] = {}
        self.members = node.Membership(self.live, self.ids, args.start_step,
                                       now=lambda: self.step_now, on_left=self.announce_left)
        self.b: bus.Bus | None = None

    # --- the bus's callbacks ------------------------------------------------------------------

    def on_command(self, m, i) -> str | None:
        # a command answers its step's state: one for a step whose state is not out yet is
        # pre-placed (issue 21), and the first valid one of a step is the vehicle's
        if m.step > self.opened:
            return "early"
        cause = self.mailbox.offer(topics.COMMAND, i, m, m.body.tau)
        if cause is None:
            self.last_command[i] = max(self.last_command.get(i, -1), m.step)
        return cause

    def announce_left(self, change: membership.Change) -> None:
        i = change.target
        if self.last_command.get(i) == self.scenario.steps - 1:
            return      # it has done its last step: the end of the run, not a departure
        self.b.publish(topics.CONTROL, None, self.step_now, codec.Control(
            action=topics.ANNOUNCE_LEFT, target=i, value=change.step, text=change.cause))
        self.log.warning("vehicle %d left at step %d (%s)", i, change.step, change.cause)

    def on_fault(self, parameters: str) -> bytes:
        """``step=N`` or ``step=next``: hold the clock at that step for a fault."""
        fields = topics.query_fields(parameters)
        with self.mailbox.cond:
            first = self.step_now + 1
            wanted = fields.get("step", "next")
            step = first if wanted == "next" else int(wanted)
            if step < first:
                return json.dumps({"error": f"step {step} has passed (the ocean is at "
                                            f"{self.step_now})"}).encode()
            self.fault_steps.add(step)
        return json.dumps({"step": step}).encode()

    def on_control(self, m, _i) -> None:
        if m.role == "supervisor" and m.body.action == topics.FAULT_DONE:
            with self.mailbox.cond:
                self.done.add(m.body.value)
                self.mailbox.cond.notify_all()
        elif m.role == "supervisor" and m.body.action == topics.INCARNATION:
            self.live.incarnation(m.body.text, m.body.target, m.body.value)

    def on_hold(self, parameters: str) -> bytes:
        i = node.query_id(parameters, self.ids)
        only_if_dropped = topics.query_fields(parameters).get("if") == "dropped"
        if self.args.realtime is None and (not only_if_dropped or i in self.members.left):
            with self.mailbox.cond:
                self.holds.add(i)
            self.log.info("holding the clock at step %d for vehicle %d", self.step_now, i)
        return json.dumps({"step": self.step_now}).encode()

    def on_join(self, parameters: str, i: int) -> bytes:
        # i is the asker's: the router lets only vehicle i ask join/<i>
        if i not in self.ids:
            raise ValueError(f"no vehicle {i} in this run")
        fields = topics.query_fields(parameters)
        cause = fields.get("cause", topics.RESTARTED).replace("-", " ")
        with self.mailbox.cond:
            self.holds.discard(i)
        change = self.members.join(i, membership.join_step(self.step_now), cause)
        self.b.publish(topics.CONTROL, None, self.step_now, codec.Control(
            action=topics.ANNOUNCE_JOIN, target=i, value=change.step, text=cause))
        self.log.info("vehicle %d joins at step %d (%s)", i, change.step, cause)
        return json.dumps({"step": change.step}).encode()

    # --- the clock ----------------------------------------------------------------------------

    def hold(self, until, k: int, timeout_s: float | None = node.START_TIMEOUT_S) -> bool:
        """Waits for ``until()``, repeating the last step on ``held``; False after the timeout
        (None: no timeout)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self.mailbox.wait(until, CLOCK_REPEAT_S):
            if deadline is not None and time.monotonic() > deadline:
                return False
            if k > self.args.start_step:
                self.b.publish(topics.HELD, None, k - 1,
                               codec.Clock(t_s=(k - 1) * self.scenario.dt_s))
        return True

    def step_lockstep(self, k: int) -> dict[int, np.ndarray | None]:
        """Lockstep: waits for step k's commands from every member (or the deadline), and
        integrates each vehicle's plant as soon as its command is in, while the others are
        still computing; the silent ones are integrated by the caller. Returns what one wait
        and one take of every command at the end would give."""
        commands: dict[int, np.ndarray | None] = {}
        deadline = time.monotonic() + self.args.deadline
        mailbox, ids = self.mailbox, self.ids

        def waiting() -> list[int]:
            return [i for i in ids if i not in commands and self.members.expected(i, k)]

        def news() -> bool:
            return not waiting() or any(mailbox.has(topics.COMMAND, i, k)
                                        for i in ids if i not in commands)

        while True:
            for i in ids:
                if i not in commands and mailbox.has(topics.COMMAND, i, k):
                    commands[i] = mailbox.take(topics.COMMAND, i, k)
                    self.plant.step_one(k, i, commands[i])
            left = deadline - time.monotonic()
            if not waiting() or left <= 0 or not mailbox.wait(news, left):
                break
        for i in ids:    # in since the last sweep, or silent
            if i not in commands:
                commands[i] = mailbox.take(topics.COMMAND, i, k)
                if commands[i] is not None:
                    self.plant.step_one(k, i, commands[i])
        return commands

    def step_realtime(self, k: int, tick_end: float) -> tuple[dict, tuple[int, ...]]:
        """Real time: step k lasts one tick of the wall clock, whoever is ready. A late
        command (of an earlier step) is applied from the step it arrived in. Returns the
        commands and the silent vehicles (no command of step k)."""
        mailbox, ids = self.mailbox, self.ids

        def ready() -> bool:
            return all(mailbox.has(topics.COMMAND, i, k) or not self.members.expected(i, k)
                       for i in ids)

        mailbox.wait(ready, max(0.0, tick_end - time.monotonic()))
        on_time = {i: mailbox.take(topics.COMMAND, i, k) for i in ids}
        silent = tuple(i for i in ids if on_time[i] is None)
        commands = {i: on_time[i] if on_time[i] is not None
                    else mailbox.take(topics.COMMAND, i, k - 1) for i in ids}
        time.sleep(max(0.0, tick_end - time.monotonic()))
        return commands, silent

    def run(self) -> int:
        args, scenario, log, ids = self.args, self.scenario, self.log, self.ids
        mailbox, plant, stop = self.mailbox, self.plant, self.stop
        with node.connect(args, ROLE, 0, log) as b:
            self.b = b
            b.subscribe(topics.COMMAND, self.on_command, steps=self.window)
            b.subscribe(topics.CONTROL, self.on_control)
            b.watch_alive(self.live.on_change)
            b.queryable(topics.JOIN_QUERY, self.on_join, by_id=True)
            b.queryable(topics.HOLD_QUERY, self.on_hold)
            b.queryable(topics.FAULT_QUERY, self.on_fault)
            b.declare_alive()
            if not self.live.wait_for(node.fleet(scenario), node.START_TIMEOUT_S):
                log.error("the fleet did not come up within %.0f s", node.START_TIMEOUT_S)
                return 1
            log.info("fleet up: stepping %d steps", scenario.steps)
            tick = scenario.dt_s / args.realtime if args.realtime else 0.0
            t_start = time.monotonic()
            for k in range(args.start_step, scenario.steps):
                if stop:
                    log.info("stopped at step %d", k)
                    return 0
                with mailbox.cond:
                    self.step_now = k
                self.window.advance(k)
                # a paused run is a hold for the supervisor, like a fault's, with no time limit
                paused = args.paused and k == topics.PAUSE_STEP
                if paused:
                    log.info("paused at step %d until the supervisor resumes the run", k)
                if (k in self.fault_steps and args.realtime is None
                        and not self.hold(lambda k=k: k in self.done or bool(stop), k,
                                          timeout_s=None if paused else node.START_TIMEOUT_S)):
                    log.warning("step %d: the supervisor did not carry out its fault within "
                                "%.0f s: going on", k, node.START_TIMEOUT_S)
                if self.holds and not self.hold(lambda: not self.holds or bool(stop), k):
                    log.warning("step %d: vehicle %s did not join within %.0f s: going on", k,
                                sorted(self.holds), node.START_TIMEOUT_S)
                    with mailbox.cond:
                        self.holds.clear()
                with mailbox.cond:
                    self.opened = k
                b.publish(topics.CLOCK, None, k, codec.Clock(t_s=k * scenario.dt_s))
                node.report_health(b, k)
                states = {i: plant.measurement(i) for i in ids}
                currents = np.array([plant.current_at(i, k * scenario.dt_s) for i in ids])
                for i in ids:
                    b.publish(topics.STATE, i, k,
                              codec.State(eta=states[i][0], nu=states[i][1]))

                if args.realtime is None:
                    commands = self.step_lockstep(k)
                    silent = tuple(i for i in ids if commands[i] is None)
                else:
                    tick_end = t_start + (k + 1 - args.start_step) * tick
                    commands, silent = self.step_realtime(k, tick_end)
                # real time applies a late command in the next step: step k's stay welcome
                mailbox.discard_before(k + 1 if args.realtime is None else k)
                late = tuple(i for i in silent if self.members.expected(i, k))
                if late:
                    log.warning("step %d: no command from %s before the deadline", k,
                                list(late))
                    if args.realtime is None:
                        for i in late:
                            self.members.drop(i)
                if args.realtime is None:
                    for i in silent:
                        plant.step_one(k, i, None)
                else:
                    plant.step(k, commands)
                p = plant.plants
                b.publish(topics.PLANT, None, k, codec.PlantTruth(
                    ids=ids,
                    eta=np.array([states[i][0] for i in ids]),
                    nu=np.array([states[i][1] for i in ids]),
                    tau=np.array([p[i].tau for i in ids]),
                    tau_d=np.array([p[i].tau_equivalent for i in ids]),
                    current=currents, silent=silent, late=late,
                    clamped=tuple(i for i in ids if i not in silent and p[i].clamped)))
            node.report_health(b, scenario.steps, final=True)
            log.info("done")
        return 0


def run(args, scenario: Scenario, log) -> int:
    return Ocean(args, scenario, log).run()


def _steps(text: str) -> list[int]:
    try:
        return [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected steps like 75,125, got {text!r}") from None


def main() -> None:
    p = node.parser(ROLE, "Plant server and clock of a co-simulation run.")
    p.add_argument("--realtime", type=float, metavar="SPEED",
                   help="tick on the wall clock, SPEED times faster than real time")
    p.add_argument("--hold-at", type=_steps, default=[], metavar="STEPS",
                   help="steps (comma-separated) to hold the clock at until the supervisor "
                        "has carried out its faults there")
    p.add_argument("--paused", action="store_true",
                   help=f"hold the clock at step {topics.PAUSE_STEP} until the supervisor "
                        f"resumes the run (lockstep only)")
    args = p.parse_args()
    log = node.setup_logging(args.log_level, ROLE)
    scenario = node.load_scenario(args, p)
    raise SystemExit(run(args, scenario, log))
