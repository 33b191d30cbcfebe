"""What the supervisor hears of a run through the processes (``plant``, ``telemetry``,
``control``, ``channel`` and ``health``), put in step order for the summary, the series and the
recording (Collector), and the one-line live display (Progress)."""

from __future__ import annotations

import dataclasses
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from supervisor.results import summary as summary_mod
from supervisor.results.series import SeriesWriter
from uuvsim import codec, membership, topics
from uuvsim.membership import Change
from uuvsim.path import ReferencePath
from uuvsim.scenario import Scenario

if TYPE_CHECKING:   # rerun is imported only for a run that records (supervisor.run.launcher)
    from supervisor.results.recording import Recorder

#: How often the live display prints when stderr is not a terminal (s).
PROGRESS_EVERY_S = 2.0
#: How many steps apart the streams the supervisor hears may reach it. It is in no lockstep,
#: and each subscription's callbacks run on a thread of their own and wait on one lock, so
#: honest telemetry of step k can come long before plant k - 1: with a lead of T_max + 10
#: steps (node.StepWindow's), sim2 through the processes once dropped all six followers'
#: telemetry of three steps as ``early`` (2026-12-22), and the summary lost 4 broadcasts.
#: Telemetry stamped beyond the newest plant + this is early and not kept (memory stays
#: bounded: at most this many steps of telemetry per follower wait for their plant), and a
#: drained step's silent set and telemetry digests are kept this long.
STREAM_SKEW_STEPS = 2000


