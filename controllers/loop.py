"""The closed mixed-traffic loop PV -> AV -> HV0 -> HV1..HV3, written once (DESIGN.md).

Each step: the AV plans and applies u_AV[0]; HV0 best-responds to the AV's plan (the
Stackelberg assumption) and applies u_H[0]; HV1-HV3 apply IDM; the PV follows its profile.
Every follower's gap evolves with its leader's speed at the start of the step held over the
step (the ZOH convention of eq. 2-3). Initial state: every vehicle at the PV's initial speed,
at its own equilibrium gap.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .av import AVPlan
from .human import HumanPlan, HumanPlanner
from .idm import idm_acceleration, idm_equilibrium_gap, idm_step
from .model import LongitudinalModel
from .params import AVParams, HumanParams, IDMParams

VEHICLES: tuple[str, ...] = ("PV", "AV", "HV0", "HV1", "HV2", "HV3")
FOLLOWERS: tuple[str, ...] = VEHICLES[1:]
VEHICLE_LENGTH_M = 5.0
# Floor of 1 - (v/v_s)^delta used for the IDM's initial gap when the PV starts at the speed
# limit (the exact equilibrium gap is then unbounded).
IDM_EQUILIBRIUM_FLOOR = 0.05

FALLBACK_CODES: tuple[str, ...] = ("", "soft-bounds", "previous-shifted", "egoistic", "brake",
                                   "best-iterate")


class AVController(Protocol):
    """Maps the AV's observation to a plan (an egoistic or a socially compatible AV)."""

    model: LongitudinalModel
    params: AVParams

    def plan(self, av_state: np.ndarray, human_state: np.ndarray,
             pv_speed: np.ndarray) -> AVPlan: ...


@dataclass(frozen=True)
class Trace:
    """A closed-loop run. Arrays over T+1 samples (row 0 initial) and the 5 followers
    (AV, HV0, HV1, HV2, HV3), except the PV's columns and per-step solver statistics (T,)."""

    t_s: np.ndarray                 # (T+1,)
    pv_speed_mps: np.ndarray        # (T+1,)
    gap_m: np.ndarray               # (T+1, 5)
    speed_mps: np.ndarray           # (T+1, 5)
    accel_mps2: np.ndarray          # (T+1, 5)
    position_m: np.ndarray          # (T+1, 6) front bumper, PV first
    input_mps2: np.ndarray          # (T, 5) commanded input (IDM: applied acceleration)
    av_step_s: np.ndarray           # (T,) AV planning wall time
    human_step_s: np.ndarray        # (T,) HV0 planning wall time (0 when the plan's was reused)
    iterations: np.ndarray          # (T,) AV solver iterations
    fallback: np.ndarray            # (T,) index into FALLBACK_CODES
    br_error: np.ndarray            # (T,) inf-norm |u_H predicted - u_H re-solved| (NaN: none)
    human_status_ok: np.ndarray     # (T,) bool
    plans: list[AVPlan] = field(default_factory=list, repr=False)  # kept only if asked

    @property
    def n_steps(self) -> int:
        return int(self.input_mps2.shape[0])


def pv_preview(pv_speed: np.ndarray, k: int, horizon: int) -> np.ndarray:
    """The PV's speeds v_PV[k..k+N-1], the last value held past the end of the profile."""
    window = pv_speed[k:k + horizon]
    if window.shape[0] < horizon:
        window = np.concatenate([window, np.full(horizon - window.shape[0], pv_speed[-1])])
    return window


