"""Savitzky-Golay smoothing of recorded positions, per segment of consecutive samples.

Source-agnostic: it sees SI positions at the sample time ``DT_S`` and the segment bounds, never
a file. On each segment, speed and acceleration are the first and second derivatives of a
Savitzky-Golay fit to the positions (cubic, window ``SG_WINDOW`` = 2.1 s for position and
speed, ``SG_WINDOW_ACCEL`` = 4.1 s for acceleration; the window shrunk on shorter segments, a
straight-line fit below 5 samples; edges fitted as SciPy's ``mode="interp"``). Differentiated
raw video positions are noisy (Thiemann, Treiber & Kesting 2008); this is one common remedy.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from socialav.controllers.params import DT_S

SG_WINDOW = 21
SG_WINDOW_ACCEL = 41
SG_ORDER = 3
SMOOTHING = (
    f"Savitzky-Golay on positions per consecutive-frame segment: order {SG_ORDER}, window "
    f"{SG_WINDOW} samples ({SG_WINDOW * DT_S:.1f} s) for position and speed, "
    f"{SG_WINDOW_ACCEL} samples ({SG_WINDOW_ACCEL * DT_S:.1f} s) for acceleration"
)


def segment_bounds(new_segment: np.ndarray) -> np.ndarray:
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
    """Smoothed position [m], speed [m/s] and acceleration [m/s^2] per segment
    ``bounds[i]:bounds[i+1]``."""
    lo, hi = bounds[:-1], bounds[1:]
    return (
        _sg(position_m, lo, hi, SG_WINDOW, 0),
        _sg(position_m, lo, hi, SG_WINDOW, 1),
        _sg(position_m, lo, hi, SG_WINDOW_ACCEL, 2),
    )
