"""The series writer's rows, without a run: what it keeps per step (the fast tier;
tests/test_series.py checks the files of whole runs)."""

from __future__ import annotations

import gc

import numpy as np

from supervisor.results.series import SeriesWriter
from uuvsim.codec import Delivery
from uuvsim.model import ETA_NAMES, NU_NAMES, TAU_NAMES
from uuvsim.scenario import load


def _add_steps(writer: SeriesWriter, ids: list[int], first: int, n: int) -> None:
    for k in range(first, first + n):
        truth = {i: (np.full(len(ETA_NAMES), k + 0.5), np.full(len(NU_NAMES), 0.1),
                     np.full(len(TAU_NAMES), 1.0), np.full(len(TAU_NAMES), 0.2), np.zeros(3))
                 for i in ids}
        writer.add_plant(k, np.zeros(len(ETA_NAMES)), truth, {i: 0.01 for i in ids})
        for i in ids:
            writer.add_control(k, i, k % 5 == 0, 3, False, np.zeros(len(NU_NAMES)),
                               np.zeros(len(TAU_NAMES)), [1.0, float("nan"), 2.0],
                               outer_iterations=11 if k % 5 == 0 else 0)
        writer.add_deliveries(k, [Delivery(0, i, 2) for i in ids])
        writer.add_deliveries(k, [Delivery(ids[0], ids[-1], 3)])     # a second batch


def test_the_rows_a_long_run_keeps_are_not_scanned_by_the_garbage_collector():
    """Every full collection walks every object the collector tracks; a run's rows are kept to
    its end, so rows held as lists (tracked) made an in-process sim2 run's last full
    collections take over 100 ms each, inside a vehicle's trigger. Rows of numbers in tuples
    are untracked at the collector's first pass: the tracked objects do not grow with the
    steps."""
    scenario = load("smoke")
    ids = list(scenario.follower_ids)
    writer = SeriesWriter(scenario)
    _add_steps(writer, ids, 0, 100)
    gc.collect()
    before = len(gc.get_objects())
    _add_steps(writer, ids, 100, 500)
    gc.collect()
    assert len(gc.get_objects()) - before < 100           # with lists: 15 a step, 7500
    table = writer.table()
    assert table.num_rows == 600 * (len(ids) + 1)
    rows = table.filter(table["step"].to_numpy() == 7).to_pylist()
    last = rows[-1]
    assert last["follower"] == ids[-1] and last["x"] == 7.5 and last["cost_chosen"] is None
    assert last["outer_iterations"] == 0 and rows[0]["outer_iterations"] is None   # the leader
    trigger = table.filter(table["step"].to_numpy() == 10).to_pylist()[-1]
    assert trigger["triggered"] and trigger["outer_iterations"] == 11
    assert last["received_from"] == [0, ids[0]] and last["delay_steps"] == [2, 3]
