"""The vehicle process: the DRMPC controller of one follower, in lockstep.

Per step k it waits for ``state/i`` and ``rx/i`` of step k (messages stamped far ahead are
rejected: uuvsim.node.StepWindow), runs
:meth:`vehicle.controller.DrmpcController.step`, and publishes ``cmd/i`` (its thrust),
``tx/i`` (its packet, or an explicit "nothing sent") and ``telemetry/i``. The ocean's step
comes with ``state/i`` (stamped with it), and while the ocean holds the clock, on ``held``.
Started with ``--join`` (a restart), or after it fell behind (the ocean's step went past its
own: it was stopped, or too slow), it asks the ocean for the step to join at and starts there
from its true state.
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
    stop = node.Stopper(args.supervisor_pid)
    window = node.StepWindow(scenario, args.start_step)

    def on_state(m, _i) -> str | None:
        window.on_clock(m.step)     # the ocean has begun step m.step
        return mailbox.offer(topics.STATE, i, m)

    def on_held(m, _i) -> None:
        window.on_clock(m.step)
        mailbox.notify()

    with node.connect(args, ROLE, i, log) as b:
        if args.realtime:    # packets that come late are taken in the next step
            mailbox.accept_late(topics.INBOX)
        b.subscribe(topics.STATE, on_state, ident=i, steps=window)
        b.subscribe(topics.INBOX, lambda m, _i: mailbox.offer(topics.INBOX, i, m),
                    ident=i, steps=window)
        b.subscribe(topics.HELD, on_held)
        b.watch_alive(live.on_change)
        b.declare_alive()
        k = node.join(b, i, log, topics.RESTARTED) if args.join else args.start_step
        timeout = node.START_TIMEOUT_S
        while k < scenario.steps and not stop:
            window.advance(k)

            def ready(k=k) -> bool:
                behind = window.clock > k and not args.realtime
                return bool(stop) or behind or (mailbox.has(topics.STATE, i, k)
                                                and mailbox.has(topics.INBOX, i, k))
            got = mailbox.wait(ready, timeout)
            if stop:
                break
            newest = mailbox.newest(topics.STATE, i)
            if newest is not None and newest > k and args.realtime:
                # Real time: the ocean does not wait; take the newest state and go on.
                log.debug("behind the wall clock: step %d -> %d", k, newest)
                k = newest
                continue
            if window.clock > k and not args.realtime:
                # The ocean's clock went on without us (we were stopped, or too slow): we are
                # no longer a member. Join again, from the true state and with no neighbour
                # information.
                log.warning("fell behind at step %d (the ocean is at %d): joining again",
                            k, window.clock)
                k = node.join(b, i, log, topics.FELL_BEHIND)
                controller.rejoin()
                mailbox.discard_before(k)
                continue
            if not got and not (args.realtime and mailbox.has(topics.STATE, i, k)):
                gone = live.gone([("ocean", 0), ("channel", 0)])
                if gone:
                    log.error("step %d: the %s left the run", k,
                              " and the ".join(role for role, _ in gone))
                    return 1
                continue
            timeout = args.deadline
            state = mailbox.take(topics.STATE, i, k)
            # In lockstep this is step k's inbox; in real time whatever has come by now.
            packets = [p for box in mailbox.take_upto(topics.INBOX, i, k) for p in box.packets]
            mailbox.discard_before(k + 1)
            out = controller.step(k, state.eta, state.nu, packets)
            if out.rejected_packets:    # vehicle.neighbours: not a plan any neighbour flies
                b.reject("implausible", topics.INBOX.name, f"{out.rejected_packets} neighbour "
                         f"packet(s) at step {k}", count=out.rejected_packets)
            b.publish(topics.COMMAND, i, k, codec.Command(tau=out.tau))
            b.publish(topics.TX, i, k, codec.Tx(packet=out.packet))
            b.publish(topics.TELEMETRY, i, k, codec.Telemetry(
                triggered=out.triggered, interval=out.interval, fallback=out.fallback,
                budget_hits=out.budget_hits, outer_iterations=out.outer_iterations,
                rejected_packets=out.rejected_packets,
                lost_link=out.lost_link,
                tau=out.tau, nu_ref=out.nu_ref,
                disturbance=out.disturbance, solve_ms=np.array(out.solve_ms), costs=out.costs))
            node.report_health(b, k)
            k += 1
        node.report_health(b, k, final=True)
        log.info("done at step %d: %s", k, controller.counters)
    return 0


def main() -> None:
    p = node.parser(ROLE, "DRMPC controller of one follower UUV.")
    p.add_argument("--id", type=int, required=True, help="follower id (1..n)")
    p.add_argument("--realtime", action="store_true",
                   help="the ocean ticks on the wall clock: skip to the newest state when late")
    p.add_argument("--join", action="store_true",
                   help="join a running fleet at a step agreed with the ocean (restart)")
    args = p.parse_args()
    log = node.setup_logging(args.log_level, ROLE, args.id)
    scenario = node.load_scenario(args, p)
    raise SystemExit(run(args, scenario, log))
