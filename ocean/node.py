"""The ocean process: owns every true plant and the clock, and paces the lockstep.

Per step k: publish ``clock`` and ``state/i`` for every follower; wait for ``cmd/i`` of step k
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
before publishing that step, until the supervisor says ``done`` on ``control``.

Membership (lockstep): a vehicle whose process exits leaves at once (its session closes); one
that is alive but misses the deadline is dropped, and takes part again only when it asks to
join (a hang shorter than the deadline costs nothing: the clock waits). Every departure and
every join is announced on ``control`` ("left" / "join", with its cause) for the summary.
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
#: While it holds the clock, the ocean repeats its last clock this often (s): a vehicle whose
#: session was reset during a hang learns from it that it fell behind.
CLOCK_REPEAT_S = 0.5


def run(args, scenario: Scenario, log) -> int:
    plant = FleetPlant(scenario)
    ids = scenario.follower_ids
    mailbox = bus.Mailbox()
    live = node.Liveness(mailbox)
    stop = node.Stopper(args.supervisor_pid)
    #: "step": the step being stepped; "opened": the newest step whose state is out (or
    #: about to be: set just before it is published), the newest a command may answer.
    current = {"step": args.start_step, "opened": args.start_step - 1}
    window = node.StepWindow(scenario, args.start_step)
    holds: set[int] = set()  # vehicles being restarted, that the clock waits for
    #: Steps the clock waits at for the supervisor's faults, and those it has carried out.
    fault_steps: set[int] = set(args.hold_at) | ({topics.PAUSE_STEP} if args.paused else set())
    done: set[int] = set()
    with node.connect(args, ROLE, 0, log) as b:

        last_command: dict[int, int] = {}

        def on_command(m, i) -> str | None:
            # a command answers its step's state: one for a step whose state is not out yet
            # is pre-placed (issue 21), and the first valid one of a step is the vehicle's
            if m.step > current["opened"]:
                return "early"
            cause = mailbox.offer(topics.COMMAND, i, m, m.body.tau)
            if cause is None:
                last_command[i] = max(last_command.get(i, -1), m.step)
            return cause

        def announce_left(i: int, cause: str) -> None:
            if last_command.get(i) == scenario.steps - 1:
                return      # it has done its last step: the end of the run, not a departure
            b.publish(topics.CONTROL, None, current["step"],
                      codec.Control(action="left", target=i, value=current["step"], text=cause))
            log.warning("vehicle %d left at step %d (%s)", i, current["step"], cause)

        members = node.Membership(live, ids, args.start_step, announce_left)

        def on_fault(parameters: str) -> bytes:
            """``step=N`` or ``step=next``: hold the clock at that step for a fault."""
            fields = topics.query_fields(parameters)
            with mailbox.cond:
                first = current["step"] + 1
                wanted = fields.get("step", "next")
                step = first if wanted == "next" else int(wanted)
                if step < first:
                    return json.dumps({"error": f"step {step} has passed (the ocean is at "
                                                f"{current['step']})"}).encode()
                fault_steps.add(step)
            return json.dumps({"step": step}).encode()

        def on_control(m, _i) -> None:
            if m.role == "supervisor" and m.body.action == "done":
                with mailbox.cond:
                    done.add(m.body.value)
                    mailbox.cond.notify_all()
            elif m.role == "supervisor" and m.body.action == "incarnation":
                live.incarnation(m.body.text, m.body.target, m.body.value)

        def on_hold(parameters: str) -> bytes:
            i = node.query_id(parameters, ids)
            only_if_dropped = topics.query_fields(parameters).get("if") == "dropped"
            if args.realtime is None and (not only_if_dropped or i in members.left):
                with mailbox.cond:
                    holds.add(i)
                log.info("holding the clock at step %d for vehicle %d", current["step"], i)
            return json.dumps({"step": current["step"]}).encode()

        def on_join(parameters: str, i: int) -> bytes:
            # i is the asker's: the router lets only vehicle i ask join/<i>
            if i not in ids:
                raise ValueError(f"no vehicle {i} in this run")
            fields = topics.query_fields(parameters)
            cause = fields.get("cause", topics.RESTARTED).replace("-", " ")
            step = membership.join_step(current["step"])
            with mailbox.cond:
                holds.discard(i)
            members.join(i, step)
            b.publish(topics.CONTROL, None, current["step"],
                      codec.Control(action="join", target=i, value=step, text=cause))
            log.info("vehicle %d joins at step %d (%s)", i, step, cause)
            return json.dumps({"step": step}).encode()

        def step_as_they_come(k: int) -> dict[int, np.ndarray | None]:
            """Lockstep: waits for step k's commands from every member (or the deadline), and
            integrates each vehicle's plant as soon as its command is in, while the others are
            still computing; the silent ones are integrated by the caller. Returns what one
            wait and one take of every command at the end would give."""
            commands: dict[int, np.ndarray | None] = {}
            deadline = time.monotonic() + args.deadline

            def waiting() -> list[int]:
                return [i for i in ids if i not in commands and members.expected(i, k)]

            def news() -> bool:
                return not waiting() or any(mailbox.has(topics.COMMAND, i, k)
                                            for i in ids if i not in commands)

            while True:
                for i in ids:
                    if i not in commands and mailbox.has(topics.COMMAND, i, k):
                        commands[i] = mailbox.take(topics.COMMAND, i, k)
                        plant.step_one(k, i, commands[i])
                left = deadline - time.monotonic()
                if not waiting() or left <= 0 or not mailbox.wait(news, left):
                    break
            for i in ids:    # in since the last sweep, or silent
                if i not in commands:
                    commands[i] = mailbox.take(topics.COMMAND, i, k)
                    if commands[i] is not None:
                        plant.step_one(k, i, commands[i])
            return commands

        b.subscribe(topics.COMMAND, on_command, steps=window)
        b.subscribe(topics.CONTROL, on_control)
        b.watch_alive(live.on_change)
        b.queryable(topics.JOIN_QUERY, on_join, by_id=True)
        b.queryable(topics.HOLD_QUERY, on_hold)
        b.queryable(topics.FAULT_QUERY, on_fault)
        b.declare_alive()
        if not live.wait_for(node.fleet(scenario), node.START_TIMEOUT_S):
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
                current["step"] = k
            window.advance(k)

            def hold(until, k=k, timeout_s: float | None = node.START_TIMEOUT_S) -> bool:
                """Waits for ``until()``, repeating the last clock; False after the timeout
                (None: no timeout)."""
                deadline = None if timeout_s is None else time.monotonic() + timeout_s
                while not mailbox.wait(until, CLOCK_REPEAT_S):
                    if deadline is not None and time.monotonic() > deadline:
                        return False
                    if k > args.start_step:
                        b.publish(topics.CLOCK, None, k - 1,
                                  codec.Clock(t_s=(k - 1) * scenario.dt_s))
                return True

            # a paused run is a hold for the supervisor, like a fault's, with no time limit
            paused = args.paused and k == topics.PAUSE_STEP
            if paused:
                log.info("paused at step %d until the supervisor resumes the run", k)
            if (k in fault_steps and args.realtime is None
                    and not hold(lambda k=k: k in done or bool(stop),
                                 timeout_s=None if paused else node.START_TIMEOUT_S)):
                log.warning("step %d: the supervisor did not carry out its fault within %.0f s: "
                            "going on", k, node.START_TIMEOUT_S)
            if holds and not hold(lambda: not holds or bool(stop)):
                log.warning("step %d: vehicle %s did not join within %.0f s: going on", k,
                            sorted(holds), node.START_TIMEOUT_S)
                with mailbox.cond:
                    holds.clear()
            with mailbox.cond:
                current["opened"] = k
            b.publish(topics.CLOCK, None, k, codec.Clock(t_s=k * scenario.dt_s))
            node.report_health(b, k)
            states = {i: plant.measurement(i) for i in ids}
            currents = np.array([plant.current_at(i, k * scenario.dt_s) for i in ids])
            for i in ids:
                b.publish(topics.STATE, i, k, codec.State(eta=states[i][0], nu=states[i][1]))

            if args.realtime is None:
                commands = step_as_they_come(k)
                silent = tuple(i for i in ids if commands[i] is None)
            else:
                # Real time: step k lasts one tick of the wall clock, whoever is ready. A late
                # command (of an earlier step) is applied from the step it arrived in.
                def ready(k=k) -> bool:
                    return all(mailbox.has(topics.COMMAND, i, k) or not members.expected(i, k)
                               for i in ids)

                tick_end = t_start + (k + 1 - args.start_step) * tick
                mailbox.wait(ready, max(0.0, tick_end - time.monotonic()))
                on_time = {i: mailbox.take(topics.COMMAND, i, k) for i in ids}
                silent = tuple(i for i in ids if on_time[i] is None)
                commands = {i: on_time[i] if on_time[i] is not None
                            else mailbox.take(topics.COMMAND, i, k - 1) for i in ids}
                time.sleep(max(0.0, tick_end - time.monotonic()))
            # real time applies a late command in the next step: step k's stay welcome
            mailbox.discard_before(k + 1 if args.realtime is None else k)
            late = tuple(i for i in silent if members.expected(i, k))
            if late:
                log.warning("step %d: no command from %s before the deadline", k, list(late))
                if args.realtime is None:
                    for i in late:
                        members.drop(i)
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
