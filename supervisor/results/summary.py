"""The run summary (docs/architecture.md section 1): one builder shared by both runners.

The formation error of follower i at step k is ||p_i - p_0 - Delta_i|| (m): true plant position
against the leader's reference position and the position part of Delta_i (paper eq. 3). The
full error of eq. 3, ||eta_i - eta_0 - Delta_i|| over x, y, z (m) and theta, psi (rad, each
angle difference wrapped into [-pi, pi)), is reported beside it as ``*_eta_error_*``.
``trajectory_sha256`` hashes the float64 bytes of every follower's true eta at every step, in
step order and then follower-id order, so two runs compare bit for bit.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uuvsim import model
from uuvsim.codec import OUTCOME_FIELDS, OUTCOMES, REJECT_CAUSES, ChannelTotals
from uuvsim.files import write_json
from uuvsim.membership import LEFT, Change
from uuvsim.scenario import Scenario

SCHEMA = 1
#: Errors are reported for t >= this (paper section 4: "after 30 s").
SETTLE_S = 30.0
#: A follower has settled once its error stays below this (m; paper Fig. 10: "within 0.1 m").
SETTLED_BELOW_M = 0.1
#: The paper's error bounds after SETTLE_S (m): Simulation 1 (Fig. 10) and 2 (Fig. 15).
PAPER_ERROR_BOUND_M = {"sim1": 0.1, "sim2": 0.07}
#: The paper's Table 1: self-triggered broadcasts of UUV1..UUV6 in Simulation 2 (7500 steps).
PAPER_TABLE1_BROADCASTS = (1674, 1638, 1650, 1623, 1642, 1645)


class SummaryBuilder:
    """A run's figures as its steps, telemetry, faults and membership events come in (from the
    in-process runner or the supervisor's collector); :meth:`summary` types them as a Summary,
    :meth:`build` gives summary.json's contents."""

    def __init__(self, scenario: Scenario, mode: str):
        self.scenario = scenario
        self.mode = mode
        self.ids = scenario.follower_ids
        self._hash = hashlib.sha256()
        self.steps = 0
        self._sq = {i: 0.0 for i in self.ids}
        self._n = {i: 0 for i in self.ids}
        self._max = {i: 0.0 for i in self.ids}
        self._eta_sq = {i: 0.0 for i in self.ids}
        self._eta_max = {i: 0.0 for i in self.ids}
        self._offsets = {i: np.asarray(scenario.follower(i).offset, dtype=float)
                         for i in self.ids}
        self._last_unsettled = {i: -1 for i in self.ids}
        self._final = {i: None for i in self.ids}
        self._current_sum = {i: 0.0 for i in self.ids}
        self._current_max = {i: 0.0 for i in self.ids}
        self.broadcasts = {i: 0 for i in self.ids}
        self.fallbacks = {i: 0 for i in self.ids}
        self.budget_hits = {i: 0 for i in self.ids}
        #: The outer solver's iterations, over the run and per trigger (every follower's).
        self.outer_iterations = {i: 0 for i in self.ids}
        self._iterations_per_trigger: list[int] = []
        #: Neighbour packets a follower dropped as ones the protocol cannot produce.
        self.rejected_packets = {i: 0 for i in self.ids}
        #: Steps it flew on its lost-link behaviour (no fresh prediction of anyone it hears).
        self.lost_link_steps = {i: 0 for i in self.ids}
        #: Steps whose command the thrusters saturated (ocean.plant: beyond tau_max).
        self.clamped_commands = {i: 0 for i in self.ids}
        self.restarts = {i: 0 for i in self.ids}
        self.deadline_misses = {i: 0 for i in self.ids}
        #: Steps with no command of the follower applied (dead, hung, late, not yet joined).
        self.silent_steps = {i: 0 for i in self.ids}
        #: Per follower: every departure and join, {"step", "t_s", "event", "cause"}.
        self.membership: dict[int, list[dict]] = {i: [] for i in self.ids}
        self.channel = channel_section(ChannelTotals())
        #: Messages the run's processes dropped, by cause (codec.REJECT_CAUSES).
        self.rejected: dict[str, int] = dict.fromkeys(REJECT_CAUSES, 0)
        #: Sessions seen on the run's own router that were none of its processes.
        self.foreign_sessions = 0
        #: CPU seconds used, per process ("ocean", "vehicle-1", ..., "supervisor"; a restarted
        #: vehicle: its incarnation that used the most, as each reports its own).
        self.cpu_s: dict[str, float] = {}
        self._outer_ms: list[float] = []
        self._inner_ms: list[float] = []
        #: What was done to the fleet (scheduled faults, outages and fault commands), each in
        #: the scenario's own ``[[faults]]`` form plus its step and source, so that
        #: ``supervisor up --faults-from summary.json`` replays a session.
        self.faults: list[dict] = [
            {"at_s": f.at_s, "action": f.action,
             **({"link": list(f.link)} if f.link else {"target": f.target}),
             "duration_s": f.duration_s, "step": f.step(scenario.dt_s), "source": "scenario"}
            for f in scenario.faults if f.action == "outage"]

    def add_step(self, k: int, etas: dict[int, np.ndarray], eta0: np.ndarray,
                 currents: dict[int, np.ndarray] | None = None,
                 silent=(), clamped=()) -> dict[int, float]:
        """Adds the true poses (and the NED current each vehicle felt, m/s, the followers whose
        command was not applied and those whose command was saturated) at step k; returns each
        follower's formation error (m)."""
        errors = {}
        for i in silent:
            self.silent_steps[i] += 1
        for i in clamped:
            self.clamped_commands[i] += 1
        for i, v in (currents or {}).items():
            speed = float(np.linalg.norm(v))
            self._current_sum[i] += speed
            self._current_max[i] = max(self._current_max[i], speed)
        settled = k * self.scenario.dt_s >= SETTLE_S - 1e-9
        for i in self.ids:
            eta = np.ascontiguousarray(etas[i], dtype="<f8")
            self._hash.update(eta.tobytes())
            full = eta - eta0 - self._offsets[i]                      # eq. 3
            full[model.ANGLES] = (full[model.ANGLES] + math.pi) % (2 * math.pi) - math.pi
            err = float(np.linalg.norm(full[model.POSITION]))
            errors[i] = err
            self._final[i] = err
            if err >= SETTLED_BELOW_M:
                self._last_unsettled[i] = k
            if settled:
                eta_err = float(np.linalg.norm(full))
                self._sq[i] += err * err
                self._n[i] += 1
                self._max[i] = max(self._max[i], err)
                self._eta_sq[i] += eta_err * eta_err
                self._eta_max[i] = max(self._eta_max[i], eta_err)
        self.steps = k + 1
        return errors

    def add_fault(self, step: int, action: str, target: int, source: str) -> None:
        """Records a vehicle fault (kill, restart, stop, cont) as it was carried out."""
        self.faults.append({"at_s": round(step * self.scenario.dt_s, 9), "action": action,
                            "target": target, "step": step, "source": source})
        if action == "restart":
            self.restarts[target] += 1

    def add_membership(self, change: Change) -> None:
        """A follower left or joined the run (uuvsim.membership)."""
        if change.target in self.membership:
            self.membership[change.target].append({
                "step": change.step, "t_s": round(change.step * self.scenario.dt_s, 9),
                "event": change.event, "cause": change.cause})

    def add_telemetry(self, i: int, triggered: bool, fallback: bool,
                      solve_ms: tuple[float, float] | None = None, budget_hits: int = 0,
                      rejected_packets: int = 0, lost_link: bool = False,
                      outer_iterations: int = 0) -> None:
        """One step's telemetry of follower i; ``solve_ms``: (outer, inner) solve times;
        ``budget_hits``: outer variants that ended on their iteration budget;
        ``rejected_packets``: neighbour packets it dropped as malformed; ``lost_link``: it
        held no fresh prediction of anyone (controller.lost_link in force);
        ``outer_iterations``: the outer solver's iterations at a trigger."""
        self.lost_link_steps[i] += int(lost_link)
        self.broadcasts[i] += int(triggered)
        self.fallbacks[i] += int(fallback)
        self.budget_hits[i] += int(budget_hits)
        self.outer_iterations[i] += int(outer_iterations)
        if triggered:
            self._iterations_per_trigger.append(int(outer_iterations))
        self.rejected_packets[i] += int(rejected_packets)
        if solve_ms is not None:
            if triggered:
                self._outer_ms.append(float(solve_ms[0]))
            self._inner_ms.append(float(solve_ms[1]))

    def build(self, wall_time_s: float) -> dict:
        """summary.json's contents: :meth:`summary`'s, as the file has them."""
        return self.summary(wall_time_s).to_dict()

    def summary(self, wall_time_s: float) -> Summary:
        """The run's typed summary, from what was added and the run's wall time (s)."""
        sim_time = self.steps * self.scenario.dt_s
        followers = {}
        for i in self.ids:
            n = self._n[i]
            followers[i] = FollowerSummary(
                broadcasts=self.broadcasts[i],
                max_error_after_30s_m=self._max[i] if n else None,
                rms_error_after_30s_m=math.sqrt(self._sq[i] / n) if n else None,
                max_eta_error_after_30s=self._eta_max[i] if n else None,
                rms_eta_error_after_30s=math.sqrt(self._eta_sq[i] / n) if n else None,
                settle_time_s=(round((self._last_unsettled[i] + 1) * self.scenario.dt_s, 6)
                               if ended_settled(self._final[i]) else None),
                final_error_m=self._final[i],
                solver_fallbacks=self.fallbacks[i],
                outer_budget_hits=self.budget_hits[i],
                outer_iterations=self.outer_iterations[i],
                clamped_commands=self.clamped_commands[i],
                rejected_packets=self.rejected_packets[i],
                lost_link_steps=self.lost_link_steps[i],
                restarts=self.restarts[i],
                deadline_misses=self.deadline_misses[i],
                silent_steps=self.silent_steps[i],
                membership=tuple(sorted(self.membership[i],
                                        key=lambda e: (e["step"], e["event"] != LEFT))),
            )
        return Summary(
            schema=SCHEMA,
            scenario=self.scenario.name,
            seed=self.scenario.seed,
            mode=self.mode,
            steps=self.steps,
            dt_s=self.scenario.dt_s,
            wall_time_s=round(wall_time_s, 3),
            realtime_factor=round(sim_time / wall_time_s, 3) if wall_time_s > 0 else None,
            followers=followers,
            channel=dict(self.channel),
            rejected_messages={"total": sum(self.rejected.values()), **self.rejected},
            foreign_sessions=self.foreign_sessions,
            faults=tuple(sorted(self.faults, key=lambda f: f["step"])),
            ocean=self._ocean(),
            solve_ms={"outer_per_trigger": _stats(self._outer_ms),
                      "inner_per_step": _stats(self._inner_ms)},
            cpu_s={k: round(v, 3) for k, v in sorted(self.cpu_s.items())},
            trajectory_sha256=self._hash.hexdigest(),
            outer_iterations_per_trigger=_stats(self._iterations_per_trigger),
        )

    def _ocean(self) -> dict:
        """The current components and the speed (m/s) each follower felt, mean and max."""
        steps = max(self.steps, 1)
        by = {str(i): {"mean": round(self._current_sum[i] / steps, 6),
                       "max": round(self._current_max[i], 6)} for i in self.ids}
        return {"currents": [dataclasses.asdict(c) for c in self.scenario.ocean.currents],
                "speed_m_s": {"mean": round(sum(self._current_sum.values())
                                            / (steps * len(self.ids)), 6),
                              "max": round(max(self._current_max.values()), 6)},
                "speed_by_follower_m_s": by}


