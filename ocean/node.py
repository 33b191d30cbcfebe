"""The ocean process: owns every true plant and the clock, and paces the lockstep.

Per step k: publish ``clock`` and ``state/i`` for every follower; wait for ``cmd/i`` of step k
from every member vehicle (wall-clock deadline); integrate every plant; publish ``plant`` (the
truth of step k, for the supervisor). A vehicle without a command for step k is silent: its
thrust is zeroed or held (scenario ``plant.silent_thrust``); its plant drifts on.

With ``--realtime SPEED`` the ocean ticks on the wall clock instead (one step every T / SPEED
seconds) and waits for nobody: a command that misses its tick is counted late, and applied from
the step in which it arrived.

A (re)started vehicle asks the ``join`` queryable; the ocean answers with the step it joins at
(a few steps ahead, so that the channel hears of it in time), and tells the channel on
``control``. Before a restart the supervisor asks the ``hold`` queryable: in lockstep the ocean
then holds the clock until that vehicle has joined (at most START_TIMEOUT_S), so that where it
rejoins does not depend on how long its process takes to start. In real time nothing is held.
"""

from __future__ import annotations

import json
import time

import numpy as np

from ocean.plant import FleetPlant
from uuvsim import bus, codec, node, topics
from uuvsim.scenario import Scenario

ROLE = "ocean"
#: A joining vehicle starts this many steps after the ocean's current step.
JOIN_MARGIN = 5


def run(args, scenario: Scenario, log) -> int:
    plant = FleetPlant(scenario)
    ids = scenario.follower_ids
    mailbox = bus.Mailbox()
    live = node.Liveness(mailbox)
    members = node.Membership(live, ids, args.start_step)
    stop = node.Stopper(args.supervisor_pid)
    current = {"step": args.start_step}
    window = node.StepWindow(scenario, args.start_step)
    holds: set[int] = set()  # vehicles being restarted, that the clock waits for
    with node.connect(args, ROLE, 0, log) as b:

        def on_hold(parameters: str) -> bytes:
            i = node.query_id(parameters, ids)
            if args.realtime is None:
                with mailbox.cond:
                    holds.add(i)
                log.info("holding the clock at step %d for vehicle %d", current["step"], i)
            return json.dumps({"step": current["step"]}).encode()

        def on_join(parameters: str) -> bytes:
            i = node.query_id(parameters, ids)
            step = current["step"] + JOIN_MARGIN
            with mailbox.cond:
                holds.discard(i)
            members.join(i, step)
            b.publish(topics.CONTROL, None, current["step"],
                      codec.Control(action="join", target=i, value=step, text=""))
            log.info("vehicle %d joins at step %d", i, step)
            return json.dumps({"step": step}).encode()

        b.subscribe(topics.COMMAND, lambda m, i: mailbox.put(topics.COMMAND, i, m.step,
                                                              m.body.tau), steps=window)
        b.watch_alive(live.on_change)
        b.queryable(topics.JOIN_QUERY, on_join)
        b.queryable(topics.HOLD_QUERY, on_hold)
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
            current["step"] = k
            window.advance(k)
            if holds and not mailbox.wait(lambda: not holds or bool(stop),
                                          node.START_TIMEOUT_S):
                log.warning("step %d: vehicle %s did not join within %.0f s: going on", k,
                            sorted(holds), node.START_TIMEOUT_S)
                with mailbox.cond:
                    holds.clear()
            b.publish(topics.CLOCK, None, k, codec.Clock(t_s=k * scenario.dt_s))
            node.report_health(b, k)
            states = {i: plant.measurement(i) for i in ids}
            currents = np.array([plant.current_at(i, k * scenario.dt_s) for i in ids])
            for i in ids:
                b.publish(topics.STATE, i, k, codec.State(eta=states[i][0], nu=states[i][1]))

            def ready(k=k) -> bool:
                return all(mailbox.has(topics.COMMAND, i, k) or not members.expected(i, k)
                           for i in ids)

            if args.realtime is None:
                mailbox.wait(ready, args.deadline)
                commands = {i: mailbox.take(topics.COMMAND, i, k) for i in ids}
                silent = tuple(i for i in ids if commands[i] is None)
            else:
                # Real time: step k lasts one tick of the wall clock, whoever is ready. A late
                # command (of an earlier step) is applied from the step it arrived in.
                tick_end = t_start + (k + 1 - args.start_step) * tick
                mailbox.wait(ready, max(0.0, tick_end - time.monotonic()))
                on_time = {i: mailbox.take(topics.COMMAND, i, k) for i in ids}
                silent = tuple(i for i in ids if on_time[i] is None)
                commands = {i: on_time[i] if on_time[i] is not None
                            else mailbox.take(topics.COMMAND, i, k - 1) for i in ids}
                time.sleep(max(0.0, tick_end - time.monotonic()))
            mailbox.discard_before(k + 1)
            late = tuple(i for i in silent if members.expected(i, k))
            if late:
                log.warning("step %d: no command from %s before the deadline", k, list(late))
            plant.step(k, commands)
            p = plant.plants
            b.publish(topics.PLANT, None, k, codec.PlantTruth(
                ids=ids,
                eta=np.array([states[i][0] for i in ids]),
                nu=np.array([states[i][1] for i in ids]),
                tau=np.array([p[i].tau for i in ids]),
                tau_d=np.array([p[i].tau_equivalent for i in ids]),
                current=currents, silent=silent, late=late))
        node.report_health(b, scenario.steps, final=True)
        log.info("done")
    return 0


def main() -> None:
    p = node.parser(ROLE, "Plant server and clock of a co-simulation run.")
    p.add_argument("--realtime", type=float, metavar="SPEED",
                   help="tick on the wall clock, SPEED times faster than real time")
    args = p.parse_args()
    log = node.setup_logging(args.log_level, ROLE)
    scenario = node.load_scenario(args, p)
    raise SystemExit(run(args, scenario, log))
