"""The vehicle process: the DRMPC controller of one follower, in lockstep.

Per step k it waits for ``state/i`` and ``rx/i`` of step k, runs
:meth:`vehicle.controller.DrmpcController.step`, and publishes ``cmd/i`` (its thrust),
``tx/i`` (its packet, or an explicit "nothing sent") and ``telemetry/i``. If it fell behind (it
was stopped, or was slow), it jumps to the newest state it has and says so.
"""

from __future__ import annotations

import numpy as np

from uuvsim import bus, codec, node, topics
from uuvsim.scenario import Scenario
from vehicle.controller import DrmpcController

ROLE = "vehicle"


def run(args, scenario: Scenario, log) -> int:
    i = args.id
    if i not in scenario.follower_ids:
        log.error("no follower %d in scenario %s (followers: %s)", i, scenario.name,
                  list(scenario.follower_ids))
        return 2
    controller = DrmpcController(scenario, i)
    mailbox = bus.Mailbox()
    live = node.Liveness(mailbox)
    stop = node.Stopper()
    with node.connect(args, ROLE, i, log) as b:
        b.subscribe(topics.STATE, lambda m, _i: mailbox.put(topics.STATE, i, m.step, m.body),
                    ident=i)
        b.subscribe(topics.INBOX, lambda m, _i: mailbox.put(topics.INBOX, i, m.step, m.body),
                    ident=i)
        b.watch_alive(live.on_change)
        b.declare_alive()
        k = args.start_step
        timeout = node.START_TIMEOUT_S
        while k < scenario.steps and not stop:
            def ready(k=k) -> bool:
                return bool(stop) or (mailbox.has(topics.STATE, i, k)
                                      and mailbox.has(topics.INBOX, i, k))
            if not mailbox.wait(ready, timeout):
                if not live.alive("ocean", 0) or not live.alive("channel", 0):
                    log.error("step %d: the ocean or the channel is gone", k)
                    return 1
                newest = mailbox.newest(topics.STATE, i)
                if newest is not None and newest > k:
                    log.warning("fell behind: jumping from step %d to %d", k, newest)
                    k = newest
                continue
            if stop:
                break
            timeout = args.deadline
            state = mailbox.take(topics.STATE, i, k)
            inbox = mailbox.take(topics.INBOX, i, k)
            newest = mailbox.newest(topics.STATE, i)
            if newest is not None and newest > k:
                log.warning("fell behind: skipping from step %d to %d", k, newest)
                k = newest
                continue
            mailbox.discard_before(k + 1)
            out = controller.step(k, state.eta, state.nu, inbox.packets)
            b.publish(topics.COMMAND, i, k, codec.Command(tau=out.tau))
            b.publish(topics.TX, i, k, codec.Tx(packet=out.packet))
            b.publish(topics.TELEMETRY, i, k, codec.Telemetry(
                triggered=out.triggered, interval=out.interval, fallback=out.fallback,
                tau=out.tau, nu_ref=out.nu_ref, disturbance=out.disturbance,
                solve_ms=np.array(out.solve_ms)))
            node.report_health(b, k)
            k += 1
        node.report_health(b, k, final=True)
        log.info("done at step %d: %s", k, controller.counters)
    return 0


def main() -> None:
    p = node.parser(ROLE, "DRMPC controller of one follower UUV.")
    p.add_argument("--id", type=int, required=True, help="follower id (1..n)")
    args = p.parse_args()
    log = node.setup_logging(args.log_level, ROLE, args.id)
    scenario = node.load_scenario(args, p)
    raise SystemExit(run(args, scenario, log))
