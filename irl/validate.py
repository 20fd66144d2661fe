"""Held-out validation of a fitted human model against an IDM calibrated on the same training data.

Replay (both models): from the recorded initial state of each held-out event, simulate the
follower in closed loop behind the RECORDED leader (the leader's recorded speed drives the gap).

- The IRL human: each step the human plans with ``HumanPlanner`` (the eq. 19 QP, fitted
  weights, tau_H and d_s, the event's speed limit times ``ReplayOptions.speed_limit_scale``)
  given a preview of its leader, applies u[0], and the exact ZOH model steps with the recorded
  v_L[k]: ``controllers.loop.run_loop`` with one ``HumanFollower`` (its fallback ladder:
  previous plan shifted, then brake). The preview (``ReplayOptions.preview``) is either
  ``perfect``, the leader's recorded speeds v_L[k..k+N] (padded with the last recorded speed),
  or what a driver can know at time k: ``constant-speed`` (v_L[k] held) or ``constant-accel``
  (v_L[k] + a_L t, a_L the leader's mean acceleration over the last ``PREVIEW_ACCEL_S``, the
  extrapolation clipped to [0, speed limit]). The extrapolations wrap the follower
  (``ExtrapolatedPreview``); the loop itself is unchanged. ``max_steps`` caps the replayed
  steps per event (default: the whole event).
- The IDM: ``controllers.idm.idm_step`` behind the same leader, calibrated by
  ``scipy.optimize.least_squares`` on the spacing of the TRAINING events (a, b, s0, T, v0 with
  bounds, delta = 4), all events simulated at once as one vectorized batch.

Errors per event and pooled over all samples: spacing RMSE, speed RMSE and the normalized
spacing error NRMSE = sqrt(mean((s_sim - s_obs)^2)) / sqrt(mean(s_obs^2)) (Punzo et al.).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from scipy.optimize import least_squares
from threadpoolctl import threadpool_limits

from ..controllers.human import HumanPlanner
from ..controllers.idm import idm_step
from ..controllers.loop import Ahead, Decision, HumanFollower, run_loop
from ..controllers.model import LongitudinalModel
from ..controllers.params import HumanParams, HumanWeights, IDMParams
from .demos import EventSamples, scale_speed_limit, windows_from_events
from .fit import mean_log_likelihood
from .likelihood import DEFAULT_ABS_SMOOTHING_M, DEFAULT_STANDSTILL_GAP_M

IDM_NAMES = ("max_accel_mps2", "comfort_decel_mps2", "standstill_gap_m", "time_headway_s",
             "desired_speed_mps")
IDM_LOWER = np.array([0.1, 0.1, 0.1, 0.1, 1.0])
IDM_UPPER = np.array([6.0, 8.0, 10.0, 3.0, 50.0])
IDM_START = np.array([2.0, 2.0, 3.0, 1.0, 30.0])  # Table I

Preview = Literal["perfect", "constant-speed", "constant-accel"]
PREVIEWS: tuple[str, ...] = ("perfect", "constant-speed", "constant-accel")
# The leader's acceleration for the constant-accel preview: its mean over the last 0.5 s (a
# one-step difference of recorded speeds is too noisy to extrapolate 3 s ahead).
PREVIEW_ACCEL_S = 0.5


@dataclass(frozen=True)
class ReplayOptions:
    """How the human is replayed: its preview of the leader (module docstring), a factor on
    the event's speed limit v_L (the desired-speed feature and the bound v_H <= v_max), and a
    cap on the replayed steps per event (None: the whole event)."""

    preview: Preview = "perfect"
    speed_limit_scale: float = 1.0
    max_steps: int | None = None

    def __post_init__(self) -> None:
        if self.preview not in PREVIEWS:
            raise ValueError(f"ReplayOptions.preview must be one of {', '.join(PREVIEWS)}, "
                             f"got {self.preview!r}")
        if not (math.isfinite(self.speed_limit_scale) and self.speed_limit_scale > 0):
            raise ValueError("ReplayOptions.speed_limit_scale must be a positive number, got "
                             f"{self.speed_limit_scale!r}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"ReplayOptions.max_steps must be positive, got {self.max_steps}")

    def as_dict(self) -> dict[str, Any]:
        return {"preview": self.preview, "speed_limit_scale": self.speed_limit_scale,
                "max_steps": self.max_steps}


class ExtrapolatedPreview:
    """A follower that sees its leader only up to now: the preview the loop offers (the
    recorded future) is replaced by a constant-speed or constant-acceleration extrapolation
    of the leader's speeds observed so far. Everything else is the wrapped follower's."""

    def __init__(self, inner: HumanFollower, preview: Preview, *, speed_limit_mps: float
                 ) -> None:
        if preview == "perfect":
            raise ValueError("ExtrapolatedPreview extrapolates: use the follower itself for "
                             "the perfect preview")
        self.inner = inner
        self.preview = preview
        self.speed_limit_mps = speed_limit_mps
        model = inner.model
        self._t_s = np.arange(model.horizon + 1) * model.dt_s
        self._lag = max(1, round(PREVIEW_ACCEL_S / model.dt_s))
        self._history: list[float] = []

    def equilibrium_state(self, speed_mps: float) -> np.ndarray:
        return self.inner.equilibrium_state(speed_mps)

    def decide(self, state: np.ndarray, ahead: Ahead, behind: np.ndarray | None) -> Decision:
        v = float(ahead.speed_mps)
        self._history.append(v)
        if self.preview == "constant-speed" or len(self._history) < 2:
            seen = np.full(self._t_s.size, v)
        else:
            back = min(self._lag, len(self._history) - 1)
            accel = (v - self._history[-1 - back]) / (back * self.inner.model.dt_s)
            seen = np.clip(v + accel * self._t_s, 0.0, max(self.speed_limit_mps, v))
        return self.inner.decide(state, replace(ahead, preview_mps=seen), behind)

    def advance(self, state: np.ndarray, u_mps2: float, lead_speed_mps: float, dt_s: float
                ) -> tuple[np.ndarray, float]:
        return self.inner.advance(state, u_mps2, lead_speed_mps, dt_s)

    def final_accel(self, state: np.ndarray, lead_speed_mps: float) -> float:
        return self.inner.final_accel(state, lead_speed_mps)


@dataclass(frozen=True)
class ErrorFigures:
    """Spacing RMSE [m], speed RMSE [m/s], NRMSE of spacing [-] over n samples."""

    spacing_rmse_m: float
    speed_rmse_mps: float
    nrmse: float
    n_samples: int

    def __post_init__(self) -> None:
        if self.n_samples < 1:
            raise ValueError("ErrorFigures.n_samples must be at least 1")

    def as_dict(self) -> dict[str, float | int]:
        return {"spacing_rmse_m": self.spacing_rmse_m, "speed_rmse_mps": self.speed_rmse_mps,
                "nrmse": self.nrmse, "n_samples": self.n_samples}


def error_figures(gap_sim: np.ndarray, gap_obs: np.ndarray, speed_sim: np.ndarray,
                  speed_obs: np.ndarray) -> ErrorFigures:
    """Error figures of one simulated trajectory (or of pooled samples)."""
    ds = np.asarray(gap_sim, float) - np.asarray(gap_obs, float)
    dv = np.asarray(speed_sim, float) - np.asarray(speed_obs, float)
    rmse = float(np.sqrt(np.mean(ds**2)))
    return ErrorFigures(spacing_rmse_m=rmse, speed_rmse_mps=float(np.sqrt(np.mean(dv**2))),
                        nrmse=rmse / float(np.sqrt(np.mean(np.asarray(gap_obs, float) ** 2))),
                        n_samples=int(ds.size))


@dataclass(frozen=True)
class Replay:
    """A simulated follower behind a recorded leader: gap and speed at k = 0..T-1."""

    event_id: int
    gap_m: np.ndarray
    speed_mps: np.ndarray
    n_fallbacks: int = 0
    n_soft: int = 0

    def __post_init__(self) -> None:
        if self.gap_m.shape != self.speed_mps.shape:
            raise ValueError("Replay.gap_m and speed_mps must have the same shape")

    @property
    def min_gap_m(self) -> float:
        return float(np.min(self.gap_m))


def replay_human(event: EventSamples, weights: HumanWeights, tau_h_s: float, *,
                 model: LongitudinalModel | None = None,
                 standstill_gap_m: float = DEFAULT_STANDSTILL_GAP_M,
                 max_steps: int | None = None,
                 options: ReplayOptions | None = None) -> Replay:
    """Closed-loop replay of the fitted human behind the recorded leader (module docstring):
    ``controllers.loop`` with the recorded leader as the profile and one human follower.
    ``max_steps`` overrides ``options.max_steps``."""
    model = model if model is not None else LongitudinalModel()
    options = options if options is not None else ReplayOptions()
    steps = max_steps if max_steps is not None else options.max_steps
    lead = np.asarray(event.lead_speed_mps, dtype=float)
    limit = float(np.max(np.asarray(event.speed_limit_mps, dtype=float))) \
        * options.speed_limit_scale
    planner = HumanPlanner(HumanParams(weights=weights, tau_h_s=tau_h_s,
                                       standstill_gap_m=standstill_gap_m,
                                       speed_limit_mps=limit), model=model)
    human = HumanFollower(planner)
    follower: HumanFollower | ExtrapolatedPreview = human if options.preview == "perfect" \
        else ExtrapolatedPreview(human, options.preview, speed_limit_mps=limit)
    x0 = np.array([[event.gap_m[0], event.speed_mps[0], event.accel_mps2[0]]], dtype=float)
    # One BLAS thread: the matrices are 30-60 wide, where threads only add contention.
    with threadpool_limits(1):
        trace = run_loop(lead, [("HV0", follower)], dt_s=model.dt_s,
                         horizon=model.horizon, initial=x0, steps=steps)
    return Replay(event_id=int(event.event_id), gap_m=trace.gap_m[:, 0].copy(),
                  speed_mps=trace.speed_mps[:, 0].copy(),
                  n_fallbacks=int(np.count_nonzero(trace.fallback_by[:, 0])),
                  n_soft=int(np.count_nonzero(trace.status_by[:, 0] == "solved-soft")))


@dataclass(frozen=True)
class HumanReplayModel:
    """What a replay needs of a human model: weights, tau_H [s], d_s [m]."""

    weights: HumanWeights
    tau_h_s: float
    ds_m: float


def _replay_one(args: tuple[EventSamples, HumanReplayModel, ReplayOptions]) -> Replay:
    event, human, options = args
    return replay_human(event, human.weights, human.tau_h_s, standstill_gap_m=human.ds_m,
                        options=options)


def replay_many(events: Sequence[EventSamples], human: HumanReplayModel,
                options: ReplayOptions | None = None, *, workers: int = 1) -> list[Replay]:
    """``replay_human`` on every event, in event order; ``workers`` > 1 spreads the events
    over a process pool (each replay is independent and deterministic)."""
    options = options if options is not None else ReplayOptions()
    jobs = [(e, human, options) for e in events]
    if workers <= 1 or len(jobs) < 2:
        return [_replay_one(j) for j in jobs]
    # Longest events first so the pool's tail is short.
    order = sorted(range(len(jobs)), key=lambda i: -len(jobs[i][0]))
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
        done = list(pool.map(_replay_one, [jobs[i] for i in order]))
    out: list[Replay | None] = [None] * len(jobs)
    for i, r in zip(order, done, strict=True):
        out[i] = r
    return [r for r in out if r is not None]


def _idm_params(theta: np.ndarray) -> IDMParams:
    a, b, s0, t, v0 = (float(x) for x in theta)
    return IDMParams(max_accel_mps2=a, comfort_decel_mps2=b, standstill_gap_m=s0,
                     time_headway_s=t, desired_speed_mps=v0)


@dataclass(frozen=True)
class _Batch:
    """Events padded to a common length: lead (E, T), masks (E, T), observations."""

    lead: np.ndarray
    gap_obs: np.ndarray
    speed_obs: np.ndarray
    mask: np.ndarray
    gap0: np.ndarray
    speed0: np.ndarray


def _batch(events: Sequence[EventSamples]) -> _Batch:
    length = max(len(e.gap_m) for e in events)
    shape = (len(events), length)
    lead, gap, speed = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    mask = np.zeros(shape, dtype=bool)
    for i, e in enumerate(events):
        m = len(e.gap_m)
        lead[i, :m] = e.lead_speed_mps
        lead[i, m:] = e.lead_speed_mps[-1]
        gap[i, :m] = e.gap_m
        speed[i, :m] = e.speed_mps
        mask[i, :m] = True
    return _Batch(lead=lead, gap_obs=gap, speed_obs=speed, mask=mask, gap0=gap[:, 0].copy(),
                  speed0=speed[:, 0].copy())


def _simulate_idm(params: IDMParams, batch: _Batch, dt_s: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    e, t = batch.lead.shape
    gap, speed = np.empty((e, t)), np.empty((e, t))
    g, v = batch.gap0.copy(), batch.speed0.copy()
    gap[:, 0], speed[:, 0] = g, v
    for k in range(t - 1):
        g, v, _ = idm_step(params, g, v, batch.lead[:, k], dt_s)
        gap[:, k + 1], speed[:, k + 1] = g, v
    return gap, speed


def simulate_idm(params: IDMParams, events: Sequence[EventSamples], *, dt_s: float = 0.1
                 ) -> list[Replay]:
    """IDM followers behind the recorded leaders of several events, simulated as one batch."""
    batch = _batch(events)
    gap, speed = _simulate_idm(params, batch, dt_s)
    return [Replay(event_id=int(ev.event_id), gap_m=gap[i, :len(ev.gap_m)].copy(),
                   speed_mps=speed[i, :len(ev.gap_m)].copy()) for i, ev in enumerate(events)]


@dataclass(frozen=True)
class IDMCalibration:
    """IDM parameters calibrated on spacing (least squares) and the training error figures."""

    params: IDMParams
    train: ErrorFigures
    n_events: int
    n_evaluations: int
    calibration_time_s: float
    message: str


def calibrate_idm(events: Sequence[EventSamples], *, dt_s: float = 0.1, max_nfev: int = 100
                  ) -> IDMCalibration:
    """Fit a, b, s0, T, v0 by least squares on the pooled spacing error (module docstring)."""
    if not events:
        raise ValueError("no events to calibrate the IDM on")
    t0 = time.perf_counter()
    batch = _batch(events)
    obs = batch.gap_obs[batch.mask]
    norm = 1.0 / math.sqrt(obs.size)

    def residual(theta: np.ndarray) -> np.ndarray:
        gap, _ = _simulate_idm(_idm_params(theta), batch, dt_s)
        out = (gap[batch.mask] - obs) * norm
        return np.where(np.isfinite(out), out, 1e3)

    res = least_squares(residual, IDM_START, bounds=(IDM_LOWER, IDM_UPPER), x_scale="jac",
                        max_nfev=max_nfev, diff_step=1e-4)
    params = _idm_params(res.x)
    gap, speed = _simulate_idm(params, batch, dt_s)
    train = error_figures(gap[batch.mask], obs, speed[batch.mask], batch.speed_obs[batch.mask])
    return IDMCalibration(params=params, train=train, n_events=len(events),
                          n_evaluations=int(res.nfev), calibration_time_s=time.perf_counter() - t0,
                          message=str(res.message))


@dataclass(frozen=True)
class ValidationReport:
    """Held-out figures of the IRL human and the calibrated IDM (per event and pooled)."""

    n_events: int
    pooled_irl: ErrorFigures
    pooled_idm: ErrorFigures
    per_event: tuple[dict[str, Any], ...]
    idm: IDMCalibration
    heldout_mean_log_likelihood: float
    heldout_n_windows: int
    n_fallbacks: int
    n_soft_steps: int
    replay_time_s: float
    options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.n_events < 1 or len(self.per_event) != self.n_events:
            raise ValueError("ValidationReport needs one per_event entry per held-out event")

    @property
    def ratio(self) -> float:
        """Pooled spacing RMSE of the IRL human over the IDM's."""
        return self.pooled_irl.spacing_rmse_m / self.pooled_idm.spacing_rmse_m

    @property
    def share_better(self) -> float:
        """Share of events where the IRL human has the lower spacing RMSE."""
        wins = sum(e["irl"]["spacing_rmse_m"] < e["idm"]["spacing_rmse_m"]
                   for e in self.per_event)
        return wins / self.n_events

    @property
    def n_collisions(self) -> int:
        """Events where the replayed human's gap reached 0 m."""
        return sum(e["irl"]["min_gap_m"] <= 0.0 for e in self.per_event)

    def as_dict(self) -> dict[str, Any]:
        p = self.idm.params
        return {
            "n_events": self.n_events,
            "irl": self.pooled_irl.as_dict(),
            "idm": self.pooled_idm.as_dict(),
            "ratio_spacing_rmse": self.ratio,
            "share_events_irl_better": self.share_better,
            "n_collisions": self.n_collisions,
            "idm_params": {"max_accel_mps2": p.max_accel_mps2,
                           "comfort_decel_mps2": p.comfort_decel_mps2,
                           "standstill_gap_m": p.standstill_gap_m,
                           "time_headway_s": p.time_headway_s,
                           "desired_speed_mps": p.desired_speed_mps, "delta": p.delta},
            "idm_train": self.idm.train.as_dict(),
            "idm_calibration_events": self.idm.n_events,
            "heldout_mean_log_likelihood": self.heldout_mean_log_likelihood,
            "heldout_n_windows": self.heldout_n_windows,
            "n_fallbacks": self.n_fallbacks,
            "n_soft_steps": self.n_soft_steps,
            "replay_time_s": self.replay_time_s,
            "idm_calibration_time_s": self.idm.calibration_time_s,
            "per_event": list(self.per_event),
            "options": self.options,
        }


