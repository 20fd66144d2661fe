"""NGSIM raw trajectories (feet) -> SI trajectories and car-following events.

Two layouts: the original per-period 18-column whitespace ``.txt`` (no header) and the
25-column data.transportation.gov CSV export (header, with ``Location``); plain, gzip or zip.

Steps, all vectorized over rows (one short loop over vehicle segments for the filter):

1. Parse (pandas; DuckDB's sniffer fails on the runs-of-spaces layout), check every needed
   value is numeric, and drop repeated (location, Vehicle_ID, Frame_ID) keys, keeping the first
   row in file order (the count is reported).
2. Feet to metres (1 ft = 0.3048 m). Local_Y is the front centre along the road and is assumed
   to increase in the direction of travel (true for I-80 and US-101).
3. Smoothing: a vehicle's trajectory is cut into segments of consecutive frames; on each,
   speed and acceleration are the first and second derivatives of a Savitzky-Golay fit to the
   positions (cubic, window ``SG_WINDOW`` = 2.1 s for position and speed, ``SG_WINDOW_ACCEL``
   = 4.1 s for acceleration; the window shrunk on shorter segments, a straight-line fit below
   5 samples; edges fitted as SciPy's ``mode="interp"``). The file's own v_Vel and
   v_Acc (differentiated raw positions, noisy per Thiemann, Treiber & Kesting 2008) are kept as
   ``speed_mps`` / ``accel_mps2``.
4. Events: runs of consecutive frames of one follower behind one leader (``Preceding``), both in
   the same lane, the follower a passenger car (v_Class == 2; rows with an unknown class, 0 or
   missing, are kept), lasting at least ``min_event_s`` (duration = (samples - 1) * 0.1 s).
   Net gap = leader's smoothed front position - leader length - follower's smoothed front
   position. The speed limit of an event is the maximum of its leader's smoothed speed.

Times: ``t_s = Frame_ID * 0.1`` (Global_Time is not epoch ms in every export).
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from socialav.controllers.params import DT_S, FEET_TO_M

from ..errors import InputError
from .base import (
    AdapterOutput,
    Progress,
    event_table,
    first_line,
    no_progress,
    quality_figures,
    read_bytes,
    read_csv_bytes,
    require_columns,
    require_numeric,
    share_above,
)

KIND = "ngsim-raw"

COLUMNS_18 = (
    "Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y", "Global_X",
    "Global_Y", "v_Length", "v_Width", "v_Class", "v_Vel", "v_Acc", "Lane_ID", "Preceding",
    "Following", "Space_Headway", "Time_Headway",
)
REQUIRED = (
    "Vehicle_ID", "Frame_ID", "Local_X", "Local_Y", "v_Length", "v_Class", "v_Vel", "v_Acc",
    "Lane_ID", "Preceding",
)
PASSENGER_CAR = 2
SG_WINDOW = 21
SG_WINDOW_ACCEL = 41
SG_ORDER = 3
SMOOTHING = (
    f"Savitzky-Golay on positions per consecutive-frame segment: order {SG_ORDER}, window "
    f"{SG_WINDOW} samples ({SG_WINDOW * DT_S:.1f} s) for position and speed, "
    f"{SG_WINDOW_ACCEL} samples ({SG_WINDOW_ACCEL * DT_S:.1f} s) for acceleration"
)


def sniff(line: str) -> str | None:
    """Which raw layout a first line belongs to, or None."""
    tokens = line.split(",")
    names = {t.strip().strip('"').lower() for t in tokens}
    if {"vehicle_id", "frame_id"} <= names:
        return "ngsim-raw (data.transportation.gov CSV with header)"
    fields = line.split()
    if len(fields) == len(COLUMNS_18) and "," not in line:
        try:
            [float(f) for f in fields]
        except ValueError:
            return None
        return "ngsim-raw (original 18-column whitespace .txt)"
    return None


def _canonical(name: str) -> str:
    lookup = {c.lower(): c for c in COLUMNS_18}
    return lookup.get(name.strip().lower(), name.strip())


def parse(path: Path) -> tuple[pd.DataFrame, str]:
    """The raw rows with canonical column names (still feet), and the layout recognized."""
    line = first_line(path)
    layout = sniff(line)
    data = read_bytes(path)
    if layout is not None and "CSV" in layout:
        frame = read_csv_bytes(data, path)
        frame.columns = [_canonical(str(c)) for c in frame.columns]
        header_lines = 1
    elif "," in line:
        # Looks like a CSV, but not the NGSIM export: name the missing columns.
        frame = read_csv_bytes(data, path, nrows=0)
        frame.columns = [_canonical(str(c)) for c in frame.columns]
        require_columns(frame, REQUIRED, path)
        raise InputError("not an NGSIM raw CSV", path)
    else:
        n_fields = len(line.split())
        if n_fields != len(COLUMNS_18):
            raise InputError(
                f"line 1: {n_fields} fields, the NGSIM raw .txt layout has {len(COLUMNS_18)}",
                path,
            )
        frame = read_csv_bytes(data, path, sep=r"\s+", header=None, names=list(COLUMNS_18))
        header_lines = 0
        layout = layout or "ngsim-raw (original 18-column whitespace .txt)"
    del data
    if frame.empty:
        raise InputError("no data rows", path)
    require_columns(frame, REQUIRED, path)
    require_numeric(frame, REQUIRED, path, header_lines=header_lines)
    return frame, layout


def _segments(new_segment: np.ndarray) -> np.ndarray:
    """Start indices of segments (plus the end) from a boolean 'row starts a segment'."""
    starts = np.flatnonzero(new_segment)
    return np.append(starts, len(new_segment))


@lru_cache(maxsize=64)
def _sg_operators(window: int, deriv: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Savitzky-Golay as linear maps: centre weights (window,), and the (half, window) maps
    that evaluate the fit at the first / last ``half`` samples of a segment (SciPy's
    ``mode="interp"``). Units: per sample^deriv."""
    t = np.arange(window, dtype=float)
    order = min(SG_ORDER, window - 1)
    pinv = np.linalg.pinv(np.vander(t, order + 1, increasing=True))
    powers = np.arange(order + 1)
    factor = np.array([math.perm(int(c), deriv) for c in powers], dtype=float)

    def at(points: np.ndarray) -> np.ndarray:
        exps = np.clip(powers - deriv, 0, None)
        return (factor * points[:, None] ** exps) @ pinv

    half = window // 2
    centre = at(np.array([float(half)]))[0]
    return centre, at(t[:half]), at(t[window - half:])


