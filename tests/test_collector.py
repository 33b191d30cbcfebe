"""The supervisor's collector (supervisor.run.collector), fed decoded messages directly: what
it keeps when its streams reach it out of step order."""

import numpy as np

from supervisor.results.series import SeriesWriter
from supervisor.results.summary import SummaryBuilder
from supervisor.run.collector import STREAM_SKEW_STEPS, Collector
from uuvsim import codec


def _telemetry(step: int, i: int, triggered: bool) -> codec.Message:
    body = codec.Telemetry(triggered, 1, False, 0, 4 if triggered else 0, 0, False,
                           *[np.zeros(5)] * 3, np.zeros(2), np.full(3, np.nan))
    return codec.decode(codec.encode("vehicle", i, step, body))


def _plant(ids: tuple[int, ...], step: int) -> codec.Message:
    n = len(ids)
    body = codec.PlantTruth(ids, *[np.zeros((n, 5))] * 4, np.zeros((n, 3)), (), (), ())
    return codec.decode(codec.encode("ocean", 0, step, body))


def test_telemetry_heard_long_before_its_plant_is_kept_and_counted(smoke):
    # Each subscription's callbacks run on a thread of their own: under load the supervisor
    # heard every follower's telemetry of a step 15 or more steps before the plant message of
    # the step before, and dropped it as early (the summary lost broadcasts).
    ids = smoke.follower_ids
    c = Collector(smoke, SummaryBuilder(smoke, "processes"), None, SeriesWriter(smoke))
    steps = 40
    for k in range(steps):
        for i in ids:
            assert c.on_telemetry(_telemetry(k, i, triggered=k % 5 == 0), i) is None
    for k in range(steps):
        c.on_plant(_plant(ids, k), 0)
    c.drain()
    assert c.builder.broadcasts == {i: steps // 5 for i in ids}
    assert c.builder.outer_iterations == {i: 4 * steps // 5 for i in ids}
    # Still bounded: telemetry stamped beyond the newest plant by more than the skew is early.
    far = steps - 1 + STREAM_SKEW_STEPS + 1
    assert c.on_telemetry(_telemetry(far, ids[0], triggered=True), ids[0]) == "early"
    assert c.on_telemetry(_telemetry(far - 1, ids[0], triggered=True), ids[0]) is None
