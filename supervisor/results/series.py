"""Per-step data of a run: ``DIR/series.parquet``, for a researcher's own analysis.

One row per follower and step (and one per step for the virtual leader, ``follower`` = 0, with
its reference pose only), in step order and then follower order:

- ``step``, ``t_s``, ``follower``;
- the true ``eta`` (``x`` .. ``psi``, NED m and rad), ``nu`` (``u`` .. ``r``, body m/s and rad/s)
  at the start of the step, the thrust ``tau_u`` .. ``tau_r`` applied over it (N, N m), the
  formation ``error_m`` (eq. 3, position part), the ocean current at the vehicle
  (``current_n``, ``current_e``, ``current_d``, m/s), and ``disturbance_*``: the total disturbance
  as the nominal model sees it (what the FESO should estimate, N and N m);
- from the controller, when its command was applied (null otherwise): ``triggered``,
  ``interval`` (H*, steps), ``fallback``, ``nu_ref`` (``u_ref`` .. ``r_ref``) and the FESO
  estimate ``feso_*``; at a trigger, the costs rule (20) compared: ``cost_v1`` (V^1),
  ``cost_chosen`` (V^{H*}) and ``cost_hmax`` (V^{H_max}; null when the search did not solve it),
  and ``outer_iterations`` (the outer solver's iterations over the variants solved; 0 at other
  steps), and ``lost_link`` (it held no fresh prediction of anyone: controller.lost_link in
  force);
- ``packets_received`` (delivered into its inbox for this step), ``received_from`` and
  ``delay_steps`` (lists, in sender order: who sent each of them and its age in steps on
  arrival), ``silent`` (no command of it applied) and ``late`` (alive but past the deadline).

Both runners fill it from what they see (the processes: the plant, telemetry and channel
messages), and the files are equal. Solve times are left out: they are the machine's, not the
run's (they are in ``summary.json``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from uuvsim.model import ETA_NAMES, NU_NAMES, TAU_NAMES
from uuvsim.scenario import LEADER_ID, Scenario

_FLOATS = ([*ETA_NAMES, *NU_NAMES, *TAU_NAMES, "error_m", "current_n", "current_e",
            "current_d"] + [f"disturbance_{n}" for n in TAU_NAMES])
_CONTROL = ([f"{n}_ref" for n in NU_NAMES] + [f"feso_{n}" for n in TAU_NAMES]
            + ["cost_v1", "cost_chosen", "cost_hmax"])


class SeriesWriter:
    """Collects a run's steps; :meth:`write` makes the Parquet file."""

    def __init__(self, scenario: Scenario):
        self.dt = scenario.dt_s
        # Rows are tuples of numbers (and float arrays), not lists: the garbage collector stops
        # tracking such a tuple at its first pass, so a long run's rows (about 40 objects a step
        # in sim2) do not make every full collection scan them all (with lists, an in-process
        # sim2 run's last full collections took over 100 ms each, inside a vehicle's trigger).
        self._plant: list[tuple[int, int, tuple[float, ...], bool, bool]] = []
        self._leader: list[tuple[int, np.ndarray]] = []
        self._control: dict[tuple[int, int],
                            tuple[bool, int, bool, tuple[float | None, ...], bool]] = {}
        #: (step, receiver) -> ((sender, delay in steps), ...) delivered into that inbox.
        self._received: dict[tuple[int, int], tuple[tuple[int, int], ...]] = {}

    def add_plant(self, k: int, eta0: np.ndarray, truth: dict, errors: dict[int, float],
                  silent=(), late=()) -> None:
        """Step k: ``truth[i] = (eta, nu, tau, tau_d, current)``; the leader's reference eta0."""
        self._leader.append((k, np.asarray(eta0, dtype=float)))
        for i in sorted(truth):
            eta, nu, tau, tau_d, current = truth[i]
            values = (*map(float, eta), *map(float, nu), *map(float, tau), float(errors[i]),
                      *map(float, current), *map(float, tau_d))
            self._plant.append((k, i, values, i in silent, i in late))

    def add_control(self, k: int, i: int, triggered: bool, interval: int, fallback: bool,
                    nu_ref, disturbance, costs, lost_link: bool = False,
                    outer_iterations: int = 0) -> None:
        """What follower i's controller did at step k (only for a command that was applied);
        ``costs``: [V^1, V^{H*}, V^{H_max}], NaN where not solved; ``lost_link``: it flew on
        its lost-link behaviour; ``outer_iterations``: the outer solver's, at a trigger."""
        self._control[(k, i)] = (bool(triggered), int(interval), bool(fallback),
                                 (*map(float, nu_ref), *map(float, disturbance),
                                  *(None if math.isnan(c) else float(c) for c in costs)),
                                 bool(lost_link), int(outer_iterations))

    def add_deliveries(self, k: int, deliveries) -> None:
        """The packets (codec.Delivery: sender, receiver, delay) delivered into the inboxes of
        step k."""
        for d in deliveries:
            key = (k, int(d.receiver))
            self._received[key] = (*self._received.get(key, ()), (int(d.sender), int(d.delay)))

    def table(self) -> pa.Table:
        rows = sorted([(k, LEADER_ID, eta0) for k, eta0 in self._leader]
                      + [(k, i, values) for k, i, values, *_ in self._plant],
                      key=lambda r: (r[0], r[1]))
        flags = {(k, i): (s, late) for k, i, _, s, late in self._plant}
        steps = np.array([r[0] for r in rows], dtype=np.int64)
        ids = np.array([r[1] for r in rows], dtype=np.int64)
        columns: dict[str, pa.Array] = {
            "step": pa.array(steps), "t_s": pa.array(steps * self.dt),
            "follower": pa.array(ids)}
        for n, name in enumerate(_FLOATS):
            if name in ETA_NAMES:
                values = [r[2][n] for r in rows]     # the leader has its pose
            else:
                values = [None if i == LEADER_ID else r[2][n] for r, i in zip(rows, ids,
                                                                               strict=True)]
            columns[name] = pa.array(values, type=pa.float64())
        control = [self._control.get((int(k), int(i))) for k, i in zip(steps, ids, strict=True)]
        columns["triggered"] = pa.array([c and c[0] for c in control], type=pa.bool_())
        columns["interval"] = pa.array([c and c[1] for c in control], type=pa.int64())
        columns["fallback"] = pa.array([c and c[2] for c in control], type=pa.bool_())
        for n, name in enumerate(_CONTROL):
            columns[name] = pa.array([c and c[3][n] for c in control], type=pa.float64())
        columns["outer_iterations"] = pa.array([c and c[5] for c in control],
                                               type=pa.int64())
        columns["lost_link"] = pa.array([c and c[4] for c in control], type=pa.bool_())
        follower = ids != LEADER_ID
        received = [sorted(self._received.get((int(k), int(i)), ())) if f else None
                    for k, i, f in zip(steps, ids, follower, strict=True)]
        columns["packets_received"] = pa.array([r if r is None else len(r) for r in received],
                                               type=pa.int64())
        for n, name in enumerate(("received_from", "delay_steps")):
            columns[name] = pa.array([r if r is None else [d[n] for d in r] for r in received],
                                     type=pa.list_(pa.int64()))
        for n, name in enumerate(("silent", "late")):
            columns[name] = pa.array(
                [flags[(int(k), int(i))][n] if f else None
                 for k, i, f in zip(steps, ids, follower, strict=True)], type=pa.bool_())
        return pa.table(columns)

    def write(self, path: Path) -> Path:
        """Writes the table to ``path`` (via a temporary file: a reader never sees half)."""
        path = Path(path)
        tmp = path.with_suffix(".parquet.tmp")
        pq.write_table(self.table(), tmp)
        tmp.replace(path)
        return path