def channel_text(ch: dict) -> str:
    """The summary's channel section in one line: copies sent, delivered, dropped (by cause),
    delays and packet bytes."""
    causes = ", ".join(f"{ch[OUTCOME_FIELDS[o]]} {o}" for o in OUTCOMES[1:]   # not delivered
                       if ch.get(OUTCOME_FIELDS[o]))
    text = (f"sent {ch['sent']}, delivered {ch['delivered']}, dropped {ch['dropped']}"
            f"{f' ({causes})' if causes else ''}")
    if ch.get("mean_delay_steps") is not None:
        text += (f"; delay mean {ch['mean_delay_steps']:.2f} max {ch['max_delay_steps']} "
                 f"steps, {ch['mean_packet_bytes']:.0f} B per packet")
    if ch.get("offered_load") is not None:
        mac = ", ".join(f"{ch[k]} {k}" for k in ("rescheduled", "backoffs") if ch.get(k))
        text += (f"; medium: offered {ch['offered_load']:.0%}, busy {ch['airtime_use']:.0%}"
                 f"{f' ({mac})' if mac else ''}")
    return text


def rejected_text(rejected: dict) -> str:
    """``53 (duplicate 50, early 3)``: the total and every cause that is not 0."""
    causes = ", ".join(f"{c} {n}" for c, n in rejected.items() if c != "total" and n)
    return f"{rejected['total']}" + (f" ({causes})" if causes else "")


