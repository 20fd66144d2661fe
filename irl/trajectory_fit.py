"""Trajectory-level inverse optimal control of the human (``fit-irl --method trajectory``).

The max-entropy fit makes each observed 3 s window look like one optimal plan; validation
scores the spacing of a whole closed-loop replay. This fit minimises that score on the
TRAINING events: the replays (``irl.sensitivity.replay_sensitivity``, the perfect-preview
replay of ``irl.replay``) with their exact forward tangents give the residuals and their
Jacobian, and ``scipy.optimize.least_squares`` (trust-region reflective) solves

    min_theta  sum_e sum_k (gap_e,k(theta) - gap_obs_e,k)^2
                         + (speed_weight_s (speed_e,k(theta) - speed_obs_e,k))^2

(divided by the number of samples: the pooled spacing MSE when ``speed_weight_s`` is 0, the
mixed spacing-and-speed objective of the calibration literature otherwise), from the
max-entropy fit.

Normalisation (the QP's minimiser does not change when every weight is scaled): w_a is kept at
its start (the max-entropy fit's, which sets the scale the AV's social term sees) and the
other three weights (or those of ``free_weights``; the rest keep the start's) are fitted as
log w_j; theta = (log w_ds, log w_rs, log w_rd, log tau_H, d_s), with ``fit_speed_limit``
the log of a factor on each event's speed bound (in the paper's structure the bound is also
the desired speed: the leader's maximum v_L times the factor), and with
``fit_desired_speed`` the log of the desired speed's ratio to each event's v_L (f_ds's speed
apart from the bound; ``irl.replay.ReplayOptions``, whose ``speeds`` give each event's bound
and desired speed at the start). Every column of the Jacobian is exact: the desired
speed's through ``irl.sensitivity``'s ``desired_speed_mps`` tangent.

Cost control: ``max_steps`` steps of each event (from its recorded start), ``max_events``
events (evenly spread in event order; None: all), replays on a process pool of ``workers``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from ..controllers.params import HumanParams, HumanWeights
from .demos import EventSamples
from .refine import DS_BOUNDS_M, LOG_RATIO_BOUNDS, TAU_BOUNDS_S, refine_events
from .replay import ReplayOptions
from .sensitivity import ReplaySensitivity, replay_sensitivity

SCALE_BOUNDS = (0.8, 3.0)     # the factor on the speed bound when it is fitted
DESIRED_SCALE_BOUNDS = (0.5, 3.0)     # the desired speed's ratio to v_L when it is fitted
# The weights the fit may move (w_a is the scale and never moves; ``free_weights``).
FITTED_WEIGHTS: tuple[str, ...] = ("desired_speed", "relative_speed", "relative_distance")
PARAM_NAMES = ("log_w_desired_speed", "log_w_relative_speed", "log_w_relative_distance",
               "log_tau_h_s", "ds_m", "log_speed_limit_scale", "log_desired_speed_scale")


@dataclass(frozen=True)
class TrajectoryFitOptions:
    """Scope and budget of the trajectory fit (module docstring). ``max_nfev``: residual
    evaluations of least_squares (each one replay of every chosen event with tangents).
    ``free_weights``: the weights it moves (a subset of ``FITTED_WEIGHTS``; the others keep
    the max-entropy fit's values; empty: the weights are fixed and only tau_H, d_s and the
    speeds asked for are fitted)."""

    max_steps: int | None = 300
    max_events: int | None = None
    max_nfev: int = 8
    workers: int = 2
    speed_weight_s: float = 0.0
    fit_tau_h: bool = True
    fit_ds: bool = True
    fit_speed_limit: bool = False
    fit_desired_speed: bool = False
    free_weights: tuple[str, ...] = FITTED_WEIGHTS

    def __post_init__(self) -> None:
        unknown = [w for w in self.free_weights if w not in FITTED_WEIGHTS]
        if unknown or len(set(self.free_weights)) != len(self.free_weights):
            raise ValueError("TrajectoryFitOptions.free_weights must be distinct names of "
                             f"{', '.join(FITTED_WEIGHTS)}, got {self.free_weights!r}")
        for name in ("max_nfev", "workers"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"TrajectoryFitOptions.{name} must be a positive int, got "
                                 f"{value!r}")
        for name in ("max_steps", "max_events"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value < 1):
                raise ValueError(f"TrajectoryFitOptions.{name} must be a positive int or "
                                 f"None, got {value!r}")
        if not (math.isfinite(self.speed_weight_s) and self.speed_weight_s >= 0):
            raise ValueError("TrajectoryFitOptions.speed_weight_s must be >= 0, got "
                             f"{self.speed_weight_s!r}")

    def as_dict(self) -> dict[str, Any]:
        return {"max_steps": self.max_steps, "max_events": self.max_events,
                "max_nfev": self.max_nfev, "workers": self.workers,
                "speed_weight_s": self.speed_weight_s, "fit_tau_h": self.fit_tau_h,
                "fit_ds": self.fit_ds, "fit_speed_limit": self.fit_speed_limit,
                **({"fit_desired_speed": True} if self.fit_desired_speed else {}),
                **({} if self.free_weights == FITTED_WEIGHTS else
                   {"free_weights": list(self.free_weights)})}


@dataclass(frozen=True)
class TrajectoryFitResult:
    """The fitted human and the fit's own account: its objective (training replay RMSE [m],
    mixed when ``speed_weight_s`` > 0) at the start and at the result, over ``n_events``
    events and ``n_samples`` samples; steps whose derivative was not exact (taken as 0).
    ``speed_limit_scale`` multiplies the replay's speed bound; ``desired_speed_scale`` is the
    desired speed's ratio to v_L (None: the replay's, the bound in the paper's structure)."""

    weights: HumanWeights
    tau_h_s: float
    ds_m: float
    speed_limit_scale: float
    start_objective: float
    final_objective: float
    n_evaluations: int
    n_events: int
    n_samples: int
    n_inexact_steps: int
    fit_time_s: float
    event_ids: tuple[int, ...]
    message: str
    options: TrajectoryFitOptions
    desired_speed_scale: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"weights": self.weights.as_dict(), "tau_h_s": self.tau_h_s, "ds_m": self.ds_m,
                "speed_limit_scale": self.speed_limit_scale,
                **({} if self.desired_speed_scale is None else
                   {"desired_speed_scale": self.desired_speed_scale}),
                "objective": ("train replay spacing RMSE [m]" if
                              self.options.speed_weight_s == 0 else
                              f"train replay RMSE of spacing [m] and {self.options.speed_weight_s}"
                              " s x speed [m/s] (mixed)"),
                "objective_start": self.start_objective,
                "objective_final": self.final_objective,
                "n_evaluations": self.n_evaluations, "n_events": self.n_events,
                "n_samples": self.n_samples, "n_inexact_steps": self.n_inexact_steps,
                "fit_time_s": self.fit_time_s, "event_ids": list(self.event_ids),
                "message": self.message, "options": self.options.as_dict()}


