"""The Savitzky-Golay smoothing unit.

Hand-checked: a cubic fit reproduces a cubic track exactly, so position, speed and acceleration
of x(t) = a + b t + c t^2 + d t^3 come back as x, b + 2ct + 3dt^2 and 2c + 6dt, at interior and
edge samples alike (tolerance 1e-9 in SI units: float rounding only). Reference: SciPy's
``savgol_filter(..., mode="interp")``, which the edges follow, to 1e-9.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import savgol_filter
from socialav.controllers.params import DT_S
from socialav.pipeline.adapters.smoothing import (
    SG_ORDER,
    SG_WINDOW,
    SG_WINDOW_ACCEL,
    segment_bounds,
    smooth,
)

CUBIC = (12.0, 15.0, 0.4, -0.05)  # a [m], b [m/s], c [m/s^2], d [m/s^3]


def cubic(n: int, a: float = CUBIC[0], b: float = CUBIC[1], c: float = CUBIC[2],
          d: float = CUBIC[3]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(n) * DT_S
    return a + b * t + c * t**2 + d * t**3, b + 2 * c * t + 3 * d * t**2, 2 * c + 6 * d * t


def test_segment_bounds_from_segment_starts() -> None:
    starts = np.array([True, False, False, True, False, True])
    assert segment_bounds(starts).tolist() == [0, 3, 5, 6]


@pytest.mark.parametrize("n", [120, 41, 30, 15, 5])
def test_an_exact_cubic_track_returns_its_exact_derivatives(n: int) -> None:
    """Full windows (n >= 41), shrunk windows (n < 21 or < 41), down to the 5-sample cubic."""
    x, v, a = cubic(n)
    pos, speed, accel = smooth(x, np.array([0, n]))
    np.testing.assert_allclose(pos, x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(speed, v, rtol=0, atol=1e-9)
    np.testing.assert_allclose(accel, a, rtol=0, atol=1e-9)


def test_segments_are_smoothed_independently() -> None:
    """Two different cubics back to back, one of them shorter than a window: both exact."""
    x1, v1, a1 = cubic(80)
    x2, v2, a2 = cubic(17, a=400.0, b=8.0, c=-0.3, d=0.02)
    pos, speed, accel = smooth(np.r_[x1, x2], np.array([0, 80, 97]))
    np.testing.assert_allclose(pos, np.r_[x1, x2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(speed, np.r_[v1, v2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(accel, np.r_[a1, a2], rtol=0, atol=1e-9)


def test_a_full_segment_matches_scipy_savgol_interp() -> None:
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.normal(1.5, 0.2, 150))
    pos, speed, accel = smooth(x, np.array([0, len(x)]))
    ref = {
        "pos": savgol_filter(x, SG_WINDOW, SG_ORDER, mode="interp"),
        "speed": savgol_filter(x, SG_WINDOW, SG_ORDER, deriv=1, delta=DT_S, mode="interp"),
        "accel": savgol_filter(x, SG_WINDOW_ACCEL, SG_ORDER, deriv=2, delta=DT_S,
                               mode="interp"),
    }
    np.testing.assert_allclose(pos, ref["pos"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(speed, ref["speed"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(accel, ref["accel"], rtol=0, atol=1e-9)


def test_a_short_segment_uses_the_straight_line_rule() -> None:
    """Below 5 samples: the least-squares line for position, its slope for speed, zero
    acceleration. x = 0, 1, 4, 9 m: the line is -1 + 3k m, so speed = 3 m / 0.1 s = 30 m/s."""
    x = np.array([0.0, 1.0, 4.0, 9.0])
    pos, speed, accel = smooth(x, np.array([0, 4]))
    np.testing.assert_allclose(pos, [-1.0, 2.0, 5.0, 8.0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(speed, [30.0] * 4, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(accel, [0.0] * 4)


def test_a_single_sample_keeps_its_position_and_has_no_derivatives() -> None:
    x1, v1, _ = cubic(50)
    pos, speed, accel = smooth(np.r_[x1, 7.0], np.array([0, 50, 51]))
    assert pos[-1] == 7.0
    assert np.isnan(speed[-1]) and np.isnan(accel[-1])
    np.testing.assert_allclose(speed[:50], v1, rtol=0, atol=1e-9)