def _foreign(summary: dict) -> str:
    n = summary.get("foreign_sessions", 0)
    return f", FOREIGN SESSIONS {n} (see the log)" if n else ""


def _stats(values: list[float]) -> dict | None:
    """Median, 95th and 99th percentiles, maximum and count of ``values`` (solve times in ms,
    or iterations), or None without any."""
    if not values:
        return None
    return {"median": round(float(np.median(values)), 4),
            "p95": round(float(np.percentile(values, 95)), 4),
            "p99": round(float(np.percentile(values, 99)), 4),
            "max": round(float(np.max(values)), 4), "n": len(values)}


def write(summary: dict | Summary, out_dir: Path) -> Path:
    """Writes summary.json into ``out_dir`` (a built summary or a typed one)."""
    data = summary.to_dict() if isinstance(summary, Summary) else summary
    return write_json(Path(out_dir) / "summary.json", data)


class SummaryError(ValueError):
    """A file that is not a run's summary.json."""


@dataclass(frozen=True)
class FollowerSummary:
    """One follower's figures (summary.json's ``followers`` section; docs/architecture.md
    section 1). The counters after ``final_error_m`` came with later versions: an older
    summary reads with them 0."""

    broadcasts: int
    max_error_after_30s_m: float | None
    rms_error_after_30s_m: float | None
    max_eta_error_after_30s: float | None
    rms_eta_error_after_30s: float | None
    #: From when on (s) the follower's error stayed below SETTLED_BELOW_M to the end of the run;
    #: None where it had not settled (its error at the end was SETTLED_BELOW_M or more).
    settle_time_s: float | None
    final_error_m: float | None
    solver_fallbacks: int = 0
    outer_budget_hits: int = 0
    #: The outer solver's iterations over the run (Gauss-Newton steps, or ipopt's).
    outer_iterations: int = 0
    clamped_commands: int = 0
    rejected_packets: int = 0
    lost_link_steps: int = 0
    restarts: int = 0
    deadline_misses: int = 0
    silent_steps: int = 0
    membership: tuple = ()


