"""The AV's model of the human relaxed to what the human is observed doing (issue 25).

A human of the AV's model never keeps a gap below its d_s, nor drives above its speed bound
v_max: its gap and speed rows hold at k = 1..N, so the state observed next, its last plan's
step 1, holds them too. A human observed breaking either is not of the model, and every best
response the AV would predict for it is the one that restores the violated row at once:
absurd braking (-48 m/s^2 for a human 0.5 m/s over a 20 m/s bound, -290 m/s^2 at 3 m/s over;
-20 to -30 m/s^2 behind a 2 m shorter gap). So the model follows the observation by a
documented rule, and every predicted best response stays the exact QP response of a
consistent model. Both only move one way within a run (d_s down, v_max up); the controller's
``reset`` restores the believed model. At phi = pi/4 the altruistic term C_c keeps the
desired speed it had (a relaxed bound does not move f_ds's speed, which in the paper's
structure is the bound: it is pinned first).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..params import HumanParams
from .settings import StackelbergSettings


def relaxed_gap(current_m: float, observed_gap_m: float, settings: StackelbergSettings
                ) -> float | None:
    """The d_s to plan with when the human keeps a smaller gap than the current one, else
    None. Once the observed gap is more than ``relax_tolerance_m`` below d_s, d_s becomes
    the largest multiple of ``relax_step_m`` at least ``relax_margin_m`` below the gap (never
    below ``relax_floor_m``)."""
    s = settings
    if not s.relax_standstill_gap or observed_gap_m >= current_m - s.relax_tolerance_m:
        return None
    step = s.relax_step_m
    # the 1e-9 keeps an exact multiple (2.98 / 0.01) from rounding down a step
    relaxed = max(round(float(np.floor((observed_gap_m - s.relax_margin_m) / step + 1e-9))
                        * step, 9), s.relax_floor_m)
    return relaxed if relaxed < current_m else None


def relaxed_speed_bound(current_mps: float, observed_speed_mps: float,
                        observed_accel_mps2: float, rho_s: float,
                        settings: StackelbergSettings) -> float | None:
    """The v_max to plan with when the human drives faster than the current one, else None.
    Once the observed speed is more than ``relax_speed_tolerance_mps`` above v_max, v_max
    becomes the speed the human reaches coasting from its state (input 0 through the
    actuation lag rho: v + max(a, 0) rho) plus ``relax_speed_margin_mps``, rounded up to a
    multiple of ``relax_speed_step_mps`` (a rebuild every step's worth of speed, not every
    step)."""
    s = settings
    if not s.relax_speed_bound or \
            observed_speed_mps <= current_mps + s.relax_speed_tolerance_mps:
        return None
    coasting = observed_speed_mps + max(observed_accel_mps2, 0.0) * rho_s
    step = s.relax_speed_step_mps
    relaxed = round(math.ceil((coasting + s.relax_speed_margin_mps) / step - 1e-9) * step, 9)
    return relaxed if relaxed > current_mps else None


def relaxed_params(params: HumanParams, human_state: np.ndarray, rho_s: float,
                   settings: StackelbergSettings) -> tuple[HumanParams, int, int] | None:
    """``params`` with d_s and v_max relaxed to the observed human state [gap, speed, accel]
    (``relaxed_gap``, ``relaxed_speed_bound``) and how many of each moved (0 or 1), or None
    when neither moves. A relaxed bound pins the desired speed where the paper's structure
    tied it to the bound."""
    gap = relaxed_gap(params.standstill_gap_m, float(human_state[0]), settings)
    bound = relaxed_speed_bound(params.speed_limit_mps, float(human_state[1]),
                                float(human_state[2]), rho_s, settings)
    if gap is None and bound is None:
        return None
    out = params
    if gap is not None:
        out = replace(out, standstill_gap_m=gap)
    if bound is not None:
        out = replace(out, speed_limit_mps=bound, desired_speed_mps=params.desired_speed)
    return out, int(gap is not None), int(bound is not None)
