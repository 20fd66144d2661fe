"""Intelligent driver model (paper eq. 21, Table I)."""

from __future__ import annotations

import math

import numpy as np

from .params import IDMParams


def idm_acceleration(params: IDMParams, gap_m: float | np.ndarray, speed_mps: float | np.ndarray,
                     lead_speed_mps: float | np.ndarray) -> np.ndarray:
    """a = a_max [1 - (v/v_s)^delta - (s*/s)^2], s* = s0 + v T + v dv / (2 sqrt(a b))."""
    v = np.asarray(speed_mps, dtype=float)
    s = np.maximum(np.asarray(gap_m, dtype=float), 1e-3)
    dv = v - np.asarray(lead_speed_mps, dtype=float)
    p = params
    brake_scale = 2.0 * math.sqrt(p.max_accel_mps2 * p.comfort_decel_mps2)
    s_star = p.standstill_gap_m + np.maximum(0.0, v * p.time_headway_s + v * dv / brake_scale)
    return np.asarray(
        p.max_accel_mps2 * (1.0 - (v / p.desired_speed_mps) ** p.delta - (s_star / s) ** 2)
    )


def idm_equilibrium_gap(params: IDMParams, speed_mps: float) -> float:
    """The gap at which an IDM vehicle at constant speed v (leader at v) does not accelerate."""
    p = params
    ratio = 1.0 - (speed_mps / p.desired_speed_mps) ** p.delta
    if ratio <= 0:
        raise ValueError(
            f"no IDM equilibrium at {speed_mps} m/s with desired speed {p.desired_speed_mps} m/s"
        )
    return (p.standstill_gap_m + speed_mps * p.time_headway_s) / math.sqrt(ratio)


def idm_step(params: IDMParams, gap_m: np.ndarray, speed_mps: np.ndarray,
             lead_speed_mps: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step for IDM vehicles (no actuation lag): ballistic update, speeds never negative.

    Returns (gap, speed, accel) after the step; the leader's speed is held over the step.
    """
    acc = idm_acceleration(params, gap_m, speed_mps, lead_speed_mps)
    return idm_advance(gap_m, speed_mps, acc, lead_speed_mps, dt_s)


def idm_advance(gap_m: np.ndarray, speed_mps: np.ndarray, accel_mps2: np.ndarray,
                lead_speed_mps: np.ndarray, dt_s: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ballistic update of ``idm_step`` for a given acceleration: (gap, speed, applied)."""
    acc = accel_mps2
    # Cap the step so a vehicle that would reverse stops exactly (Treiber & Kesting's rule).
    v_new = speed_mps + acc * dt_s
    stop = v_new < 0
    travelled = np.where(stop, -0.5 * speed_mps**2 / np.where(acc < 0, acc, -1.0),
                         speed_mps * dt_s + 0.5 * acc * dt_s**2)
    v_new = np.maximum(v_new, 0.0)
    applied = np.where(stop, -speed_mps / dt_s, acc)
    gap_new = gap_m + lead_speed_mps * dt_s - travelled
    return gap_new, v_new, applied


def idm_scalar_acceleration(params: IDMParams, gap_m: float, speed_mps: float,
                            lead_speed_mps: float) -> float:
    """``idm_acceleration`` for one vehicle on Python floats (the closed loop's IDM vehicles:
    about 5x faster than the array form on one-element arrays; tests/controllers/test_loop.py
    checks the loop against ``idm_step``)."""
    p = params
    s = max(gap_m, 1e-3)
    brake_scale = 2.0 * math.sqrt(p.max_accel_mps2 * p.comfort_decel_mps2)
    s_star = p.standstill_gap_m + max(
        0.0, speed_mps * p.time_headway_s + speed_mps * (speed_mps - lead_speed_mps) / brake_scale)
    return p.max_accel_mps2 * (1.0 - (speed_mps / p.desired_speed_mps) ** p.delta
                               - (s_star / s) ** 2)


def idm_scalar_advance(gap_m: float, speed_mps: float, accel_mps2: float, lead_speed_mps: float,
                       dt_s: float) -> tuple[float, float, float]:
    """``idm_advance`` for one vehicle on Python floats: (gap, speed, applied)."""
    v_new = speed_mps + accel_mps2 * dt_s
    if v_new < 0:
        # stops exactly within the step (Treiber & Kesting's rule)
        travelled = -0.5 * speed_mps**2 / (accel_mps2 if accel_mps2 < 0 else -1.0)
        return gap_m + lead_speed_mps * dt_s - travelled, 0.0, -speed_mps / dt_s
    travelled = speed_mps * dt_s + 0.5 * accel_mps2 * dt_s**2
    return gap_m + lead_speed_mps * dt_s - travelled, v_new, accel_mps2