def compare(human_runs: Sequence[Replay], idm_runs: Sequence[Replay],
            test_events: Sequence[EventSamples]
            ) -> tuple[ErrorFigures, ErrorFigures, tuple[dict[str, Any], ...]]:
    """Pooled and per-event figures of two sets of replays of the same events (the IDM scored
    on the same, possibly capped, samples as the human); per event also each model's minimum
    simulated gap."""
    per_event: list[dict[str, Any]] = []
    pooled: dict[str, list[list[np.ndarray]]] = {"irl": [[], [], [], []],
                                                 "idm": [[], [], [], []]}
    for event, human, idm_run in zip(test_events, human_runs, idm_runs, strict=True):
        m = human.gap_m.size
        obs_gap = np.asarray(event.gap_m, float)[:m]
        obs_speed = np.asarray(event.speed_mps, float)[:m]
        row: dict[str, Any] = {"event_id": int(event.event_id), "n_samples": m,
                               "n_fallbacks": human.n_fallbacks}
        for name, run in (("irl", human), ("idm", idm_run)):
            sim_gap, sim_speed = run.gap_m[:m], run.speed_mps[:m]
            row[name] = error_figures(sim_gap, obs_gap, sim_speed, obs_speed).as_dict()
            row[name]["min_gap_m"] = float(np.min(sim_gap))
            for store, value in zip(pooled[name], (sim_gap, obs_gap, sim_speed, obs_speed),
                                    strict=True):
                store.append(value)
        per_event.append(row)
    figures = {name: error_figures(*(np.concatenate(v) for v in parts))
               for name, parts in pooled.items()}
    return figures["irl"], figures["idm"], tuple(per_event)


