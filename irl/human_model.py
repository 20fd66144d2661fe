"""The fitted human model: d_s and tau_H, the max-entropy IRL weights, and optionally the
trajectory-level stage (refine.py); K-fold cross-validation of the whole recipe over events.

d_s and tau_H (DESIGN.md, IRL) are estimated from the training events unless pinned:

- d_s (``DS_ESTIMATOR``, default ``percentile``): the ``DS_PERCENTILE``-th percentile of the
  training gaps, floored at ``DS_FLOOR_M``. d_s is the human's hard floor d_H >= d_s in the
  QP (eq. 19), so it must sit at the bottom of the observed gaps: with Table I's 5 m, 14% of
  the I-80 training gaps lie below the floor. But d_s is the gap kept at standstill: events
  that never slow down (fewer than ``DS_MIN_LOW_SAMPLES`` samples below ``DS_LOW_SPEED_MPS``)
  say nothing about it (a percentile of cruising gaps would read a cruise gap as the standstill
  gap), and then Table I's 5 m stays. ``table-i`` always keeps 5 m.
- tau_H (``TAU_ESTIMATOR``, default ``median-line``): with d_s fixed, the median over the
  samples faster than 5 m/s of (gap - d_s) / speed: the desired gap d_s + tau_H v of f_rd then
  runs through the middle of the observed (speed, gap) cloud, which is where an |.| penalty
  puts it. ``percentile`` is the 5th percentile of gap / speed (``fit.estimate_tau_h``).

The likelihood ignores the human's constraints (likelihood.py): at a window where a bound of
eq. 19 is active the demonstrated inputs are not a stationary point of the cost, and the
Laplace gradient term then reads the multiplier as irrationality. ``constraint_windows =
"drop-active"`` fits only the windows whose demonstrated states keep clear of every bound
(d_H > d_s, 0 < v_H < v_L, by ``ACTIVE_TOL``), the variant that respects the constraints at the
price of the windows near them (the stop-and-go ones).

The defaults are the variants with the smallest held-out spacing error of the replay on a
validation split of the training events (bench/irl.py prints every variant's).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from ..controllers.model import LongitudinalModel
from ..controllers.params import DEFAULT_STANDSTILL_GAP_M, HumanWeights
from .demos import EventSamples, WindowSet, windows_from_events
from .fit import (
    TAU_FLOOR_S,
    TAU_MIN_SPEED_MPS,
    FitOptions,
    FitResult,
    estimate_tau_h,
    fit_weights,
    mean_log_likelihood,
)
from .folds import FoldBy, driver_folds
from .one_step_fit import OneStepFitOptions, OneStepFitResult, fit_one_step_offline
from .refine import RefineOptions, RefineResult, refine_human
from .replay import MapExecutor
from .trajectory_fit import TrajectoryFitOptions, TrajectoryFitResult, fit_trajectory
from .validate import IDMCalibration, ReplayOptions, ValidationReport, calibrate_idm, validate

ConstraintWindows = Literal["keep", "drop-active"]
# How the human is fitted (``fit-irl --method``): the paper's max-entropy IRL, or a second
# stage started from it, the trajectory fit (irl.trajectory_fit) or one-step inverse MPC
# offline (irl.one_step_fit).
FitMethod = Literal["maxent", "trajectory", "one-step"]
FIT_METHODS: tuple[str, ...] = ("maxent", "trajectory", "one-step")
# A demonstrated sample this close to a bound of eq. 19 counts as "at the constraint".
ACTIVE_TOL = 0.1
DsEstimator = Literal["percentile", "table-i"]
TauEstimator = Literal["median-line", "percentile"]
DS_ESTIMATOR: DsEstimator = "percentile"
TAU_ESTIMATOR: TauEstimator = "median-line"
DS_PERCENTILE = 1.0
DS_FLOOR_M = 0.5
DS_LOW_SPEED_MPS = 2.0
DS_MIN_LOW_SAMPLES = 20


def _pooled(events: Sequence[EventSamples], name: str) -> np.ndarray:
    if not events:
        return np.zeros(0)
    return np.concatenate([np.asarray(getattr(e, name), dtype=float) for e in events])


def estimate_ds(events: Sequence[EventSamples], estimator: DsEstimator = DS_ESTIMATOR) -> float:
    """The human's standstill gap d_s [m] from the demonstrations (module docstring)."""
    if estimator == "table-i":
        return DEFAULT_STANDSTILL_GAP_M
    if estimator != "percentile":
        raise ValueError(f"unknown d_s estimator {estimator!r}")
    gaps, speeds = _pooled(events, "gap_m"), _pooled(events, "speed_mps")
    ok = np.isfinite(gaps) & np.isfinite(speeds)
    if not ok.any():
        raise ValueError("cannot estimate d_s: the events have no finite gaps")
    if np.count_nonzero(ok & (speeds < DS_LOW_SPEED_MPS)) < DS_MIN_LOW_SAMPLES:
        return DEFAULT_STANDSTILL_GAP_M
    return max(float(np.percentile(gaps[ok], DS_PERCENTILE)), DS_FLOOR_M)


