"""The Rerun recording of a run: every rerun call of the project is in this module.

Entities (NED world frame, logged as Forward-Right-Down so the viewer shows depth downwards):

- ``world/leader/path`` (static): the leader's reference path; ``world/leader``: its position;
- ``world/uuv<i>``: follower i's true position, ``world/uuv<i>/heading``: its attitude (an
  arrow along the body x axis), ``world/uuv<i>/slot``: its target slot eta_0 + Delta_i;
  ``world/uuv<i>/path`` (static, at the end): its whole trajectory;
- ``plots/error/uuv<i>``: formation error ||p_i - p_0 - Delta_i|| (m);
- ``plots/interval/uuv<i>``: the interval H it chose (steps), ``plots/trigger/uuv<i>``: a
  point at each broadcast, ``plots/interval/lost_link/uuv<i>``: a cross at 0 at each step it
  flew on its lost-link behaviour (controller.lost_link); while a vehicle is silent (dead,
  hung) its telemetry series break;
- ``plots/uuv<i>/eta``, ``nu``, ``tau``, ``nu_ref``, ``disturbance/estimate`` (FESO),
  ``disturbance/true`` (what the nominal model misses);
- ``plots/channel/delay`` (mean delay of the packets delivered, steps), ``plots/channel/dropped``
  (total) and ``plots/channel/in_flight``; ``plots/drops/<cause>``: the running count of copies
  lost, collided, half-duplex, late (and stale, superseded);
- per link j -> i of the graph, at the step each copy's fate was settled (the inbox it
  filled): ``plots/links/outcome/<j>to<i>`` (the index in codec.OUTCOMES: 0 delivered, 1 lost,
  2 collided, 3 half-duplex, 4 late, 5 stale, 6 superseded), ``plots/links/delay/<j>to<i>``
  (steps, delivered copies); with the acoustic model ``plots/links/range/<j>to<i>`` (m) and
  ``plots/links/snr/<j>to<i>`` (dB);
- ``events``: a text log of every fault carried out and every departure and join of a
  follower (its cause), at its step;
- with an ocean current: ``world/uuv<i>/current``, a white arrow of the current at the vehicle
  (CURRENT_ARROW_S seconds of drift long); ``world/current``, the field on a coarse grid over the
  route at the fleet's mean depth, every SLICE_EVERY_S (one scale for the whole run: the
  strongest current of the first slice fills 80 % of a cell); ``plots/current/uuv<i>``, the
  current speed each vehicle feels (m/s).

Timelines: ``step`` (sequence) and ``sim_time`` (duration). Data are buffered and sent with
``send_columns`` every ``flush_every`` steps (per-row logging costs ~100x more).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ocean.plant import current_field
from supervisor.results.colours import LEADER as LEADER_COLOUR
from supervisor.results.colours import colour
from uuvsim import codec
from uuvsim.membership import LEFT
from uuvsim.model import ETA_NAMES, NU_NAMES, POSITION, TAU_NAMES, rotation
from uuvsim.path import ReferencePath
from uuvsim.scenario import Scenario

APP_ID = "uuv-formation"
FLUSH_EVERY = 500
#: Length of the heading arrow in the 3D view (m).
HEADING_ARROW_M = 2.5
#: A current arrow is the drift of this many seconds (0.3 m/s: 6 m).
CURRENT_ARROW_S = 20.0
#: The field slice: a SLICE_CELLS x SLICE_CELLS grid over the route, redrawn every SLICE_EVERY_S.
SLICE_CELLS = 15
SLICE_EVERY_S = 10.0
#: Margin (m) of the slice around the route's horizontal extent.
SLICE_MARGIN_M = 20.0
#: The causes a packet copy is dropped for (codec.OUTCOMES after "delivered"), and their colours.
DROP_CAUSES = codec.OUTCOMES[1:]
#: The outcome view's title: the index each outcome is plotted at.
OUTCOME_VIEW = "Outcome (" + ", ".join(f"{n} {o}" for n, o in enumerate(codec.OUTCOMES)) + ")"
_DROP_COLOURS = {"lost": (150, 150, 150), "collided": (230, 90, 60), "half-duplex": (200, 80, 200),
                 "late": (240, 200, 40), "stale": (150, 110, 60), "superseded": (90, 160, 230)}
_CURRENT_COLOUR = (240, 240, 240)
_SLICE_COLOUR = (90, 160, 230, 140)


def _slice_grid(route: np.ndarray) -> tuple[np.ndarray, float]:
    """(north, east) points of the slice grid over the route's extent (m), and the cell size."""
    lo, hi = route[:, :2].min(axis=0) - SLICE_MARGIN_M, route[:, :2].max(axis=0) + SLICE_MARGIN_M
    cell = float(max(hi - lo)) / (SLICE_CELLS - 1)
    centre = (lo + hi) / 2.0
    axis = (np.arange(SLICE_CELLS) - (SLICE_CELLS - 1) / 2.0) * cell
    n, e = np.meshgrid(centre[0] + axis, centre[1] + axis)
    return np.column_stack([n.ravel(), e.ravel()]), cell


