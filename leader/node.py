"""The leader process: at every ``clock`` tick k it broadcasts its reference prediction on
``tx/0`` (the channel carries it to the followers that hear node 0)."""

from __future__ import annotations

from uuvsim import bus, codec, node, topics
from uuvsim.path import ReferencePath, leader_packet
from uuvsim.scenario import LEADER_ID, Scenario

ROLE = "leader"


def run(args, scenario: Scenario, log) -> int:
    path = ReferencePath(scenario.leader)
    mailbox = bus.Mailbox()
    live = node.Liveness(mailbox)
    stop = node.Stopper(args.supervisor_pid)
    with node.connect(args, ROLE, LEADER_ID, log) as b:
        b.subscribe(topics.CLOCK, lambda m, _i: mailbox.put(topics.CLOCK, None, m.step, True))
        b.watch_alive(live.on_change)
        b.declare_alive()
        k = args.start_step
        timeout = node.START_TIMEOUT_S
        while k < scenario.steps and not stop:
            def ready(k=k) -> bool:
                return mailbox.has(topics.CLOCK, None, k) or bool(stop)
            if not mailbox.wait(ready, timeout):
                if live.gone([("ocean", 0)]):
                    log.error("no clock for step %d and the ocean is gone", k)
                    return 1
                continue
            if stop:
                break
            mailbox.discard_before(k + 1)
            packet = leader_packet(path, k, scenario.controller.horizon, scenario.dt_s,
                                   scenario.leader.broadcast_every)
            b.publish(topics.TX, LEADER_ID, k, codec.Tx(packet=packet))
            node.report_health(b, k)
            k += 1
            timeout = args.deadline
        node.report_health(b, k, final=True)
        log.info("done at step %d", k)
    return 0


def main() -> None:
    p = node.parser(ROLE, "The virtual leader UUV_0: broadcasts its reference each step.")
    args = p.parse_args()
    log = node.setup_logging(args.log_level, ROLE)
    scenario = node.load_scenario(args, p)
    raise SystemExit(run(args, scenario, log))