@dataclass
class Collector:
    """What the supervisor hears, put in step order for the summary and the recording."""

    scenario: Scenario
    builder: summary_mod.SummaryBuilder
    recorder: Recorder | None
    series: SeriesWriter
    lock: threading.Lock = field(default_factory=threading.Lock)
    plants: dict[int, codec.PlantTruth] = field(default_factory=dict)
    next_step: int = 0
    channel_totals: codec.ChannelTotals = field(default_factory=codec.ChannelTotals)
    in_flight: int = 0
    #: (role-id, session id) -> its health's rejected counts by cause (codec.REJECT_CAUSES),
    #: so that a restarted vehicle's incarnations add up.
    rejected_by: dict[tuple[str, str], tuple[int, ...]] = field(default_factory=dict)
    cpu_by: dict[str, float] = field(default_factory=dict)
    #: Telemetry waiting for its step's plant message, and the silent set of drained steps: a
    #: step's telemetry counts only if the ocean applied that vehicle's command (a vehicle
    #: dropped for a hang may still publish the steps it was too late for).
    pending: dict[int, list] = field(default_factory=dict)
    silent_at: dict[int, frozenset] = field(default_factory=dict)
    #: False in real time: a late command is applied a step later, and its broadcast went out.
    lockstep: bool = True
    #: Departures and joins announced by the ocean.
    membership: list[Change] = field(default_factory=list)
    #: What the supervisor itself rejected, by cause (its bus's, and the telemetry below).
    own_rejected: dict[str, int] = field(
        default_factory=lambda: dict.fromkeys(codec.REJECT_CAUSES, 0))
    #: Step -> vehicle -> the digest of its telemetry taken for that step: one per vehicle and
    #: step. A second copy (a member's bug, or a process taken over: 50 copies used to count
    #: 50 broadcasts) is dropped as a ``duplicate`` or ``conflicting``.
    telemetry_seen: dict[int, dict[int, bytes]] = field(default_factory=dict)
    #: The newest step of the ocean's plant messages: telemetry stamped beyond it by more than
    #: STREAM_SKEW_STEPS is ``early``, and not kept. Telemetry of step k answers state k, out
    #: only after plant k - 1, but Zenoh orders each sender's messages, not those of different
    #: senders.
    newest_plant: int = -1

    def __post_init__(self):
        self.path = ReferencePath(self.scenario.leader)

    def on_plant(self, m: codec.Message, _i) -> None:
        with self.lock:
            self.newest_plant = max(self.newest_plant, m.step)
            if m.step >= self.next_step:
                self.plants[m.step] = m.body

    def on_telemetry(self, m: codec.Message, i: int) -> str | None:
        with self.lock:
            if m.step > self.newest_plant + STREAM_SKEW_STEPS:
                return "early"
            seen = self.telemetry_seen.setdefault(m.step, {})
            if i in seen:
                return "duplicate" if seen[i] == m.digest else "conflicting"
            seen[i] = m.digest
            if m.step in self.silent_at:
                self._telemetry(m.step, i, m.body)
            elif m.step >= self.next_step:
                self.pending.setdefault(m.step, []).append((i, m.body))
        return None

    def _telemetry(self, k: int, i: int, t) -> None:
        if (self.lockstep and i in self.silent_at[k]) or i not in self.builder.broadcasts:
            return
        self.builder.add_telemetry(i, t.triggered, t.fallback, tuple(t.solve_ms),
                                   t.budget_hits, t.rejected_packets, t.lost_link,
                                   t.outer_iterations)
        self.series.add_control(k, i, t.triggered, t.interval, t.fallback, t.nu_ref,
                                t.disturbance, t.costs, t.lost_link, t.outer_iterations)
        if self.recorder is not None:
            self.recorder.add_telemetry(k, i, t.triggered, t.interval, t.nu_ref, t.disturbance,
                                        t.lost_link)

    def on_control(self, m: codec.Message, _i) -> None:
        c = m.body
        if m.role != "ocean" or c.action not in (topics.ANNOUNCE_LEFT, topics.ANNOUNCE_JOIN):
            return
        with self.lock:
            self.membership.append(Change(
                c.value, membership.LEFT if c.action == topics.ANNOUNCE_LEFT else membership.JOINED,
                c.target, c.text))

    def on_channel(self, m: codec.Message, _i) -> None:
        r = m.body
        with self.lock:
            self.channel_totals = r.totals
            self.in_flight = r.in_flight
            # the report of step k lists what went into the inboxes of step k + 1
            self.series.add_deliveries(m.step + 1, r.delivered)
            if self.recorder is not None and m.step + 1 < self.scenario.steps:
                # stamped as in-process: the step of the inboxes it filled
                self.recorder.add_channel(m.step + 1, r.delivered, r.totals, r.in_flight,
                                          r.events)

    def on_health(self, m: codec.Message, _i) -> str | None:
        with self.lock:
            key = f"{m.role}-{m.id}"
            counts = m.body.rejected
            if len(counts) != len(codec.REJECT_CAUSES):
                return "malformed"
            was = self.rejected_by.get((key, m.body.zid), counts)
            self.rejected_by[(key, m.body.zid)] = tuple(map(max, was, counts))
            name = m.role if m.role != "vehicle" else key
            self.cpu_by[name] = max(self.cpu_by.get(name, 0.0), m.body.cpu_s)
        return None

    def drain(self) -> None:
        """Adds every plant message that is next in step order."""
        with self.lock:
            while self.next_step in self.plants:
                k = self.next_step
                p = self.plants.pop(k)
                eta0, _ = self.path.sample(k * self.scenario.dt_s)
                etas = {i: p.eta[n] for n, i in enumerate(p.ids)}
                currents = {i: p.current[n] for n, i in enumerate(p.ids)}
                errors = self.builder.add_step(k, etas, eta0, currents, p.silent, p.clamped)
                self.silent_at[k] = frozenset(p.silent)
                self.silent_at.pop(k - STREAM_SKEW_STEPS, None)
                self.telemetry_seen.pop(k - STREAM_SKEW_STEPS, None)
                for i, t in self.pending.pop(k, []):
                    self._telemetry(k, i, t)
                for i in p.late:
                    self.builder.deadline_misses[i] += 1
                truth = {i: (p.eta[n], p.nu[n], p.tau[n], p.tau_d[n], p.current[n])
                         for n, i in enumerate(p.ids)}
                self.series.add_plant(k, eta0, truth, errors, p.silent, p.late)
                if self.recorder is not None:
                    self.recorder.add_plant(k, eta0, truth, errors)
                self.next_step += 1

    def finish(self, killed: set[tuple[int, int]] = frozenset()) -> None:
        """The last plant messages, and the membership events; ``killed``: (step, vehicle) of
        the kills the supervisor did (an exit then is a kill)."""
        self.drain()
        for change in self.membership:
            if change.cause == topics.EXITED and (change.step, change.target) in killed:
                change = dataclasses.replace(change, cause=topics.KILLED)
            self.builder.add_membership(change)
        self.builder.channel = summary_mod.channel_section(self.channel_totals)
        rejected = dict(self.own_rejected)
        for counts in self.rejected_by.values():
            for cause, n in zip(codec.REJECT_CAUSES, counts, strict=True):
                rejected[cause] += n
        self.builder.rejected = rejected
        self.builder.cpu_s = {**self.cpu_by, "supervisor": time.process_time()}


class Progress:
    """A one-line live display: sim time, steps/s, real-time factor, broadcasts, in flight."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.start = time.monotonic()
        self.last = 0.0
        self.tty = sys.stderr.isatty()

    def show(self, step: int, broadcasts: dict[int, int], in_flight: int,
             force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self.last < (0.5 if self.tty else PROGRESS_EVERY_S):
            return
        self.last = now
        wall = max(now - self.start, 1e-9)
        sim = step * self.scenario.dt_s
        text = (f"step {step}/{self.scenario.steps}  t={sim:7.1f} s  {step / wall:6.1f} steps/s"
                f"  x{sim / wall:5.1f} real time  broadcasts "
                + " ".join(f"{i}:{n}" for i, n in broadcasts.items())
                + f"  in flight {in_flight}")
        if self.tty:
            sys.stderr.write("\r" + text[:200].ljust(120))
        else:
            sys.stderr.write(text + "\n")
        sys.stderr.flush()

    def done(self) -> None:
        if self.tty:
            sys.stderr.write("\n")