def validate(weights: HumanWeights, tau_h_s: float, train_events: Sequence[EventSamples],
             test_events: Sequence[EventSamples], *, model: LongitudinalModel | None = None,
             standstill_gap_m: float = DEFAULT_STANDSTILL_GAP_M,
             abs_smoothing_m: float = DEFAULT_ABS_SMOOTHING_M,
             max_steps: int | None = None, options: ReplayOptions | None = None,
             idm: IDMCalibration | None = None, workers: int = 1) -> ValidationReport:
    """Replay the fitted human and an IDM calibrated on ``train_events`` (or the given
    calibration ``idm``, so that variants share one IDM) on ``test_events``."""
    if not test_events:
        raise ValueError("no held-out events to validate on")
    model = model if model is not None else LongitudinalModel()
    options = options if options is not None else ReplayOptions()
    if max_steps is not None:
        options = replace(options, max_steps=max_steps)
    if idm is None:
        idm = calibrate_idm(train_events, dt_s=model.dt_s)
    idm_runs = simulate_idm(idm.params, test_events, dt_s=model.dt_s)
    t0 = time.perf_counter()
    human = HumanReplayModel(weights=weights, tau_h_s=tau_h_s, ds_m=standstill_gap_m)
    human_runs = replay_many(test_events, human, options, workers=workers)
    replay_time = time.perf_counter() - t0
    pooled_irl, pooled_idm, per_event = compare(human_runs, idm_runs, test_events)
    windows = windows_from_events(scale_speed_limit(test_events, options.speed_limit_scale),
                                  model=model)
    heldout = mean_log_likelihood(windows, weights, tau_h_s, model=model,
                                  abs_smoothing_m=abs_smoothing_m,
                                  standstill_gap_m=standstill_gap_m)
    return ValidationReport(
        n_events=len(test_events), pooled_irl=pooled_irl, pooled_idm=pooled_idm,
        per_event=per_event, idm=idm, heldout_mean_log_likelihood=heldout,
        heldout_n_windows=windows.n_windows,
        n_fallbacks=sum(r.n_fallbacks for r in human_runs),
        n_soft_steps=sum(r.n_soft for r in human_runs), replay_time_s=replay_time,
        options={**options.as_dict(), "ds_m": standstill_gap_m,
                 "padding": "last recorded leader speed"},
    )
