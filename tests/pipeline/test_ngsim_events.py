"""The NGSIM event-extraction unit on small hand-built tables (SI, 0.1 s frames).

Hand-checked: leader 1 drives x = 100 + 10 t m at 10 + 0.1 frame m/s, follower 2 drives
x = 60 + 11 t m; with a 4 m leader the net gap is 100 + 10 t - 4 - (60 + 11 t) = 36 - t m.
40 frames last (40 - 1) * 0.1 = 3.9 s.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd
import pytest
from socialav.pipeline.adapters.ngsim_events import CarFollowing, extract, join_leaders
from socialav.pipeline.adapters.ngsim_parse import RawTrajectories

FRAMES = range(40)
Row = tuple[int, int, int, int, int, float, float, float]  # vid frame lane class lead x len v
PerFrame = int | Callable[[int], int]


def vehicle(vid: int, frames: range | list[int], *, lane: PerFrame = 1, cls: int = 2,
            preceding: PerFrame = 0, x0_m: float = 100.0, speed_mps: float = 10.0,
            length_m: float = 4.0) -> list[Row]:
    def at(value: PerFrame, f: int) -> int:
        return value(f) if callable(value) else value

    return [(vid, f, at(lane, f), cls, at(preceding, f), x0_m + speed_mps * f * 0.1, length_m,
             10.0 + 0.1 * f if vid == 1 else speed_mps) for f in frames]


def leader(vid: int = 1, *, lane: PerFrame = 1) -> list[Row]:
    return vehicle(vid, FRAMES, lane=lane)


def follower(*, frames: range | list[int] = FRAMES, lane: PerFrame = 1, cls: int = 2,
             preceding: PerFrame = 1) -> list[Row]:
    return vehicle(2, frames, lane=lane, cls=cls, preceding=preceding, x0_m=60.0,
                   speed_mps=11.0)


def table(*vehicles: list[Row]) -> RawTrajectories:
    rows = sorted(r for v in vehicles for r in v)
    vid, frame, lane, cls, lead, x, length, speed = (np.array(c) for c in zip(*rows, strict=True))
    n = len(rows)
    return RawTrajectories(
        layout="test", period="test", location_code=np.zeros(n, dtype=np.intp),
        location_names=("here",), vehicle_id=vid.astype(np.int64), frame=frame.astype(np.int64),
        lane=lane.astype(np.int64), vehicle_class=cls.astype(np.int64),
        preceding=lead.astype(np.int64), position_m=x.astype(float), lateral_m=np.zeros(n),
        length_m=length.astype(float), speed_mps=speed.astype(float), accel_mps2=np.zeros(n),
        n_rows_read=n, n_duplicates=0,
    )


def events_of(raw: RawTrajectories, min_event_s: float = 1.0) -> CarFollowing:
    """Extraction with the recorded positions and speeds standing in for the smoothed ones."""
    smoothed = (raw.position_m, raw.speed_mps, raw.accel_mps2)
    return extract(raw, raw.starts_segment(), smoothed, min_event_s)


def test_one_follower_behind_one_leader_is_one_event_with_the_net_gap() -> None:
    found = events_of(table(leader(), follower()))
    assert len(found.events) == 1
    samples = found.samples
    t = np.arange(40) * 0.1
    np.testing.assert_allclose(samples["gap_m"], 36.0 - t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(samples["t_s"], t, rtol=0, atol=1e-12)
    assert samples["k"].tolist() == list(range(40))
    np.testing.assert_allclose(samples["speed_mps"], 11.0)
    np.testing.assert_allclose(samples["lead_speed_mps"], 10.0 + 0.1 * np.arange(40))
    np.testing.assert_allclose(samples["speed_limit_mps"], 13.9, rtol=0, atol=1e-12)
    event = found.events.iloc[0]
    assert (event["follower_id"], event["leader_id"], event["lane"]) == (2, 1, 1)
    assert (event["location"], event["period"], event["n_samples"]) == ("here", "test", 40)
    assert event["duration_s"] == pytest.approx(3.9)
    assert found.rows_not_in_events["no_leader"] == 40  # the leader's own rows


def test_join_leaders_finds_the_leader_row_at_the_same_frame() -> None:
    raw = table(leader(), follower(frames=range(5, 40)))
    leaders = join_leaders(raw)
    follower_rows = np.flatnonzero(raw.vehicle_id == 2)
    lead = leaders.row[follower_rows]
    assert leaders.found[follower_rows].all()
    assert (raw.vehicle_id[lead] == 1).all()
    assert (raw.frame[lead] == raw.frame[follower_rows]).all()
    assert not leaders.has_leader[raw.vehicle_id == 1].any()


def test_a_leader_change_cuts_the_event() -> None:
    raw = table(leader(1), leader(3), follower(preceding=lambda f: 1 if f < 20 else 3))
    events = events_of(raw).events
    assert events["leader_id"].tolist() == [1, 3]
    assert events["n_samples"].tolist() == [20, 20]


def test_a_lane_change_cuts_the_event() -> None:
    def lane(f: int) -> int:
        return 1 if f < 20 else 2

    events = events_of(table(leader(lane=lane), follower(lane=lane))).events
    assert events["lane"].tolist() == [1, 2]
    assert events["n_samples"].tolist() == [20, 20]


def test_a_frame_gap_cuts_the_event() -> None:
    frames = [f for f in FRAMES if f != 20]
    events = events_of(table(leader(), follower(frames=frames))).events
    assert events["n_samples"].tolist() == [20, 19]
    assert events["t_start_s"].tolist() == pytest.approx([0.0, 2.1])


def test_a_truck_follower_is_excluded_and_an_unknown_class_kept() -> None:
    truck = events_of(table(leader(), follower(cls=3)))
    assert len(truck.events) == 0 and len(truck.samples) == 0
    assert truck.rows_not_in_events["not_passenger_car"] == 40
    assert len(events_of(table(leader(), follower(cls=0))).events) == 1


def test_an_event_shorter_than_min_event_s_is_dropped() -> None:
    short = events_of(table(leader(), follower()), min_event_s=4.0)
    assert len(short.events) == 0
    assert short.rows_not_in_events["run_shorter_than_min_event"] == 40
    assert len(events_of(table(leader(), follower()), min_event_s=3.9).events) == 1


def test_rows_not_in_events_name_the_first_rule_each_row_fails() -> None:
    missing = events_of(table(leader(), follower(preceding=9)))
    assert missing.rows_not_in_events["leader_not_recorded"] == 40
    other_lane = events_of(table(leader(lane=2), follower(lane=1)))
    assert other_lane.rows_not_in_events["leader_in_other_lane"] == 40


def test_a_table_without_any_follower_has_no_events_and_no_error() -> None:
    found = events_of(table(leader(1), leader(3)))
    assert len(found.events) == 0 and len(found.samples) == 0
    assert isinstance(found.samples, pd.DataFrame)
    assert found.rows_not_in_events["no_leader"] == 80
