"""The channel process: carries prediction packets along the scenario's graph with delay/loss.

It publishes ``rx/i`` of step 0 (empty) at start; then per step k it waits for ``tx/j`` of step
k from every live sender (the leader and the member vehicles: a restarted vehicle counts from the
step the ocean gave it, announced on ``control``), submits the packets in sender order, and
publishes ``rx/i`` of step k + 1 for every follower (possibly empty) and a ``channel`` report
for the supervisor. The acoustic model needs where everyone is: the channel listens to the
ocean's ``state/i`` of step k (the same measured pose the vehicles get) before it sends the
broadcasts of step k.
"""

from __future__ import annotations

from channel import model
from uuvsim import bus, codec, node, topics
from uuvsim.scenario import LEADER_ID, Scenario

ROLE = "channel"


def run(args, scenario: Scenario, log) -> int:
    channel = model.make(scenario)
    needs_positions = scenario.channel.model == "acoustic"
    ids = scenario.follower_ids
    senders = (LEADER_ID, *ids)
    mailbox = bus.Mailbox()
    live = node.Liveness(mailbox)
    #: The newest step of the ocean's clock heard (the channel's current step).
    clock = {"step": args.start_step - 1}
    members = node.Membership(live, ids, args.start_step, now=lambda: clock["step"])
    stop = node.Stopper(args.supervisor_pid)
    window = node.StepWindow(scenario, args.start_step)

    def sender_expected(j: int, k: int) -> bool:
        return live.expected("leader", j) if j == LEADER_ID else members.expected(j, k)

    def on_control(m, _i) -> None:
        c = m.body
        if m.role == "supervisor" and c.action == topics.INCARNATION:
            live.incarnation(c.text, c.target, c.value)
        if m.role == "ocean" and c.action == topics.ANNOUNCE_JOIN and c.target in ids:
            members.join(c.target, c.value, c.text)
            log.info("vehicle %d joins at step %d", c.target, c.value)

    with node.connect(args, ROLE, 0, log) as b:

        def on_tx(m, j) -> str | None:
            # The first broadcast of a sender and step wins. No rule against one stamped ahead
            # of the clock heard (but the window's): Zenoh orders each sender's messages, not
            # those of different senders, and under load (a member flooding its own key) the
            # channel heard honest broadcasts 3 steps ahead of its clock.
            return mailbox.offer(topics.TX, j, m)

        if args.realtime:    # a late broadcast goes out in the next step
            mailbox.accept_late(topics.TX)
        b.subscribe(topics.TX, on_tx, steps=window)
        b.subscribe(topics.CONTROL, on_control)
        if needs_positions:
            b.subscribe(topics.STATE, lambda m, i: mailbox.offer(topics.STATE, i, m, m.body.eta),
                        steps=window)

        def on_clock(m, _i) -> None:
            with mailbox.cond:
                clock["step"] = max(clock["step"], m.step)
            mailbox.put(topics.CLOCK, None, m.step, True)

        b.subscribe(topics.CLOCK, on_clock)
        b.watch_alive(live.on_change)
        b.declare_alive()
        start = args.start_step
        if not live.wait_for([("vehicle", i) for i in ids], node.START_TIMEOUT_S):
            log.error("the vehicles did not come up within %.0f s", node.START_TIMEOUT_S)
            return 1
        for i in ids:
            b.publish(topics.INBOX, i, start, codec.Inbox(packets=()))
        timeout = node.START_TIMEOUT_S
        positions: dict = {}   # follower -> its last eta heard (real time: for a late state)
        for k in range(start, scenario.steps):
            window.advance(k)

            def ready(k=k) -> bool:
                # Real time: nobody waits past the ocean's next tick.
                return (bool(stop) or all(mailbox.has(topics.TX, j, k)
                                          or not sender_expected(j, k) for j in senders)
                        or (args.realtime and mailbox.has(topics.CLOCK, None, k + 1)))
            # Lockstep: the deadline runs from the ocean's step k (it may hold the clock).
            if not args.realtime and not mailbox.wait(
                    lambda k=k: clock["step"] >= k or bool(stop), node.START_TIMEOUT_S):
                log.warning("step %d: no clock from the ocean within %.0f s", k,
                            node.START_TIMEOUT_S)
            # The ocean sends the states of step k before anyone can broadcast in it. In real
            # time a state may come later than a tick: wait for it until the ocean's next tick
            # (or, that missing too, as long as at the start: the ocean is gone).
            def positioned(k=k) -> bool:
                return bool(stop) or all(mailbox.has(topics.STATE, i, k) for i in ids) or (
                    args.realtime and mailbox.has(topics.CLOCK, None, k + 1))
            if needs_positions and not mailbox.wait(
                    positioned, node.START_TIMEOUT_S if args.realtime else timeout):
                log.error("step %d: no state of every follower from the ocean", k)
                return 1
            if not mailbox.wait(ready, timeout):
                missing = [j for j in senders if not mailbox.has(topics.TX, j, k)
                           and sender_expected(j, k)]
                log.warning("step %d: no broadcast from %s before the deadline", k, missing)
                if not args.realtime:   # as the ocean does: no member until it joins again
                    for j in missing:
                        if j != LEADER_ID:
                            members.drop(j)
            if stop:
                log.info("stopped at step %d", k)
                return 0
            timeout = args.deadline
            if needs_positions:
                states = {i: mailbox.take(topics.STATE, i, k) for i in ids}
                late = [i for i, eta in states.items() if eta is None]
                if late:   # real time only (lockstep waited for all): the last known poses
                    if not positions:
                        log.error("step %d: no state of %s from the ocean yet", k, late)
                        return 1
                    log.warning("step %d: no state of %s before the ocean's next tick: "
                                "their poses of an earlier step", k, late)
                    states.update({i: positions[i] for i in late})
                positions = states
                channel.set_positions(k, positions)
            node.report_health(b, k)
            for j in senders:
                # In lockstep step k's broadcast only (a vehicle that was dropped may still
                # send those of steps it was too late for); in real time late ones too.
                txs = (mailbox.take_upto(topics.TX, j, k) if args.realtime
                       else [t for t in [mailbox.take(topics.TX, j, k)] if t is not None])
                for tx in txs:
                    if tx.packet is None:
                        continue
                    if tx.packet.sender != j or tx.packet.sent_step > k:
                        b.reject("spoofed", topics.TX.name, f"packet of {tx.packet.sender} "
                                 f"at {tx.packet.sent_step} on tx/{j} at step {k}")
                        continue
                    channel.submit(k, tx.packet)
            mailbox.discard_before(k + 1)
            deliveries, events = [], []
            if k + 1 < scenario.steps:
                inbox, deliveries, events = channel.deliver(k + 1)
                for i in ids:
                    b.publish(topics.INBOX, i, k + 1,
                              codec.Inbox(packets=tuple(inbox.get(i, ()))))
            b.publish(topics.CHANNEL, None, k, codec.ChannelReport(
                totals=channel.totals(), in_flight=channel.in_flight,
                delivered=tuple(deliveries), events=tuple(events)))
        node.report_health(b, scenario.steps, final=True)
        log.info("done: %s", channel.totals())
    return 0


def main() -> None:
    p = node.parser(ROLE, "Acoustic-channel emulator: routing, delay and loss.")
    p.add_argument("--realtime", action="store_true",
                   help="the ocean ticks on the wall clock: never wait past its next tick")
    args = p.parse_args()
    log = node.setup_logging(args.log_level, ROLE)
    scenario = node.load_scenario(args, p)
    raise SystemExit(run(args, scenario, log))