def blueprint(ids: tuple[int, ...], currents: bool = False,
              acoustic: bool = False) -> rrb.Blueprint:
    """The layout ``rerun run.rrd`` opens on: the 3D formation beside errors and intervals."""
    per_vehicle = [
        rrb.Vertical(
            rrb.TimeSeriesView(origin=f"plots/uuv{i}/eta", name=f"UUV{i} eta"),
            rrb.TimeSeriesView(origin=f"plots/uuv{i}/nu", name=f"UUV{i} nu / nu_ref",
                               contents=[f"plots/uuv{i}/nu", f"plots/uuv{i}/nu_ref"]),
            rrb.TimeSeriesView(origin=f"plots/uuv{i}/tau", name=f"UUV{i} tau"),
            rrb.TimeSeriesView(origin=f"plots/uuv{i}/disturbance",
                               name=f"UUV{i} disturbance: FESO vs true"),
            name=f"UUV{i}")
        for i in ids]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="Formation (NED)"),
            rrb.Tabs(
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="plots/error", name="Formation error (m)"),
                    rrb.TimeSeriesView(origin="plots/interval", name="Interval H* (steps)"),
                    rrb.TimeSeriesView(origin="plots/channel", name="Channel"),
                    rrb.TimeSeriesView(origin="plots/drops", name="Copies dropped, by cause"),
                    rrb.TextLogView(origin="events", name="Events"),
                    *([rrb.TimeSeriesView(origin="plots/current", name="Current speed (m/s)")]
                      if currents else []),
                    name="Fleet"),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="plots/links/outcome", name=OUTCOME_VIEW),
                    rrb.TimeSeriesView(origin="plots/links/delay", name="Delay (steps)"),
                    *([rrb.TimeSeriesView(origin="plots/links/range", name="Range (m)"),
                       rrb.TimeSeriesView(origin="plots/links/snr", name="SNR (dB)")]
                      if acoustic else []),
                    name="Links"),
                *per_vehicle),
            column_shares=[3, 2]),
        collapse_panels=True)


