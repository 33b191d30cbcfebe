"""The in-process reference runner (docs/architecture.md section 6): the same cores, one
process, no Zenoh.

It steps exactly as the lockstep co-simulation does. At step k: the ocean measures every plant;
the channel delivers the packets due at k; the leader broadcasts its reference; every running
vehicle runs its controller on (state, inbox) and hands its command to the ocean and its packet
to the channel; the ocean integrates to k + 1. Scheduled faults act at their exact step.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from channel.core import AcousticChannel
from leader.path import ReferencePath, leader_packet
from ocean.plant import FleetPlant
from supervisor.summary import SummaryBuilder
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
    dropped: int


def run(scenario: Scenario, on_step: Callable[[StepRecord], None] | None = None,
        stop: Callable[[], bool] | None = None) -> dict:
    """Runs ``scenario`` to the end (or until ``stop()``) and returns its summary."""
    start = time.perf_counter()
    plant = FleetPlant(scenario)
    channel = AcousticChannel(scenario)
    path = ReferencePath(scenario.leader)
    controllers = {i: DrmpcController(scenario, i) for i in scenario.follower_ids}
    running = set(scenario.follower_ids)
    faults = _faults_by_step(scenario)
    summary = SummaryBuilder(scenario, "in-process")
    c = scenario.controller
    for k in range(scenario.steps):
        if stop is not None and stop():
            break
        for fault in faults.get(k, ()):
            _apply(fault, controllers, running, summary, scenario)
        inbox, deliveries, _ = channel.deliver(k)
        eta0, _ = path.sample(k * scenario.dt_s)
        channel.submit(k, leader_packet(path, k, c.horizon, scenario.dt_s))
        commands, outputs, truth = {}, {}, {}
        for i in sorted(running):
            eta, nu = plant.measurement(i)
            out = controllers[i].step(k, eta, nu, inbox.get(i, []))
            outputs[i] = out
            commands[i] = out.tau
            if out.packet is not None:
                channel.submit(k, out.packet)
            summary.add_telemetry(i, out.triggered, out.fallback, out.solve_ms)
        measured = {i: plant.measurement(i) for i in scenario.follower_ids}
        currents = {i: np.array(plant.current_at(i, k * scenario.dt_s))
                    for i in scenario.follower_ids}
        errors = summary.add_step(k, {i: m[0] for i, m in measured.items()}, eta0, currents)
        plant.step(k, commands)
        if on_step is not None:
            for i, p in plant.plants.items():
                truth[i] = (*measured[i], p.tau.copy(), p.tau_equivalent.copy(), currents[i])
            on_step(StepRecord(k, eta0, truth, outputs, errors, deliveries, channel.in_flight,
                               channel.totals()["dropped"]))
    summary.channel = channel.totals()
    summary.cpu_s = {"in-process": time.process_time()}
    return summary.build(time.perf_counter() - start)


def _faults_by_step(scenario: Scenario) -> dict[int, list[Fault]]:
    out: dict[int, list[Fault]] = {}
    for f in scenario.faults:
        if f.action != "outage":   # outages are the channel's (channel.core)
            out.setdefault(f.step(scenario.dt_s), []).append(f)
    return out


def _apply(fault: Fault, controllers: dict, running: set, summary: SummaryBuilder,
           scenario: Scenario) -> None:
    """A vehicle fault, as the processes would see it, but at an exact step.

    kill: the vehicle is gone (its plant drifts under the silent-thrust policy); restart: a
    fresh controller joins from the true state; stop: silent, controller frozen; cont: it
    joins again from the true state (a stopped process falls behind and re-joins).
    """
    i = fault.target
    summary.add_fault(fault.step(scenario.dt_s), fault.action, i, "scenario")
    if fault.action in ("kill", "stop"):
        running.discard(i)
    elif fault.action == "restart":
        controllers[i] = DrmpcController(scenario, i)
        running.add(i)
    elif fault.action == "cont":
        controllers[i].started = False
        running.add(i)