_WORKER_EVENTS: list[EventSamples] = []


def _init_worker(events: list[EventSamples]) -> None:
    _WORKER_EVENTS[:] = events


def _worker(args: tuple[int, HumanParams, int | None]) -> ReplaySensitivity:
    i, params, max_steps = args
    return replay_sensitivity(_WORKER_EVENTS[i], params, max_steps=max_steps)


class _Problem:
    """Residuals and Jacobian of the chosen events for theta, one replay pass per theta.

    Per event: the replay's speed bound (``limits``, times theta's factor), v_L (``bases``,
    which the fitted desired speed's ratio multiplies) and the replay's own desired speed
    (``desired``: None is the bound, when the desired speed is not fitted)."""

    def __init__(self, events: list[EventSamples], w_a: float, x0: np.ndarray,
                 free: np.ndarray, options: TrajectoryFitOptions,
                 replay: ReplayOptions) -> None:
        self.events, self.w_a, self.x0, self.free, self.options = events, w_a, x0, free, options
        speeds = [replay.speeds(e) for e in events]
        self.limits = np.array([b for b, _ in speeds])
        self.desired = [d for _, d in speeds]
        self.bases = np.array([float(np.max(e.speed_limit_mps)) for e in events])
        self.order = sorted(range(len(events)), key=lambda i: -len(events[i]))
        self.pool: ProcessPoolExecutor | None = None
        if options.workers > 1 and len(events) > 1:
            self.pool = ProcessPoolExecutor(max_workers=min(options.workers, len(events)),
                                            initializer=_init_worker, initargs=(events,))
        steps = [len(e) if options.max_steps is None else min(len(e), options.max_steps + 1)
                 for e in events]
        self.obs_gap = [np.asarray(e.gap_m, dtype=float)[:m]
                        for e, m in zip(events, steps, strict=True)]
        self.obs_speed = [np.asarray(e.speed_mps, dtype=float)[:m]
                          for e, m in zip(events, steps, strict=True)]
        self.n_samples = int(sum(steps))
        self.cache: tuple[bytes, np.ndarray, np.ndarray, int] | None = None
        self.evaluations = 0

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()

    def full(self, x_free: np.ndarray) -> np.ndarray:
        x = self.x0.copy()
        x[self.free] = x_free
        return x

    def model(self, x_free: np.ndarray) -> tuple[HumanWeights, float, float, float, float]:
        x = self.full(x_free)
        w = HumanWeights.from_array(np.r_[self.w_a, np.exp(x[:3])])
        return w, float(math.exp(x[3])), float(x[4]), float(math.exp(x[5])), \
            float(math.exp(x[6]))

    def desired_speed(self, i: int, desired_scale: float) -> float | None:
        """Event i's desired speed [m/s] at theta's ratio (None: the bound)."""
        if self.options.fit_desired_speed:
            return float(self.bases[i] * desired_scale)
        return self.desired[i]

    def evaluate(self, x_free: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        key = np.asarray(x_free, dtype=float).tobytes()
        if self.cache is not None and self.cache[0] == key:
            return self.cache[1], self.cache[2], self.cache[3]
        self.evaluations += 1
        w, tau, ds, scale, d_scale = self.model(x_free)
        jobs = [(i, HumanParams(weights=w, tau_h_s=tau, standstill_gap_m=ds,
                                speed_limit_mps=self.limits[i] * scale,
                                desired_speed_mps=self.desired_speed(i, d_scale)),
                 self.options.max_steps) for i in self.order]
        if self.pool is None:
            _init_worker(self.events)
            done = [_worker(j) for j in jobs]
        else:
            done = list(self.pool.map(_worker, jobs))
        runs: dict[int, ReplaySensitivity] = dict(zip(self.order, done, strict=True))
        raw_scale = np.r_[w.as_array()[1:], tau, 1.0]     # chain rule to theta
        res, jac, inexact = [], [], 0
        sw = self.options.speed_weight_s
        norm = 1.0 / math.sqrt(self.n_samples)
        for i in range(len(self.events)):
            r = runs[i]
            inexact += r.n_inexact
            for value, obs, d, weight in ((r.gap_m, self.obs_gap[i], r.dgap, 1.0),
                                          (r.speed_mps, self.obs_speed[i], r.dspeed, sw)):
                if weight == 0.0:
                    continue
                res.append(weight * norm * (value - obs))
                # d/d log factor: the bound's column (in the paper's structure it moves the
                # desired speed too); d/d log ratio: the desired speed's, times v_L's ratio
                j = np.column_stack([d[:, 1:6] * raw_scale, d[:, 6] * self.limits[i] * scale,
                                     d[:, 7] * (self.bases[i] * d_scale)])
                jac.append(weight * norm * j[:, self.free])
        out_r = np.concatenate(res)
        out_j = np.vstack(jac)
        bad = ~np.isfinite(out_r)
        out_r[bad] = 1e3
        out_j[~np.isfinite(out_j)] = 0.0
        self.cache = (key, out_r, out_j, inexact)
        return out_r, out_j, inexact


def fit_trajectory(events: Sequence[EventSamples], weights: HumanWeights, tau_h_s: float,
                   ds_m: float, *, speed_limit_scale: float = 1.0,
                   options: TrajectoryFitOptions | None = None,
                   replay: ReplayOptions | None = None) -> TrajectoryFitResult:
    """Fit log w_ds, log w_rs, log w_rd (those of ``options.free_weights``), log tau_H, d_s
    (and the bound's factor, the desired speed's ratio to v_L) on the replay error of
    ``events`` (the training events) from a start, usually the max-entropy fit (module
    docstring), replayed with the speeds of ``replay`` (default ``ReplayOptions()``; its
    desired speed ratio, or 1, starts the fitted one). Never returns a model worse than the
    start on the training events."""
    options = options if options is not None else TrajectoryFitOptions()
    replay = replay if replay is not None else ReplayOptions()
    if not events:
        raise ValueError("no training events to fit the trajectories of")
    t0 = time.perf_counter()
    chosen = sorted(events, key=lambda e: e.event_id) if options.max_events is None \
        else refine_events(events, options.max_events)
    w0 = weights.as_array()
    w_a = float(w0[0])
    lo_r, hi_r = LOG_RATIO_BOUNDS
    lo = np.r_[np.full(3, math.log(w_a) + lo_r), math.log(TAU_BOUNDS_S[0]), DS_BOUNDS_M[0],
               math.log(SCALE_BOUNDS[0]), math.log(DESIRED_SCALE_BOUNDS[0])]
    hi = np.r_[np.full(3, math.log(w_a) + hi_r), math.log(TAU_BOUNDS_S[1]), DS_BOUNDS_M[1],
               math.log(SCALE_BOUNDS[1]), math.log(DESIRED_SCALE_BOUNDS[1])]
    d_start = 1.0 if replay.desired_speed_scale is None else replay.desired_speed_scale
    x0 = np.clip(np.r_[np.log(w0[1:]), math.log(tau_h_s), ds_m, math.log(speed_limit_scale),
                       math.log(d_start)], lo + 1e-9, hi - 1e-9)
    free = np.array([*(w in options.free_weights for w in FITTED_WEIGHTS), options.fit_tau_h,
                     options.fit_ds, options.fit_speed_limit, options.fit_desired_speed])
    if not free.any():
        raise ValueError("the trajectory fit has nothing to fit: no free weight, tau_H, d_s "
                         "or speed")
    problem = _Problem(chosen, w_a, x0, free, options, replay)
    try:
        r0, _, _ = problem.evaluate(x0[free])
        start = float(r0 @ r0)
        res = least_squares(lambda x: problem.evaluate(x)[0], x0[free],
                            jac=lambda x: problem.evaluate(x)[1], bounds=(lo[free], hi[free]),
                            method="trf", x_scale="jac", max_nfev=options.max_nfev)
        x_best = np.asarray(res.x, dtype=float)
        r_best, _, inexact = problem.evaluate(x_best)
        final = float(r_best @ r_best)
        message = str(res.message)
        if not final <= start:   # never worse than the start on the training events
            x_best, final = x0[free], start
            _, _, inexact = problem.evaluate(x_best)
            message += " (kept the start: the result was worse)"
    finally:
        problem.close()
    w, tau, ds, scale, d_scale = problem.model(x_best)
    return TrajectoryFitResult(
        weights=w, tau_h_s=tau, ds_m=ds, speed_limit_scale=scale,
        desired_speed_scale=d_scale if options.fit_desired_speed else None,
        start_objective=math.sqrt(start), final_objective=math.sqrt(final),
        n_evaluations=problem.evaluations, n_events=len(chosen), n_samples=problem.n_samples,
        n_inexact_steps=inexact, fit_time_s=time.perf_counter() - t0,
        event_ids=tuple(e.event_id for e in chosen), message=message, options=options)
