"""The acoustic link model through the real processes: the same run as in-process (the channel
takes every position from the ocean's states), and what the summary and the recording show."""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pyarrow.parquet as pq
import pytest
from rerun.chunk import RrdReader

from tests.test_current_runs import _column, _up
from tests.test_integration import SAME

#: Whole-fleet runs: the slow tier (docs/running.md "Tests").
pytestmark = pytest.mark.slow


@pytest.mark.parametrize("mac", ["reservation", "csma"])
def test_smoke_acoustic_with_each_new_mac_through_processes_equals_in_process(tmp_path, mac):
    """The medium accesses run event by event inside the channel: the channel process and the
    in-process runner take the same decisions."""
    setting = ("--set", f"channel.acoustic.mac={mac}")
    with ThreadPoolExecutor(2) as pool:
        runs = pool.submit(_up, tmp_path / "processes", "--scenario", "smoke-acoustic",
                           "--duration", "30", "--no-record", *setting)
        b = _up(tmp_path / "in-process", "--scenario", "smoke-acoustic", "--duration", "30",
                "--in-process", "--no-record", *setting)
        a = runs.result()
    assert {k: a[k] for k in SAME} == {k: b[k] for k in SAME}
    ch = a["channel"]
    assert ch["delivered"] > 0.5 * ch["sent"]
    assert 0 < ch["airtime_use"] <= ch["offered_load"]


def test_smoke_acoustic_through_processes_equals_in_process(tmp_path):
    with ThreadPoolExecutor(2) as pool:   # the two runs at once
        runs = pool.submit(_up, tmp_path / "processes", "--scenario", "smoke-acoustic",
                           "--duration", "30")
        b = _up(tmp_path / "in-process", "--scenario", "smoke-acoustic", "--duration", "30",
                "--in-process", "--no-record")
        a = runs.result()
    assert (a["mode"], b["mode"]) == ("processes", "in-process")
    assert {k: a[k] for k in SAME} == {k: b[k] for k in SAME}
    ch = a["channel"]
    # ALOHA on one medium: the followers trigger in step with each other and the leader
    assert ch["collided"] > 0 and ch["half_duplex"] > 0
    assert ch["delivered"] + ch["dropped"] <= ch["sent"]
    # 38 bytes and the plan's moves, packed (uuvsim.compact): the approach's moves are wide
    assert 38 < ch["mean_packet_bytes"] < 108
    assert 1 <= ch["mean_delay_steps"] <= ch["max_delay_steps"] <= 5
    # the series' deliveries are the channel's
    series = pq.read_table(tmp_path / "processes" / "series.parquet")
    received = series.column("received_from").to_pylist()
    assert sum(len(r) for r in received if r) == ch["delivered"]
    reader = RrdReader(str(tmp_path / "processes" / "run.rrd"))
    entities = {c.entity_path for c in reader.stream().to_chunks()}
    for name in ("outcome", "delay", "range", "snr"):
        assert f"/plots/links/{name}/0to1" in entities, name
    assert "/plots/drops/collided" in entities
    ranges = _column(reader, "/plots/links/range/0to1", "Scalars:scalars")
    assert ranges and all(0.0 < float(r) < 20.0 for r in ranges.values())   # 5 m slots
    outcomes = _column(reader, "/plots/links/outcome/0to1", "Scalars:scalars")
    assert {float(np.ravel(v)[0]) for v in outcomes.values()} >= {0.0}
    scenario = json.loads((tmp_path / "processes" / "scenario.json").read_text())
    assert scenario["channel"]["model"] == "acoustic"
    assert scenario["channel"]["acoustic"]["bit_rate"] == 4800.0


def test_the_compact_frame_leaves_the_formation_as_it_was(tmp_path):
    """The same smoke run with float64 and with compact packets (the uniform model, so only the
    packet differs): every follower in formation by 30 s keeps its max and RMS error within 2 mm
    (docs/results.md: on sim2 the two differ by 0.4 mm; here 0.9 mm). UUV3 is still
    approaching then, 1.9 m off, on its outer solver's budget iterates, which do not follow
    their inputs smoothly: within 5 % (measured 8.5 mm of 1.89 m max, 30 mm of 0.79 m RMS)."""
    runs = {packet: _up(tmp_path / packet, "--scenario", "smoke", "--in-process", "--no-record",
                        "--duration", "40", "--set", f"channel.packet={packet}")
            for packet in ("float64", "compact")}
    exact, compact = runs["float64"], runs["compact"]
    assert exact["trajectory_sha256"] != compact["trajectory_sha256"]   # it did change packets
    for i, f in exact["followers"].items():
        g = compact["followers"][i]
        settled = f["settle_time_s"] is not None and f["settle_time_s"] < 30.0
        for key in ("max_error_after_30s_m", "rms_error_after_30s_m"):
            bound = 2e-3 if settled else 0.05 * f[key]
            assert abs(f[key] - g[key]) <= bound, (i, key, f[key], g[key])
    assert compact["channel"]["max_rebuilt_error_m"] < 5e-3
    assert compact["channel"]["mean_packet_bytes"] < 110 < exact["channel"]["mean_packet_bytes"]


@pytest.mark.parametrize("mac", ["aloha", "reservation", "csma"])
def test_a_real_time_acoustic_run_goes_on_when_a_state_is_late(tmp_path, mac):
    """In real time the channel waits for the followers' states of a step until the ocean's
    next tick, not for one deadline (at speed 4, 50 ms: a state that came a little later ended
    the run: 5 of 7 runs at HEAD before), and takes a pose of an earlier step for one later
    still."""
    s = _up(tmp_path / mac, "--scenario", "smoke-acoustic", "--realtime", "--speed", "4",
            "--duration", "15", "--no-record", "--set", f"channel.acoustic.mac={mac}")
    assert s["steps"] == 75
    assert s["channel"]["sent"] > 0 and s["channel"]["transmissions"] > 0