def estimate_tau(events: Sequence[EventSamples], ds_m: float,
                 estimator: TauEstimator = TAU_ESTIMATOR) -> float:
    """tau_H [s] from the demonstrations for a given d_s (module docstring)."""
    if estimator == "percentile":
        return estimate_tau_h(events)
    if estimator != "median-line":
        raise ValueError(f"unknown tau_H estimator {estimator!r}")
    gaps, speeds = _pooled(events, "gap_m"), _pooled(events, "speed_mps")
    ok = np.isfinite(gaps) & np.isfinite(speeds)
    for threshold in (TAU_MIN_SPEED_MPS, 1.0):
        keep = ok & (speeds >= threshold)
        if np.any(keep):
            return max(float(np.median((gaps[keep] - ds_m) / speeds[keep])), TAU_FLOOR_S)
    raise ValueError("cannot estimate tau_H: no sample has a speed of at least 1 m/s")


@dataclass(frozen=True)
class HumanFitOptions:
    """The whole recipe: pins (None: estimate), the estimators, the likelihood's options, the
    replay settings the human is fitted and validated with, and the trajectory stage
    (None: the pure max-entropy fit)."""

    tau_h_s: float | None = None
    ds_m: float | None = None
    ds_estimator: DsEstimator = DS_ESTIMATOR
    tau_estimator: TauEstimator = TAU_ESTIMATOR
    fit: FitOptions = field(default_factory=FitOptions)
    replay: ReplayOptions = field(default_factory=ReplayOptions)
    refine: RefineOptions | None = None
    constraint_windows: ConstraintWindows = "keep"
    method: FitMethod = "maxent"
    trajectory: TrajectoryFitOptions = field(default_factory=TrajectoryFitOptions)
    one_step: OneStepFitOptions = field(default_factory=OneStepFitOptions)

    def __post_init__(self) -> None:
        if self.method not in FIT_METHODS:
            raise ValueError(f"HumanFitOptions.method must be one of {', '.join(FIT_METHODS)},"
                             f" got {self.method!r}")
        if self.method == "trajectory" and self.replay.preview != "perfect":
            raise ValueError("the trajectory fit replays with the perfect preview only")
        if self.method == "one-step" and self.replay.separate_desired_speed:
            raise ValueError("the one-step fit has the paper's structure only (the desired "
                             "speed is the bound): speed_bound leader-max, no "
                             "desired_speed_scale")
        if self.method != "maxent" and self.refine is not None:
            raise ValueError("--refine is the max-entropy fit's Nelder-Mead stage; the "
                             f"{self.method} method replaces it")
        for name in ("tau_h_s", "ds_m"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"HumanFitOptions.{name} must be a positive number, got "
                                 f"{value!r}")

    def as_dict(self) -> dict[str, Any]:
        return {"tau_h_s_pinned": self.tau_h_s, "ds_m_pinned": self.ds_m,
                "ds_estimator": self.ds_estimator, "tau_estimator": self.tau_estimator,
                "replay": self.replay.as_dict(), "constraint_windows": self.constraint_windows,
                "refine": None if self.refine is None else self.refine.as_dict(),
                **({} if self.method == "maxent" else {
                    "method": self.method,
                    self.method.replace("-", "_"): (self.trajectory if self.method ==
                                                    "trajectory" else self.one_step).as_dict()})}


