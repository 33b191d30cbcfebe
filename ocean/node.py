"""The ocean process: owns every true plant and the clock, and paces the lockstep.

Per step k: publish ``clock`` and ``state/i`` for every follower; wait for ``cmd/i`` of step k
from every live vehicle (wall-clock deadline); integrate every plant; publish ``plant`` (the
truth of step k, for the supervisor). A vehicle without a command for step k is silent: its
thrust is zeroed or held (scenario ``plant.silent_thrust``).
"""

from __future__ import annotations

import numpy as np

from ocean.plant import FleetPlant
from uuvsim import bus, codec, node, topics
from uuvsim.scenario import Scenario

ROLE = "ocean"


def run(args, scenario: Scenario, log) -> int:
    plant = FleetPlant(scenario)
    ids = scenario.follower_ids
    mailbox = bus.Mailbox()
    live = node.Liveness(mailbox)
    stop = node.Stopper()
    with node.connect(args, ROLE, 0, log) as b:
        b.subscribe(topics.COMMAND, lambda m, i: mailbox.put(topics.COMMAND, i, m.step,
                                                              m.body.tau))
        b.watch_alive(live.on_change)
        b.declare_alive()
        if not live.wait_for(node.fleet(scenario), node.START_TIMEOUT_S):
            log.error("the fleet did not come up within %.0f s", node.START_TIMEOUT_S)
            return 1
        log.info("fleet up: stepping %d steps", scenario.steps)
        for k in range(args.start_step, scenario.steps):
            if stop:
                log.info("stopped at step %d", k)
                return 0
            b.publish(topics.CLOCK, None, k, codec.Clock(t_s=k * scenario.dt_s))
            node.report_health(b, k)
            states = {i: plant.measurement(i) for i in ids}
            for i in ids:
                b.publish(topics.STATE, i, k, codec.State(eta=states[i][0], nu=states[i][1]))

            def ready(k=k) -> bool:
                return all(mailbox.has(topics.COMMAND, i, k) or not live.expected("vehicle", i)
                           for i in ids)

            mailbox.wait(ready, args.deadline)
            commands = {i: mailbox.take(topics.COMMAND, i, k) for i in ids}
            mailbox.discard_before(k + 1)
            silent = tuple(i for i in ids if commands[i] is None)
            late = tuple(i for i in silent if live.alive("vehicle", i))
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
                silent=silent, late=late))
        node.report_health(b, scenario.steps, final=True)
        log.info("done")
    return 0


def main() -> None:
    p = node.parser(ROLE, "Plant server and clock of a co-simulation run.")
    args = p.parse_args()
    log = node.setup_logging(args.log_level, ROLE)
    scenario = node.load_scenario(args, p)
    raise SystemExit(run(args, scenario, log))