def initial_state(pv_speed0: float, av: AVParams, human: HumanParams, idm: IDMParams
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Gaps and speeds of the five followers at t = 0 (all at the PV's speed, equilibrium gaps)."""
    v = float(pv_speed0)
    ratio = max(1.0 - (v / idm.desired_speed_mps) ** idm.delta, IDM_EQUILIBRIUM_FLOOR)
    idm_gap = (idm.standstill_gap_m + v * idm.time_headway_s) / np.sqrt(ratio)
    if v < idm.desired_speed_mps and ratio > IDM_EQUILIBRIUM_FLOOR:
        idm_gap = idm_equilibrium_gap(idm, v)
    gaps = np.array([
        av.standstill_gap_m + av.tau_r_s * v,
        human.standstill_gap_m + human.tau_h_s * v,
        idm_gap, idm_gap, idm_gap,
    ])
    return gaps, np.full(5, v)


def simulate(pv_speed: np.ndarray, av: AVController, human: HumanPlanner,
             idm: IDMParams, *, keep_plans: bool = False, reuse_certificate: bool = True,
             progress: Callable[[int, int], None] | None = None) -> Trace:
    """Run the closed loop over the PV profile (speeds at dt). Never raises on a solver failure:
    the controllers' fallbacks are recorded per step."""
    pv = np.asarray(pv_speed, dtype=float)
    if pv.ndim != 1 or pv.shape[0] < 2:
        raise ValueError("pv_speed must be a 1-D profile with at least 2 samples")
    if not np.all(np.isfinite(pv)) or np.any(pv < 0):
        raise ValueError("pv_speed must be finite and non-negative")
    model = av.model
    dt = model.dt_s
    n = model.horizon
    steps = pv.shape[0] - 1
    gap = np.zeros((steps + 1, 5))
    speed = np.zeros((steps + 1, 5))
    accel = np.zeros((steps + 1, 5))
    inputs = np.zeros((steps, 5))
    av_s = np.zeros(steps)
    hum_s = np.zeros(steps)
    iters = np.zeros(steps, dtype=np.int64)
    fb = np.zeros(steps, dtype=np.int64)
    br = np.full(steps, np.nan)
    hum_ok = np.ones(steps, dtype=bool)
    gap[0], speed[0] = initial_state(pv[0], av.params, human.params, idm)
    plans: list[AVPlan] = []
    shared_human = reuse_certificate and getattr(av, "human_params", None) == human.params
    for k in range(steps):
        x_av = np.array([gap[k, 0], speed[k, 0], accel[k, 0]])
        x_h = np.array([gap[k, 1], speed[k, 1], accel[k, 1]])
        preview = pv_preview(pv, k, n)
        plan = av.plan(x_av, x_h, preview)
        av_s[k] = plan.solve_time_s
        iters[k] = plan.iterations
        fb[k] = FALLBACK_CODES.index(plan.fallback) if plan.fallback in FALLBACK_CODES else 1
        certificate = getattr(plan, "certificate", None)
        if shared_human and isinstance(certificate, HumanPlan):
            response = certificate
            br[k] = plan.br_error
        else:
            t0 = time.perf_counter()
            response = human.plan(x_h, plan.av_states[:, 1])
            hum_s[k] = time.perf_counter() - t0
            if np.all(np.isfinite(plan.u_human)):
                br[k] = float(np.max(np.abs(response.u - plan.u_human)))
        hum_ok[k] = response.status in ("solved", "solved-soft")
        u_av = float(plan.u_av[0])
        u_h = float(response.u[0]) if np.isfinite(response.u[0]) else -float(speed[k, 1] > 0) * 8
        x_av_next = model.step(x_av, u_av, pv[k])
        x_h_next = model.step(x_h, u_h, speed[k, 0])
        gi, vi, ai = idm_step(idm, gap[k, 2:], speed[k, 2:], speed[k, 1:4], dt)
        gap[k + 1, :2] = x_av_next[0], x_h_next[0]
        speed[k + 1, :2] = x_av_next[1], x_h_next[1]
        accel[k + 1, :2] = x_av_next[2], x_h_next[2]
        gap[k + 1, 2:], speed[k + 1, 2:], accel[k + 1, 2:] = gi, vi, ai
        inputs[k] = [u_av, u_h, *ai]
        if keep_plans:
            plans.append(plan)
        if progress is not None:
            progress(k + 1, steps)
    # IDM vehicles' acceleration at the last sample, for a complete record
    accel[-1, 2:] = idm_acceleration(idm, gap[-1, 2:], speed[-1, 2:], speed[-1, 1:4])
    t = np.arange(steps + 1) * dt
    pos = np.zeros((steps + 1, 6))
    pos[1:, 0] = np.cumsum(pv[:-1] * dt)
    for i in range(5):
        pos[:, i + 1] = pos[:, i] - VEHICLE_LENGTH_M - gap[:, i]
    return Trace(t_s=t, pv_speed_mps=pv.copy(), gap_m=gap, speed_mps=speed, accel_mps2=accel,
                 position_m=pos, input_mps2=inputs, av_step_s=av_s, human_step_s=hum_s,
                 iterations=iters, fallback=fb, br_error=br, human_status_ok=hum_ok,
                 plans=plans)
