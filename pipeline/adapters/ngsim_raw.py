"""NGSIM raw trajectories (feet) -> SI trajectories and car-following events (``ngsim-raw``).

The adapter composes three units, each with its own tests:

1. ``ngsim_parse``: parse either raw layout, drop repeated keys, feet -> SI, sorted by
   (location, vehicle, frame).
2. ``smoothing``: Savitzky-Golay position, speed and acceleration per consecutive-frame
   segment. The file's own v_Vel and v_Acc are kept as ``speed_mps`` / ``accel_mps2``.
3. ``ngsim_events``: leader at the same frame, event cutting, samples and events frames.

This module adds the trajectories frame and the ingest summary.
Times: ``t_s = Frame_ID * 0.1`` (Global_Time is not epoch ms in every export).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from socialav.controllers.params import DT_S

from ..progress import Progress, no_progress
from .base import AdapterOutput, quality_figures, share_above
from .ngsim_events import CarFollowing, extract
from .ngsim_parse import RawTrajectories, parse, sniff, to_si
from .smoothing import SMOOTHING, segment_bounds, smooth

__all__ = ["KIND", "load", "sniff"]

KIND = "ngsim-raw"


def load(
    path: Path, *, min_event_s: float = 30.0, progress: Progress = no_progress
) -> AdapterOutput:
    """Parse, convert, smooth and extract events from one raw NGSIM file."""
    progress("reading", 0.0)
    frame, layout = parse(path)
    progress("converting", 0.3)
    raw = to_si(frame, layout, path)
    del frame
    progress("smoothing", 0.45)
    new_segment = raw.starts_segment()
    smoothed = smooth(raw.position_m, segment_bounds(new_segment))
    progress("extracting events", 0.7)
    found = extract(raw, new_segment, smoothed, min_event_s)
    progress("trajectories", 0.85)
    trajectories = _trajectories(raw, found.leaders.has_leader, smoothed)
    summary = _summary(raw, found, smoothed[2], min_event_s)
    progress("done", 1.0)
    return AdapterOutput(
        kind=KIND,
        recognized=layout,
        n_rows=raw.n_rows_read,
        events=found.events,
        samples=found.samples,
        trajectories=trajectories,
        summary=summary,
    )


def _trajectories(
    raw: RawTrajectories,
    has_leader: np.ndarray,
    smoothed: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> pd.DataFrame:
    """One row per kept (vehicle, frame): the file's values in SI and the smoothed states."""
    pos_s, vel_s, acc_s = smoothed
    names = raw.location_names
    # Without a Location column the one name is NaN (pd.factorize), not None, so this test
    # passes and the column holds the string "nan"; kept as it is until that is decided.
    location_column = (
        pd.Categorical.from_codes(raw.location_code, categories=pd.Index([str(x) for x in names]))
        if names[0] is not None
        else None
    )
    trajectories = pd.DataFrame(
        {
            "vehicle_id": raw.vehicle_id,
            "frame": raw.frame,
            "t_s": raw.frame * DT_S,
            "lane": raw.lane.astype(np.int32),
            "position_m": raw.position_m,
            "speed_mps": raw.speed_mps,
            "accel_mps2": raw.accel_mps2,
            "length_m": raw.length_m,
            "vehicle_class": raw.vehicle_class.astype(np.int32),
            "leader_id": pd.array(np.where(has_leader, raw.preceding, 0), dtype="Int64"),
            "position_smooth_m": pos_s,
            "speed_smooth_mps": vel_s,
            "accel_smooth_mps2": acc_s,
            "lateral_m": raw.lateral_m,
            "location": location_column,
        }
    )
    trajectories.loc[~has_leader, "leader_id"] = pd.NA
    return trajectories


def _summary(
    raw: RawTrajectories, found: CarFollowing, accel_smooth_mps2: np.ndarray, min_event_s: float
) -> dict[str, Any]:
    """What the ingest reports for one raw file."""
    accel_raw, rows = raw.accel_mps2, found.rows
    return {
        "recognized": raw.layout,
        "rows_read": raw.n_rows_read,
        "rows_kept": raw.n,
        "rows_dropped": {"duplicate_key": raw.n_duplicates},
        "duplicate_keys": raw.n_duplicates,
        "vehicles": raw.n_vehicles if raw.n else 0,
        "rows_not_in_events": found.rows_not_in_events,
        "events_found": len(found.events),
        "event_samples": len(found.samples),
        "min_event_s": min_event_s,
        "smoothing": SMOOTHING,
        "quality": {
            **quality_figures(accel_raw, accel_smooth_mps2, found.samples),
            "share_abs_accel_gt_4_raw_in_events": share_above(accel_raw[rows]),
            "share_abs_accel_gt_4_smoothed_in_events": share_above(accel_smooth_mps2[rows]),
        },
    }