def _sg(x: np.ndarray, lo: np.ndarray, hi: np.ndarray, window: int, deriv: int) -> np.ndarray:
    """Savitzky-Golay fit (or its derivative) of every segment ``lo[i]:hi[i]`` of ``x``,
    vectorized: one correlation for all interiors, one matrix product per edge side."""
    out = np.empty_like(x)
    scale = DT_S**deriv
    n = hi - lo
    full = n >= window
    centre, left, right = _sg_operators(window, deriv)
    if len(x) >= window:  # else every segment is short and handled below
        out[:] = np.correlate(x, centre, mode="same") / scale
    half = window // 2
    idx = np.arange(window)
    if full.any():
        win_left = x[lo[full, None] + idx]
        win_right = x[hi[full, None] - window + idx]
        out[lo[full, None] + np.arange(half)] = win_left @ left.T / scale
        out[hi[full, None] - half + np.arange(half)] = win_right @ right.T / scale
    for a, b in zip(lo[~full], hi[~full], strict=True):
        m = b - a
        w = m if m % 2 else m - 1
        if w < SG_ORDER + 2:
            # Too short to fit a cubic: a straight line through the samples (or nothing).
            if m >= 2 and deriv < 2:
                out[a:b] = np.polyval(np.polyder(np.polyfit(np.arange(m), x[a:b], 1), deriv),
                                      np.arange(m)) / scale
            else:
                out[a:b] = x[a:b] if deriv == 0 else (0.0 if m >= 2 else np.nan)
            continue
        out[a:b] = _sg(x[a:b], np.array([0]), np.array([m]), w, deriv)
    return out


