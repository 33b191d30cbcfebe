"""The in-process reference runner (docs/architecture.md section 6): the same cores, one
process, no Zenoh.

It steps exactly as the lockstep co-simulation does. At step k: the ocean measures every plant;
the channel delivers the packets due at k and learns where everyone is; the leader broadcasts
its reference (every ``leader.broadcast_every`` steps); every running vehicle runs its
controller on (state, inbox) and hands its command to the ocean and its packet to the channel;
the ocean integrates to k + 1. Scheduled faults act at their exact step, by the membership
rules the processes follow (uuvsim.membership): a (re)started or continued vehicle takes part
from its join step, a stopped one is a hang past the deadline (one deadline miss, then no
member).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from channel import model as channel_model
from ocean.plant import FleetPlant
from supervisor.results.summary import SummaryBuilder, channel_section
from uuvsim import codec, membership
from uuvsim.membership import Members
from uuvsim.path import ReferencePath, leader_packet
from uuvsim.scenario import Fault, Scenario
from vehicle.controller import DrmpcController, StepOutput


@dataclass
class StepRecord:
    """Everything one step produced, for the progress display and the recording."""

    k: int
    eta0: np.ndarray
    #: Per follower: (eta, nu, tau, tau_d, NED current) at the start of step k.
    truth: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
    outputs: dict[int, StepOutput]
    errors: dict[int, float]
    deliveries: list
    in_flight: int
    #: The channel's running totals and the packet copies it settled for this step's inboxes.
    totals: codec.ChannelTotals
    events: list[codec.LinkEvent]
    #: Followers whose command was not applied at k, and those of them past a deadline (a
    #: stop at this step: the processes' hang).
    silent: tuple[int, ...] = ()
    late: tuple[int, ...] = ()


def run(scenario: Scenario, on_step: Callable[[StepRecord], None] | None = None,
        stop: Callable[[], bool] | None = None,
        controllers: dict[int, DrmpcController] | None = None) -> dict:
    """Runs ``scenario`` to the end (or until ``stop()``) and returns its summary.

    ``controllers``: a dict to fill with the run's controllers, for a diagnostic that looks at
    them afterwards (supervisor.studies.margin)."""
    start = time.perf_counter()
    plant = FleetPlant(scenario)
    channel = channel_model.make(scenario)
    path = ReferencePath(scenario.leader)
    controllers = {} if controllers is None else controllers
    controllers.update({i: DrmpcController(scenario, i) for i in scenario.follower_ids})
    members = Members(scenario.follower_ids)
    faults = _faults_by_step(scenario)
    summary = SummaryBuilder(scenario, "in-process")
    c = scenario.controller
    for k in range(scenario.steps):
        if stop is not None and stop():
            break
        late = tuple(i for fault in faults.get(k, ())
                     if (i := _apply(fault, controllers, members, summary, scenario)) is not None)
        running = members.at(k)
        inbox, deliveries, events = channel.deliver(k)
        eta0, _ = path.sample(k * scenario.dt_s)
        measured = {i: plant.measurement(i) for i in scenario.follower_ids}
        channel.set_positions(k, {i: m[0] for i, m in measured.items()})
        packet = leader_packet(path, k, c.horizon, scenario.dt_s, scenario.leader.broadcast_every)
        if packet is not None:
            channel.submit(k, packet)
        commands, outputs, truth = {}, {}, {}
        for i in sorted(running):
            eta, nu = plant.measurement(i)
            out = controllers[i].step(k, eta, nu, inbox.get(i, []))
            outputs[i] = out
            commands[i] = out.tau
            if out.packet is not None:
                channel.submit(k, out.packet)
            summary.add_telemetry(i, out.triggered, out.fallback, out.solve_ms,
                                  out.budget_hits, out.rejected_packets, out.lost_link,
                                  out.outer_iterations)
            # as a vehicle process counts them in its health
            summary.rejected["implausible"] += out.rejected_packets
        currents = {i: np.array(plant.current_at(i, k * scenario.dt_s))
                    for i in scenario.follower_ids}
        silent = tuple(i for i in scenario.follower_ids if i not in running)
        plant.step(k, commands)
        clamped = tuple(i for i in sorted(running) if plant.plants[i].clamped)
        errors = summary.add_step(k, {i: m[0] for i, m in measured.items()}, eta0, currents,
                                  silent, clamped)
        if on_step is not None:
            for i, p in plant.plants.items():
                truth[i] = (*measured[i], p.tau.copy(), p.tau_equivalent.copy(), currents[i])
            on_step(StepRecord(k, eta0, truth, outputs, errors, deliveries, channel.in_flight,
                               channel.totals(), events, silent, late))
    summary.channel = channel_section(channel.totals())
    summary.cpu_s = {"in-process": time.process_time()}
    return summary.build(time.perf_counter() - start)


def _faults_by_step(scenario: Scenario) -> dict[int, list[Fault]]:
    out: dict[int, list[Fault]] = {}
    for f in scenario.faults:
        if f.action != "outage":   # outages are the channel's (channel.core)
            out.setdefault(f.step(scenario.dt_s), []).append(f)
    return out


def _apply(fault: Fault, controllers: dict, members: Members, summary: SummaryBuilder,
           scenario: Scenario) -> int | None:
    """A vehicle fault at its exact step, by the rules the processes follow
    (uuvsim.membership.Members.fault). Returns the vehicle the fault made late (a stop), or
    None."""
    i, k = fault.target, fault.step(scenario.dt_s)
    summary.add_fault(k, fault.action, i, "scenario")
    effect = members.fault(fault.action, i, k)
    if effect.controller == membership.NEW_CONTROLLER:
        controllers[i] = DrmpcController(scenario, i)
    elif effect.controller == membership.REJOIN:
        controllers[i].rejoin()
    for change in effect.changes:
        summary.add_membership(change)
    if effect.deadline_miss:
        summary.deadline_misses[i] += 1
        return i
    return None