@dataclass(frozen=True)
class HumanFit:
    """A fitted human: the IRL stage (``irl``, at ``irl_tau_h_s`` / ``irl_ds_m``) and, when
    asked, the trajectory stage (``refined``). ``weights``, ``tau_h_s`` and ``ds_m`` are the
    final model (the refined one where there is one)."""

    irl: FitResult
    irl_ds_m: float
    ds_estimated: bool
    tau_estimated: bool
    refined: RefineResult | None
    options: HumanFitOptions
    # Total Laplace log-likelihood of the training windows under the final model (the IRL
    # optimum's for the pure fit; lower for a refined model, which trades it for replay error).
    log_likelihood: float = float("nan")
    # the second stage of --method trajectory / one-step (None for maxent)
    stage: TrajectoryFitResult | OneStepFitResult | None = None

    @property
    def final(self) -> RefineResult | TrajectoryFitResult | OneStepFitResult | None:
        """The stage the final model comes from (None: the IRL stage)."""
        return self.stage if self.stage is not None else self.refined

    @property
    def weights(self) -> HumanWeights:
        return self.final.weights if self.final is not None else self.irl.weights

    @property
    def tau_h_s(self) -> float:
        return self.final.tau_h_s if self.final is not None else self.irl.tau_h_s

    @property
    def ds_m(self) -> float:
        return self.final.ds_m if self.final is not None else self.irl_ds_m

    @property
    def replay(self) -> ReplayOptions:
        """The final model's replay settings (a fitted bound factor and desired speed ratio
        included)."""
        out = self.options.replay
        if self.stage is None:
            return out
        if self.stage.speed_limit_scale != 1.0:
            out = replace(out, speed_limit_scale=out.speed_limit_scale
                          * self.stage.speed_limit_scale)
        if isinstance(self.stage, TrajectoryFitResult) and \
                self.stage.desired_speed_scale is not None:
            out = replace(out, desired_speed_scale=self.stage.desired_speed_scale)
        return out

    @property
    def fit_time_s(self) -> float:
        return self.irl.fit_time_s + (self.refined.refine_time_s if self.refined else 0.0) \
            + (self.stage.fit_time_s if self.stage else 0.0)


def active_windows(windows: WindowSet, ds_m: float, *,
                   model: LongitudinalModel | None = None,
                   speed_bound: np.ndarray | None = None) -> np.ndarray:
    """(W,) True where a demonstrated state at k = 1..N is within ``ACTIVE_TOL`` of a bound
    of eq. 19 (d_H >= d_s, 0 <= v_H <= v_max); v_max per window is ``speed_bound`` (W,), or
    the windows' v_L (the paper's structure) where it is None."""
    model = model if model is not None else LongitudinalModel()
    n = model.horizon
    flat = windows.x0 @ model.Phi.T + windows.u @ model.Gamma.T \
        + windows.lead_speed[:, :n] @ model.Lam.T
    states = flat.reshape(-1, n, 3)
    gap, speed = states[:, :, 0], states[:, :, 1]
    near = (gap <= ds_m + ACTIVE_TOL) | (speed <= ACTIVE_TOL) \
        | (speed >= (windows.speed_limit if speed_bound is None else speed_bound)[:, None]
           - ACTIVE_TOL)
    return np.asarray(np.any(near, axis=1))