def smooth(
    position_m: np.ndarray, bounds: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smoothed position, speed and acceleration per segment ``bounds[i]:bounds[i+1]``."""
    lo, hi = bounds[:-1], bounds[1:]
    return (
        _sg(position_m, lo, hi, SG_WINDOW, 0),
        _sg(position_m, lo, hi, SG_WINDOW, 1),
        _sg(position_m, lo, hi, SG_WINDOW_ACCEL, 2),
    )


def load(
    path: Path, *, min_event_s: float = 30.0, progress: Progress = no_progress
) -> AdapterOutput:
    """Parse, convert, smooth and extract events from one raw NGSIM file."""
    progress("reading", 0.0)
    frame, layout = parse(path)
    n_rows = len(frame)
    progress("converting", 0.3)

    if "Location" in frame.columns:
        location = frame["Location"].astype(str).to_numpy()
        period = None
    else:
        location = np.full(n_rows, None, dtype=object)
        period = path.name.split(".")[0]
    loc_codes, loc_names = pd.factorize(pd.Series(location, dtype=object), use_na_sentinel=False)

    vid = frame["Vehicle_ID"].to_numpy(dtype=np.int64)
    frm = frame["Frame_ID"].to_numpy(dtype=np.int64)
    if (vid < 0).any() or (frm < 0).any():
        i = int(np.flatnonzero((vid < 0) | (frm < 0))[0])
        raise InputError(f"line {i + 1}: negative Vehicle_ID or Frame_ID", path)

    # Sort by (location, vehicle, frame); a stable sort keeps file order inside a repeated key.
    order = np.lexsort((frm, vid, loc_codes))
    g, vid, frm = loc_codes[order], vid[order], frm[order]
    same_key = np.zeros(n_rows, dtype=bool)
    same_key[1:] = (g[1:] == g[:-1]) & (vid[1:] == vid[:-1]) & (frm[1:] == frm[:-1])
    n_duplicates = int(same_key.sum())
    keep = order[~same_key]
    g, vid, frm = g[~same_key], vid[~same_key], frm[~same_key]
    n = len(keep)

    values = {
        name: frame[name].to_numpy(dtype=float)[keep]
        for name in ("Local_Y", "Local_X", "v_Length", "v_Vel", "v_Acc", "v_Class", "Lane_ID",
                     "Preceding")
    }
    del frame
    position = values["Local_Y"] * FEET_TO_M
    lateral = values["Local_X"] * FEET_TO_M
    length = values["v_Length"] * FEET_TO_M
    speed_raw = values["v_Vel"] * FEET_TO_M
    accel_raw = values["v_Acc"] * FEET_TO_M
    vclass = values["v_Class"].astype(np.int64)
    lane = values["Lane_ID"].astype(np.int64)
    preceding = values["Preceding"].astype(np.int64)
    del values

    progress("smoothing", 0.45)
    new_seg = np.ones(n, dtype=bool)
    new_seg[1:] = (g[1:] != g[:-1]) | (vid[1:] != vid[:-1]) | (frm[1:] != frm[:-1] + 1)
    pos_s, vel_s, acc_s = smooth(position, _segments(new_seg))

    progress("extracting events", 0.7)
    # Leader row at the same frame: keys are sorted, so a binary search finds it.
    vmax = int(max(vid.max(), preceding.max())) + 1
    fmax = int(frm.max()) + 1
    key = (g * vmax + vid) * fmax + frm
    lkey = (g * vmax + preceding) * fmax + frm
    li = np.minimum(np.searchsorted(key, lkey), n - 1)
    has_leader = preceding > 0
    found = has_leader & (key[li] == lkey)
    same_lane = found & (lane[li] == lane)
    car = (vclass == PASSENGER_CAR) | (vclass <= 0)
    valid = same_lane & car

    start = valid.copy()
    start[1:] &= ~(
        valid[:-1] & ~new_seg[1:] & (preceding[1:] == preceding[:-1]) & (lane[1:] == lane[:-1])
    )
    run = np.cumsum(start) - 1
    run_len = np.bincount(run[valid], minlength=int(run.max()) + 1 if n else 0)
    long_enough = (run_len - 1) * DT_S >= min_event_s - 1e-9
    in_event = valid & long_enough[np.maximum(run, 0)]

    rows_not_in_events = {
        "no_leader": int((~has_leader).sum()),
        "leader_not_recorded": int((has_leader & ~found).sum()),
        "leader_in_other_lane": int((found & ~same_lane).sum()),
        "not_passenger_car": int((same_lane & ~car).sum()),
        "run_shorter_than_min_event": int((valid & ~in_event).sum()),
    }

    rows = np.flatnonzero(in_event)
    lead = li[rows]
    event_codes, event_of_row = np.unique(run[rows], return_inverse=True)
    first = np.searchsorted(event_of_row, np.arange(len(event_codes)))
    k = np.arange(len(rows)) - first[event_of_row]
    samples = pd.DataFrame(
        {
            "event": event_of_row.astype(np.int64),
            "k": k.astype(np.int64),
            "t_s": frm[rows] * DT_S,
            "gap_m": pos_s[lead] - length[lead] - pos_s[rows],
            "speed_mps": vel_s[rows],
            "accel_mps2": acc_s[rows],
            "lead_speed_mps": vel_s[lead],
        }
    )
    samples["speed_limit_mps"] = samples.groupby("event")["lead_speed_mps"].transform("max")
    head = rows[first]
    extra = pd.DataFrame(
        {
            "follower_id": vid[head],
            "leader_id": preceding[head],
            "lane": lane[head].astype(np.int32),
            "location": [loc_names[c] for c in g[head]],
            "period": period,
            "driver_id": None,
            "run_id": None,
            "split": None,
        }
    )
    events = event_table(samples, extra)

    progress("trajectories", 0.85)
    location_column = (
        pd.Categorical.from_codes(g, categories=pd.Index([str(x) for x in loc_names]))
        if loc_names[0] is not None
        else None
    )
    trajectories = pd.DataFrame(
        {
            "vehicle_id": vid,
            "frame": frm,
            "t_s": frm * DT_S,
            "lane": lane.astype(np.int32),
            "position_m": position,
            "speed_mps": speed_raw,
            "accel_mps2": accel_raw,
            "length_m": length,
            "vehicle_class": vclass.astype(np.int32),
            "leader_id": pd.array(np.where(has_leader, preceding, 0), dtype="Int64"),
            "position_smooth_m": pos_s,
            "speed_smooth_mps": vel_s,
            "accel_smooth_mps2": acc_s,
            "lateral_m": lateral,
            "location": location_column,
        }
    )
    trajectories.loc[~has_leader, "leader_id"] = pd.NA

    summary: dict[str, Any] = {
        "recognized": layout,
        "rows_read": n_rows,
        "rows_kept": n,
        "rows_dropped": {"duplicate_key": n_duplicates},
        "duplicate_keys": n_duplicates,
        "vehicles": int(np.count_nonzero(np.r_[True, (g[1:] != g[:-1]) | (vid[1:] != vid[:-1])]))
        if n
        else 0,
        "rows_not_in_events": rows_not_in_events,
        "events_found": len(events),
        "event_samples": len(samples),
        "min_event_s": min_event_s,
        "smoothing": SMOOTHING,
        "quality": {
            **quality_figures(accel_raw, acc_s, samples),
            "share_abs_accel_gt_4_raw_in_events": share_above(accel_raw[rows]),
            "share_abs_accel_gt_4_smoothed_in_events": share_above(acc_s[rows]),
        },
    }
    progress("done", 1.0)
    return AdapterOutput(
        kind=KIND,
        recognized=layout,
        n_rows=n_rows,
        events=events,
        samples=samples,
        trajectories=trajectories,
        summary=summary,
    )