@dataclass(frozen=True)
class Summary:
    """A run's summary.json, typed: what SummaryBuilder.build gives and :func:`read` reads
    back (the run's sections as the file has them; ``followers`` by id)."""

    schema: int
    scenario: str
    seed: int
    mode: str
    steps: int
    dt_s: float
    wall_time_s: float
    realtime_factor: float | None
    followers: dict[int, FollowerSummary]
    channel: dict
    rejected_messages: dict
    foreign_sessions: int
    faults: tuple
    ocean: dict
    solve_ms: dict
    cpu_s: dict
    trajectory_sha256: str
    #: Median, p95, p99, max and count of the outer solver's iterations per trigger, over every
    #: follower's triggers (None: no trigger; a summary of an older version has none).
    outer_iterations_per_trigger: dict | None = None

    @classmethod
    def from_dict(cls, data: dict) -> Summary:
        """The typed summary of a summary.json's contents (SummaryError if it is none)."""
        try:
            followers = {int(i): FollowerSummary(**{**f, "membership": tuple(
                f.get("membership", ()))}) for i, f in data["followers"].items()}
            fields = [f for f in dataclasses.fields(cls) if f.name not in ("followers", "faults")]
            return cls(followers=followers, faults=tuple(data.get("faults", ())),
                       **{f.name: data[f.name] for f in fields
                          if f.name in data or f.default is dataclasses.MISSING})
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise SummaryError(f"not a run summary: {err!r}") from None

    def to_dict(self) -> dict:
        """summary.json's contents (followers by id as text, as JSON keys are)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["followers"] = {str(i): {**dataclasses.asdict(f), "membership": list(f.membership)}
                            for i, f in self.followers.items()}
        out["faults"] = list(self.faults)
        return out


def read(folder: Path) -> Summary:
    """The summary.json of a run folder, typed (SummaryError if it is none, OSError if it
    cannot be read)."""
    path = Path(folder) / "summary.json"
    try:
        data = json.loads(path.read_text("utf-8"))
    except ValueError as err:
        raise SummaryError(f"{path}: not JSON ({err})") from None
    return Summary.from_dict(data)



def cell(value, spec: str) -> str:
    """A number of a printed table as ``format(value, spec)``, or "-" where there is none."""
    return "-" if value is None else format(value, spec)


def ended_settled(final_error_m: float | None) -> bool:
    """Whether a follower whose error at the end of the run was ``final_error_m`` (None: it had
    no step) ended within SETTLED_BELOW_M of its slot."""
    return final_error_m is not None and final_error_m < SETTLED_BELOW_M


def settled(follower: dict) -> bool:
    """Whether a follower of a summary ended within SETTLED_BELOW_M of its slot (it settled, at
    its ``settle_time_s``)."""
    return ended_settled(follower["final_error_m"])


def verdict(summary: dict) -> str:
    """One line on the formation: whether every follower settled within SETTLED_BELOW_M of its
    slot, when the last one did, and how far off each one ended."""
    f = summary["followers"]
    t = summary["steps"] * summary["dt_s"]
    off = [i for i, v in f.items() if not settled(v)]
    if off:
        names = ", ".join(f"UUV{i} ({cell(f[i]['final_error_m'], '.2f')} m off)" for i in off)
        rest = f"; the others within {SETTLED_BELOW_M} m" if len(off) < len(f) else ""
        return f"formation: not settled after {t:.1f} s: {names}{rest}"
    last = max(f, key=lambda i: f[i]["settle_time_s"])
    worst = max(v["final_error_m"] for v in f.values())
    return (f"formation: all {len(f)} followers settled within {SETTLED_BELOW_M} m of their "
            f"slots (the last, UUV{last}, at {f[last]['settle_time_s']:.1f} s) and ended within "
            f"{worst:.4f} m")


def table(summary: dict) -> str:
    """A Table-1-style printout: first what happened (a verdict; when each follower settled and
    its error at the end), then the paper's broadcasts and errors after 30 s, and the counters,
    per follower."""
    ids = list(summary["followers"])
    rows = [("", *[f"UUV{i}" for i in ids])]
    f = summary["followers"]
    rows.append((f"settled (< {SETTLED_BELOW_M} m) at",
                 *[cell(f[i]["settle_time_s"], ".1f") + " s" if settled(f[i]) else "not yet"
                   for i in ids]))
    rows.append(("error at the end (m)", *[cell(f[i]["final_error_m"], ".4f") for i in ids]))
    # what a periodic controller (H = 1) would send: one broadcast per step (Table 1's row)
    rows.append(("Periodic (1 per step)", *[str(summary["steps"]) for _ in ids]))
    rows.append(("Self-triggered", *[str(f[i]["broadcasts"]) for i in ids]))
    rows.append((f"max err t>={SETTLE_S:.0f}s (m)",
                 *[cell(f[i]["max_error_after_30s_m"], ".4f") for i in ids]))
    rows.append((f"rms err t>={SETTLE_S:.0f}s (m)",
                 *[cell(f[i]["rms_error_after_30s_m"], ".4f") for i in ids]))
    rows.append(("solver fallbacks", *[str(f[i]["solver_fallbacks"]) for i in ids]))
    rows.append(("outer budget hits", *[str(f[i].get("outer_budget_hits", 0)) for i in ids]))
    rows.append(("outer iterations", *[str(f[i].get("outer_iterations", 0)) for i in ids]))
    rows.append(("clamped commands", *[str(f[i].get("clamped_commands", 0)) for i in ids]))
    rows.append(("rejected packets", *[str(f[i].get("rejected_packets", 0)) for i in ids]))
    rows.append(("lost-link steps", *[str(f[i].get("lost_link_steps", 0)) for i in ids]))
    rows.append(("silent steps", *[str(f[i].get("silent_steps", 0)) for i in ids]))
    widths = [max(len(r[c]) for r in rows) for c in range(len(rows[0]))]
    lines = [verdict(summary)]
    lines += ["  ".join(cell.rjust(w) if c else cell.ljust(w)
                        for c, (cell, w) in enumerate(zip(r, widths, strict=True))) for r in rows]
    lines.append(f"channel: {channel_text(summary['channel'])}; rejected messages "
                 f"{rejected_text(summary['rejected_messages'])}"
                 f"{_foreign(summary)}; "
                 f"{summary['steps']} steps in {summary['wall_time_s']:.1f} s "
                 f"(x{summary['realtime_factor']} real time)")
    return "\n".join(lines)


def channel_section(t: ChannelTotals) -> dict:
    """The summary's ``channel`` section from the channel's totals (both runners)."""
    return {"sent": t.sent, "delivered": t.delivered, "dropped": t.dropped, "lost": t.lost,
            "collided": t.collided, "half_duplex": t.half_duplex, "late": t.late,
            "stale": t.stale, "superseded": t.superseded, "transmissions": t.transmissions,
            "mean_delay_steps": t.delay_sum / t.delivered if t.delivered else None,
            "max_delay_steps": t.delay_max if t.delivered else None,
            "mean_packet_bytes": t.bytes_sent / t.transmissions if t.transmissions else None,
            "max_rebuilt_error_m": t.rebuilt_error_m, "max_rebuilt_error_rad": t.rebuilt_error_rad,
            # the medium (acoustic model): the airtime offered by the nodes (the sum over nodes
            # of airtime x frames per second), the share of time it was busy, the MACs' counts
            "offered_load": t.offered_s / t.elapsed_s if t.elapsed_s else None,
            "airtime_use": t.busy_s / t.elapsed_s if t.elapsed_s else None,
            "rescheduled": t.rescheduled, "backoffs": t.backoffs}