class Recorder:
    """Buffers a run's data and writes ``run.rrd`` in columns."""

    def __init__(self, path: Path, scenario: Scenario, run_id: str,
                 flush_every: int = FLUSH_EVERY):
        self.scenario = scenario
        self.ids = scenario.follower_ids
        self.flush_every = flush_every
        self.rec = rr.RecordingStream(APP_ID, recording_id=run_id)
        self.current = current_field(scenario)
        self.rec.save(str(path), default_blueprint=blueprint(
            self.ids, self.current is not None, scenario.channel.model == "acoustic"))
        self._rows: dict[str, list] = defaultdict(list)
        self._steps: dict[str, list[int]] = defaultdict(list)
        self._archetype: dict[str, str] = {}
        self._trail: dict[int, list[np.ndarray]] = defaultdict(list)
        self._last_telemetry: dict[int, int] = {}
        self._pending = 0
        self._slice_every = max(1, int(round(SLICE_EVERY_S / scenario.dt_s)))
        self._static()

    def _static(self) -> None:
        rec, sc = self.rec, self.scenario
        rec.log("world", rr.ViewCoordinates.FRD, static=True)
        path = ReferencePath(sc.leader)
        times = np.arange(0.0, sc.duration_s + 1e-9, 1.0)
        points = np.array([path.sample(t)[0][POSITION] for t in times])
        rec.log("world/leader/path", rr.LineStrips3D([points], colors=[LEADER_COLOUR],
                                                     radii=[0.15]), static=True)
        rec.log("world/leader", rr.Points3D.from_fields(colors=[LEADER_COLOUR], radii=[0.8]),
                static=True)
        for i in self.ids:
            c = colour(i)
            rec.log(f"world/uuv{i}", rr.Points3D.from_fields(colors=[c], radii=[0.6],
                                                             labels=[f"UUV{i}"]), static=True)
            rec.log(f"world/uuv{i}/slot", rr.Points3D.from_fields(colors=[c], radii=[0.25]),
                    static=True)
            rec.log(f"world/uuv{i}/heading", rr.Arrows3D.from_fields(colors=[c], radii=[0.12]),
                    static=True)
            rec.log(f"plots/error/uuv{i}", rr.SeriesLines(colors=[c], names=[f"UUV{i}"]),
                    static=True)
            rec.log(f"plots/interval/uuv{i}", rr.SeriesLines(colors=[c], names=[f"UUV{i}"]),
                    static=True)
            rec.log(f"plots/trigger/uuv{i}", rr.SeriesPoints(colors=[c], names=[f"UUV{i}"],
                                                             marker_sizes=[2.0]), static=True)
            rec.log(f"plots/interval/lost_link/uuv{i}",
                    rr.SeriesPoints(colors=[c], names=[f"UUV{i} lost link"], markers=["cross"],
                                    marker_sizes=[3.0]), static=True)
            for name, labels in (("eta", ETA_NAMES), ("nu", NU_NAMES), ("tau", TAU_NAMES),
                                 ("nu_ref", [f"{n}_ref" for n in NU_NAMES]),
                                 ("disturbance/estimate", [f"{n} FESO" for n in TAU_NAMES]),
                                 ("disturbance/true", [f"{n} true" for n in TAU_NAMES])):
                rec.log(f"plots/uuv{i}/{name}", rr.SeriesLines(names=list(labels)), static=True)
        rec.log("plots/channel/delay", rr.SeriesLines(names=["mean delay (steps)"]), static=True)
        rec.log("plots/channel/dropped", rr.SeriesLines(names=["dropped (total)"]), static=True)
        rec.log("plots/channel/in_flight", rr.SeriesLines(names=["in flight"]), static=True)
        for cause in DROP_CAUSES:
            rec.log(f"plots/drops/{cause}", rr.SeriesLines(colors=[_DROP_COLOURS[cause]],
                                                           names=[cause]), static=True)
        for j, i in sc.fleet.edges:
            link = f"{j}to{i}"
            c = LEADER_COLOUR if j == 0 else colour(j)
            rec.log(f"plots/links/outcome/{link}", rr.SeriesPoints(
                colors=[c], names=[f"{j} -> {i}"], marker_sizes=[2.0]), static=True)
            for name in ("delay", "range", "snr"):
                rec.log(f"plots/links/{name}/{link}", rr.SeriesLines(
                    colors=[c], names=[f"{j} -> {i}"]), static=True)
        if self.current is not None:
            self._grid, cell = _slice_grid(points)
            self._slice_cell = cell
            self._slice_scale: float | None = None
            rec.log("world/current", rr.Arrows3D.from_fields(colors=[_SLICE_COLOUR],
                                                             radii=[0.03 * cell]), static=True)
            for i in self.ids:
                rec.log(f"world/uuv{i}/current", rr.Arrows3D.from_fields(
                    colors=[_CURRENT_COLOUR], radii=[0.15]), static=True)
                rec.log(f"plots/current/uuv{i}", rr.SeriesLines(colors=[colour(i)],
                                                                names=[f"UUV{i}"]), static=True)

    def _add(self, entity: str, archetype: str, step: int, row) -> None:
        self._rows[entity].append(row)
        self._steps[entity].append(step)
        self._archetype[entity] = archetype

    def add_plant(self, k: int, eta0: np.ndarray, truth: dict, errors: dict[int, float]) -> None:
        """Step k's truth: ``truth[i] = (eta, nu, tau, tau_d, current)`` for the followers
        present (current: NED, m/s)."""
        self._add("world/leader", "points", k, eta0[POSITION])
        if self.current is not None and k % self._slice_every == 0 and truth:
            depth = float(np.mean([t[0][2] for t in truth.values()]))
            self._slice(k, depth)
        for i, (eta, nu, tau, tau_d, v_c) in truth.items():
            if self.current is not None:
                self._add(f"world/uuv{i}/current", "arrows", k,
                          np.concatenate([eta[POSITION], np.asarray(v_c) * CURRENT_ARROW_S]))
                self._add(f"plots/current/uuv{i}", "scalars", k, [float(np.linalg.norm(v_c))])
            offset = np.asarray(self.scenario.follower(i).offset)
            self._add(f"world/uuv{i}", "points", k, eta[POSITION])
            forward = rotation(eta)[:3, 0] * HEADING_ARROW_M
            self._add(f"world/uuv{i}/heading", "arrows", k,
                      np.concatenate([eta[POSITION], forward]))
            self._add(f"world/uuv{i}/slot", "points", k, eta0[POSITION] + offset[POSITION])
            self._add(f"plots/error/uuv{i}", "scalars", k, [errors[i]])
            self._add(f"plots/uuv{i}/eta", "scalars", k, eta)
            self._add(f"plots/uuv{i}/nu", "scalars", k, nu)
            self._add(f"plots/uuv{i}/tau", "scalars", k, tau)
            self._add(f"plots/uuv{i}/disturbance/true", "scalars", k, tau_d)
            self._trail[i].append(np.asarray(eta[POSITION], dtype=float))
        self._tick()

    def add_events(self, summary: dict) -> None:
        """Every fault and membership event of a finished run's summary, as a text log."""
        dt = self.scenario.dt_s
        def what(f: dict) -> str:
            if f.get("link"):
                return f"link {f['link']}"
            return f"{'node' if f['action'] == 'outage' else 'vehicle'} {f['target']}"

        rows = [(f["step"], f"fault: {f['action']} {what(f)}"
                            + (f" for {f['duration_s']:g} s" if f.get("duration_s") else "")
                            + f" ({f['source']})", "WARN")
                for f in summary.get("faults", [])]
        for i, f in summary["followers"].items():
            rows += [(e["step"], f"UUV{i} {e['event']}: {e['cause']}",
                      "WARN" if e["event"] == LEFT else "INFO")
                     for e in f.get("membership", [])]
        for step, text, level in sorted(rows):
            self.rec.set_time("step", sequence=step)
            self.rec.set_time("sim_time", duration=step * dt)
            self.rec.log("events", rr.TextLog(text, level=level))

    def _slice(self, k: int, depth: float) -> None:
        """The field on the grid at ``depth`` (m), logged at once (one row of many arrows)."""
        t = k * self.scenario.dt_s
        origins = np.column_stack([self._grid, np.full(len(self._grid), depth)])
        vectors = np.array([self.current.velocity(p, t) for p in origins])
        if self._slice_scale is None:
            strongest = float(np.max(np.linalg.norm(vectors, axis=1)))
            self._slice_scale = 0.8 * self._slice_cell / max(strongest, 1e-3)
        vectors *= self._slice_scale
        self.rec.set_time("step", sequence=k)
        self.rec.set_time("sim_time", duration=t)
        self.rec.log("world/current", rr.Arrows3D(origins=origins, vectors=vectors))

    def add_telemetry(self, k: int, i: int, triggered: bool, interval: int,
                      nu_ref: np.ndarray, disturbance: np.ndarray,
                      lost_link: bool = False) -> None:
        last = self._last_telemetry.get(i)
        if last is not None and k > last + 1:   # silent in between: break the lines
            gap = last + 1
            self._add(f"plots/interval/uuv{i}", "scalars", gap, [np.nan])
            self._add(f"plots/uuv{i}/nu_ref", "scalars", gap, np.full(len(nu_ref), np.nan))
            self._add(f"plots/uuv{i}/disturbance/estimate", "scalars", gap,
                      np.full(len(disturbance), np.nan))
        self._last_telemetry[i] = max(k, last if last is not None else k)
        self._add(f"plots/interval/uuv{i}", "scalars", k, [float(interval)])
        if triggered:
            self._add(f"plots/trigger/uuv{i}", "scalars", k, [float(i)])
        if lost_link:   # a mark at 0 in the interval view per step flown on lost link
            self._add(f"plots/interval/lost_link/uuv{i}", "scalars", k, [0.0])
        self._add(f"plots/uuv{i}/nu_ref", "scalars", k, nu_ref)
        self._add(f"plots/uuv{i}/disturbance/estimate", "scalars", k, disturbance)

    def add_channel(self, k: int, deliveries, totals: codec.ChannelTotals, in_flight: int,
                    events) -> None:
        """What the channel did for the inboxes of step k: the deliveries (codec.Delivery),
        its running totals, the copies in flight, and the fate of every copy it settled."""
        if deliveries:
            self._add("plots/channel/delay", "scalars", k,
                      [float(np.mean([d.delay for d in deliveries]))])
        self._add("plots/channel/dropped", "scalars", k, [float(totals.dropped)])
        self._add("plots/channel/in_flight", "scalars", k, [float(in_flight)])
        for cause in DROP_CAUSES:
            self._add(f"plots/drops/{cause}", "scalars", k,
                      [float(getattr(totals, codec.OUTCOME_FIELDS[cause]))])
        for e in events:
            link = f"{e.sender}to{e.receiver}"
            self._add(f"plots/links/outcome/{link}", "scalars", k,
                      [float(codec.OUTCOMES.index(e.outcome))])
            if e.outcome == "delivered":
                self._add(f"plots/links/delay/{link}", "scalars", k, [float(e.delay)])
            if e.range_m is not None:
                self._add(f"plots/links/range/{link}", "scalars", k, [e.range_m])
                self._add(f"plots/links/snr/{link}", "scalars", k, [e.snr_db])

    def _tick(self) -> None:
        self._pending += 1
        if self._pending >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        dt = self.scenario.dt_s
        for entity, rows in self._rows.items():
            if not rows:
                continue
            steps = np.asarray(self._steps[entity], dtype=np.int64)
            data = np.asarray(rows, dtype=float)
            if self._archetype[entity] == "points":
                columns = rr.Points3D.columns(positions=data)
            elif self._archetype[entity] == "arrows":
                columns = rr.Arrows3D.columns(origins=data[:, :3], vectors=data[:, 3:])
            else:
                columns = rr.Scalars.columns(scalars=data)
            self.rec.send_columns(entity, indexes=[rr.TimeColumn("step", sequence=steps),
                                                   rr.TimeColumn("sim_time",
                                                                 duration=steps * dt)],
                                  columns=columns)
            rows.clear()
            self._steps[entity].clear()
        self._pending = 0

    def close(self) -> None:
        """Flushes, logs every trajectory as a static line, and writes the file's footer."""
        self.flush()
        for i, trail in self._trail.items():
            if len(trail) > 1:
                self.rec.log(f"world/uuv{i}/path",
                             rr.LineStrips3D([np.asarray(trail)], colors=[colour(i)],
                                             radii=[0.08]), static=True)
        self.rec.disconnect()