def fit_human(train: Sequence[EventSamples], options: HumanFitOptions | None = None
              ) -> HumanFit:
    """d_s, tau_H, the IRL weights and (optionally) the trajectory stage on ``train``."""
    options = options if options is not None else HumanFitOptions()
    t0 = time.perf_counter()
    # the windows' v_L is f_ds's desired speed (the bound too in the paper's structure)
    scaled = options.replay.desired_speed_events(train)
    ds = options.ds_m if options.ds_m is not None else estimate_ds(train, options.ds_estimator)
    tau = options.tau_h_s if options.tau_h_s is not None else \
        estimate_tau(train, ds, options.tau_estimator)
    windows = windows_from_events(scaled)
    if options.constraint_windows == "drop-active":
        bound = None if not options.replay.separate_desired_speed else windows_from_events(
            [replace(e, speed_limit_mps=np.full(len(e), options.replay.speeds(e)[0]))
             for e in train]).speed_limit      # the same windows, their v_max
        windows = windows.subset(~active_windows(windows, ds, speed_bound=bound))
        if windows.n_windows == 0:
            raise ValueError("every window touches a constraint: nothing left to fit")
    irl = fit_weights(windows, tau, options=replace(options.fit, standstill_gap_m=ds))
    # fit_time_s covers the estimates and the window cutting, not only the optimizer.
    irl = replace(irl, fit_time_s=time.perf_counter() - t0)
    refined = None
    if options.refine is not None:
        refine_opts = replace(options.refine, replay=options.replay,
                              fit_tau_h=options.refine.fit_tau_h and options.tau_h_s is None,
                              fit_ds=options.refine.fit_ds and options.ds_m is None)
        refined = refine_human(train, irl.weights, tau, ds, options=refine_opts)
    stage: TrajectoryFitResult | OneStepFitResult | None = None
    if options.method == "trajectory":
        stage = fit_trajectory(train, irl.weights, tau, ds, options=replace(
            options.trajectory, fit_tau_h=options.trajectory.fit_tau_h and options.tau_h_s
            is None, fit_ds=options.trajectory.fit_ds and options.ds_m is None),
            replay=options.replay)
    elif options.method == "one-step":
        stage = fit_one_step_offline(scaled, irl.weights, tau, ds, options=replace(
            options.one_step, fit_tau_h=options.one_step.fit_tau_h and options.tau_h_s
            is None, fit_ds=options.one_step.fit_ds and options.ds_m is None))
    log_lik = irl.log_likelihood
    final = stage if stage is not None else refined
    if final is not None:
        log_lik = windows.n_windows * mean_log_likelihood(
            windows, final.weights, final.tau_h_s, standstill_gap_m=final.ds_m,
            abs_smoothing_m=options.fit.abs_smoothing_m)
    return HumanFit(irl=irl, irl_ds_m=ds, ds_estimated=options.ds_m is None,
                    tau_estimated=options.tau_h_s is None, refined=refined, options=options,
                    log_likelihood=log_lik, stage=stage)


def validate_human(fit: HumanFit, train: Sequence[EventSamples],
                   test: Sequence[EventSamples], *, idm: IDMCalibration | None = None,
                   executor: MapExecutor | None = None,
                   stage: Literal["final", "irl"] = "final") -> ValidationReport:
    """Held-out figures of the fitted human (its final model, or its IRL stage); the replays
    run on ``executor`` (None: in this process)."""
    if stage == "irl":
        weights, tau, ds = fit.irl.weights, fit.irl.tau_h_s, fit.irl_ds_m
    else:
        weights, tau, ds = fit.weights, fit.tau_h_s, fit.ds_m
    return validate(weights, tau, train, test, standstill_gap_m=ds,
                    options=fit.options.replay if stage == "irl" else fit.replay, idm=idm,
                    executor=executor,
                    abs_smoothing_m=fit.options.fit.abs_smoothing_m)


@dataclass(frozen=True)
class CrossValidation:
    """K-fold figures: per fold the held-out report (human vs the fold's calibrated IDM), and
    the mean and spread (sample standard deviation) of the spacing-RMSE ratio IRL / IDM; what
    the folds keep together (``irl.folds``) and over how many drivers."""

    k: int
    folds: tuple[ValidationReport, ...]
    fit_times_s: tuple[float, ...]
    fold_event_ids: tuple[tuple[int, ...], ...]
    fold_by: FoldBy = "event"
    n_drivers: int | None = None

    @property
    def ratios(self) -> np.ndarray:
        return np.array([f.ratio for f in self.folds])

    def pooled(self) -> dict[str, float]:
        """Spacing / speed RMSE over all held-out samples of all folds, and the share of
        events where the human is better."""
        out: dict[str, float] = {}
        for name in ("irl", "idm"):
            sq_s = sum(getattr(f, f"pooled_{name}").spacing_rmse_m ** 2
                       * getattr(f, f"pooled_{name}").n_samples for f in self.folds)
            sq_v = sum(getattr(f, f"pooled_{name}").speed_rmse_mps ** 2
                       * getattr(f, f"pooled_{name}").n_samples for f in self.folds)
            n = sum(getattr(f, f"pooled_{name}").n_samples for f in self.folds)
            out[f"{name}_spacing_rmse_m"] = math.sqrt(sq_s / n)
            out[f"{name}_speed_rmse_mps"] = math.sqrt(sq_v / n)
        events = [e for f in self.folds for e in f.per_event]
        out["share_events_irl_better"] = float(np.mean(
            [e["irl"]["spacing_rmse_m"] < e["idm"]["spacing_rmse_m"] for e in events]))
        out["ratio_pooled"] = out["irl_spacing_rmse_m"] / out["idm_spacing_rmse_m"]
        return out

    def as_dict(self) -> dict[str, Any]:
        r = self.ratios
        return {
            "k": self.k, "fold_by": self.fold_by, "n_drivers": self.n_drivers,
            "ratio_mean": float(np.mean(r)),
            "ratio_std": float(np.std(r, ddof=1)) if r.size > 1 else 0.0,
            "ratio_min": float(np.min(r)), "ratio_max": float(np.max(r)),
            "pooled": self.pooled(),
            "n_collisions": sum(f.n_collisions for f in self.folds),
            "folds": [{"fold": i, "n_events": f.n_events, "ratio": f.ratio,
                       "share_events_irl_better": f.share_better,
                       "irl": f.pooled_irl.as_dict(), "idm": f.pooled_idm.as_dict(),
                       "n_collisions": f.n_collisions, "fit_time_s": t,
                       "event_ids": list(ids)}
                      for i, (f, t, ids) in enumerate(zip(self.folds, self.fit_times_s,
                                                          self.fold_event_ids, strict=True))],
        }


def fold_of(event_ids: Sequence[int], k: int) -> list[int]:
    """Fold index of each event: position in event_id order modulo k (deterministic)."""
    order = np.argsort(np.asarray(event_ids), kind="stable")
    fold = np.empty(len(event_ids), dtype=int)
    fold[order] = np.arange(len(event_ids)) % k
    return fold.tolist()


def cross_validate(events: Sequence[EventSamples], k: int,
                   options: HumanFitOptions | None = None, *,
                   executor: MapExecutor | None = None,
                   drivers: Sequence[str] | None = None) -> CrossValidation:
    """K-fold CV: for each fold, fit the human (and calibrate the IDM, on the replayed steps
    where ``options.replay.max_steps`` caps them) on the other folds and replay both on the
    fold (the human's replays on ``executor``). Folds keep each driver's events together
    (``drivers``: each event's driver, None: one driver per event; ``irl.folds``)."""
    if not isinstance(k, int) or k < 2:
        raise ValueError(f"K-fold cross-validation needs K >= 2, got {k!r}")
    if len(events) < k:
        raise ValueError(f"{k}-fold cross-validation needs at least {k} events, got "
                         f"{len(events)}")
    options = options if options is not None else HumanFitOptions()
    folds = driver_folds([e.event_id for e in events], drivers, k)
    fold, cap = folds.fold, options.replay.max_steps
    reports, times, ids = [], [], []
    for i in range(k):
        test = [e for e, f in zip(events, fold, strict=True) if f == i]
        train = [e for e, f in zip(events, fold, strict=True) if f != i]
        fit = fit_human(train, options)
        idm = calibrate_idm(train if cap is None else [e.head(cap + 1) for e in train])
        reports.append(validate_human(fit, train, test, idm=idm, executor=executor))
        times.append(fit.fit_time_s)
        ids.append(tuple(e.event_id for e in test))
    return CrossValidation(k=k, folds=tuple(reports), fit_times_s=tuple(times),
                           fold_event_ids=tuple(ids), fold_by=folds.fold_by,
                           n_drivers=folds.n_drivers)
