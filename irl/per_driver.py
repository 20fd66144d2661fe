"""Per-driver fits (issue 28, "drivers differ"): each event's driver is fitted on the event's
FIRST half and scored on its SECOND half, replayed from the recorded state at the half behind
the recorded leader, next to an IDM calibrated on the same first half (Punzo et al. 2021's
per-driver setting) and the pooled models (the human recipe and the IDM fitted on all the
first halves together).

A driver's human is the pooled fit's with theta = (log w_ds, log w_rs, log w_rd, log tau_H,
d_s, log f) refitted, w_a kept at the pooled fit's (the scale: the QP's minimiser does not
change when every weight is scaled); f is a factor on the driver's speed: on the bound in the
paper's structure (where the bound is also the desired speed), on the desired speed where the
two are apart (``ReplayOptions.separate_desired_speed``). The objective is the spacing error of
the first half's replay (``irl.sensitivity``'s exact Jacobian, ``least_squares`` from the
pooled fit):

- ``alone``: the first half's spacing MSE;
- ``map``: MSE / sigma_e^2 + sum_j ((theta_j - theta_pooled_j) / sd_j)^2, a Gaussian prior at
  the pooled fit (sd ``prior_log_sd`` on the logs, ``prior_ds_sd_m`` on d_s). sigma_e is the
  pooled model's spacing RMSE over all first halves (fitted samples), so one event's first half
  weighs as one observation of its mean square error: the replay errors of one event are too
  correlated for its samples to count as independent.

Cost control: ``fit_steps`` caps the first-half samples fitted (human and IDM alike),
``eval_steps`` the second-half steps replayed; the drivers run on the caller's executor.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
from scipy.optimize import least_squares

from ..controllers.params import HumanParams, HumanWeights, IDMParams
from .demos import EventSamples
from .error_figures import ErrorFigures, error_figures
from .idm_calibration import calibrate_idm, simulate_idm
from .refine import DS_BOUNDS_M, LOG_RATIO_BOUNDS, TAU_BOUNDS_S
from .replay import MapExecutor, ReplayOptions, replay_human
from .sensitivity import replay_sensitivity
from .trajectory_fit import DESIRED_SCALE_BOUNDS

MODELS = ("pooled", "alone", "map", "idm", "pooled_idm")
Stage = Literal["alone", "map"]


@dataclass(frozen=True)
class PerDriverOptions:
    """Budget and prior of the per-driver fits (module docstring): first-half samples fitted
    (None: all), second-half steps replayed (None: all), residual evaluations of each
    least-squares fit, the prior's sd on log w, log tau_H, log f [-] and on d_s [m]."""

    fit_steps: int | None = 250
    eval_steps: int | None = None
    max_nfev: int = 6
    prior_log_sd: float = 1.0
    prior_ds_sd_m: float = 1.0

    def __post_init__(self) -> None:
        for name in ("fit_steps", "eval_steps", "max_nfev"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value < 1) or \
                    (value is None and name == "max_nfev"):
                raise ValueError(f"PerDriverOptions.{name} must be a positive int, got "
                                 f"{value!r}")
        for name in ("prior_log_sd", "prior_ds_sd_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"PerDriverOptions.{name} must be a positive number, got "
                                 f"{value!r}")

    def as_dict(self) -> dict[str, Any]:
        return {"fit_steps": self.fit_steps, "eval_steps": self.eval_steps,
                "max_nfev": self.max_nfev, "prior_log_sd": self.prior_log_sd,
                "prior_ds_sd_m": self.prior_ds_sd_m}


@dataclass(frozen=True)
class PooledHuman:
    """The pooled fit a driver's fit starts from (and, for ``map``, is shrunk to): its weights,
    tau_H [s], d_s [m] and replay (preview ``perfect``: the exact Jacobian's)."""

    weights: HumanWeights
    tau_h_s: float
    ds_m: float
    replay: ReplayOptions

    def __post_init__(self) -> None:
        if self.replay.preview != "perfect":
            raise ValueError("the per-driver fits replay with the perfect preview only")

    @property
    def theta(self) -> np.ndarray:
        return np.r_[np.log(self.weights.as_array()[1:]), math.log(self.tau_h_s), self.ds_m, 0.0]


@dataclass(frozen=True)
class DriverParams:
    """One driver's human: weights, tau_H [s], d_s [m], the factor f on its speed [-]."""

    weights: HumanWeights
    tau_h_s: float
    ds_m: float
    speed_factor: float

    def as_dict(self) -> dict[str, Any]:
        return {"weights": self.weights.as_dict(), "tau_h_s": self.tau_h_s, "ds_m": self.ds_m,
                "speed_factor": self.speed_factor}


@dataclass(frozen=True)
class DriverFit:
    """One event: its driver's fits on the first half and every model's second-half figures
    (``MODELS``) with its minimum replayed gap [m]."""

    event_id: int
    driver: str
    n_fit_samples: int
    alone: DriverParams
    map: DriverParams
    idm: IDMParams
    second_half: dict[str, ErrorFigures]
    min_gap_m: dict[str, float]
    fit_time_s: float

    def as_dict(self) -> dict[str, Any]:
        return {"event_id": self.event_id, "driver": self.driver,
                "n_fit_samples": self.n_fit_samples, "alone": self.alone.as_dict(),
                "map": self.map.as_dict(), "idm": {k: float(v) for k, v in
                                                    self.idm.__dict__.items()},
                "second_half": {m: {**f.as_dict(), "min_gap_m": self.min_gap_m[m]}
                                for m, f in self.second_half.items()},
                "fit_time_s": self.fit_time_s}


def split_halves(event: EventSamples) -> tuple[EventSamples, EventSamples]:
    """The event's first half (samples 0 .. n//2 - 1) and second half (n//2 .. n-1)."""
    half = len(event) // 2
    if half < 2:
        raise ValueError(f"event {event.event_id}: {len(event)} samples are too few to halve")
    names = ("t_s", "gap_m", "speed_mps", "accel_mps2", "lead_speed_mps", "speed_limit_mps")
    return event.head(half), replace(event, **{n: getattr(event, n)[half:] for n in names})


def driver_replay(pooled: PooledHuman, factor: float) -> ReplayOptions:
    """The pooled replay with the driver's factor on its speed (module docstring)."""
    r = pooled.replay
    if r.separate_desired_speed:
        return replace(r, desired_speed_scale=(r.desired_speed_scale or 1.0) * factor)
    return replace(r, speed_limit_scale=r.speed_limit_scale * factor)


def _params(pooled: PooledHuman, theta: np.ndarray) -> DriverParams:
    w = HumanWeights.from_array(np.r_[pooled.weights.acceleration, np.exp(theta[:3])])
    return DriverParams(weights=w, tau_h_s=float(math.exp(theta[3])), ds_m=float(theta[4]),
                        speed_factor=float(math.exp(theta[5])))


def _bounds(pooled: PooledHuman) -> tuple[np.ndarray, np.ndarray]:
    log_wa = math.log(pooled.weights.acceleration)
    lo = np.r_[np.full(3, log_wa + LOG_RATIO_BOUNDS[0]), math.log(TAU_BOUNDS_S[0]),
               DS_BOUNDS_M[0], math.log(DESIRED_SCALE_BOUNDS[0])]
    hi = np.r_[np.full(3, log_wa + LOG_RATIO_BOUNDS[1]), math.log(TAU_BOUNDS_S[1]),
               DS_BOUNDS_M[1], math.log(DESIRED_SCALE_BOUNDS[1])]
    return lo, hi


def _residuals(first: EventSamples, pooled: PooledHuman, theta: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Spacing error of the first half's replay at theta [m] and its Jacobian (n, 6)."""
    p = _params(pooled, theta)
    replay = driver_replay(pooled, p.speed_factor)
    bound, desired = replay.speeds(first)
    run = replay_sensitivity(first, HumanParams(
        weights=p.weights, tau_h_s=p.tau_h_s, standstill_gap_m=p.ds_m,
        speed_limit_mps=bound, desired_speed_mps=desired))
    d = run.dgap
    w = p.weights.as_array()
    # d/d log f: the bound's column in the paper's structure, the desired speed's otherwise
    speed_col = d[:, 7] * desired if desired is not None else d[:, 6] * bound
    jac = np.column_stack([d[:, 1:4] * w[1:], d[:, 4] * p.tau_h_s, d[:, 5], speed_col])
    r = run.gap_m - np.asarray(first.gap_m, dtype=float)[:run.gap_m.size]
    bad = ~np.isfinite(r)
    r[bad] = 1e3
    jac[~np.isfinite(jac)] = 0.0
    return r, jac


def fit_driver(first: EventSamples, pooled: PooledHuman, options: PerDriverOptions,
               stage: Stage, sigma_m: float = 1.0) -> tuple[DriverParams, float, float]:
    """One driver's theta on ``first`` (capped at ``options.fit_steps``) from the pooled fit:
    (the fit, the start's spacing MSE [m^2], the result's), never worse than the start on the
    stage's objective (module docstring; ``sigma_m`` is sigma_e)."""
    fit = first if options.fit_steps is None else first.head(options.fit_steps + 1)
    mu = pooled.theta
    lo, hi = _bounds(pooled)
    x0 = np.clip(mu, lo + 1e-9, hi - 1e-9)
    sd = np.r_[np.full(4, options.prior_log_sd), options.prior_ds_sd_m, options.prior_log_sd]
    cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def evaluate(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = np.asarray(x, dtype=float).tobytes()
        if key not in cache:
            r, j = _residuals(fit, pooled, x)
            norm = 1.0 / math.sqrt(r.size) / (sigma_m if stage == "map" else 1.0)
            r, j = r * norm, j * norm
            if stage == "map":
                r = np.r_[r, (x - mu) / sd]
                j = np.vstack([j, np.diag(1.0 / sd)])
            cache[key] = (r, j)
        return cache[key]

    def mse(x: np.ndarray) -> float:
        r = evaluate(x)[0]
        r = r[:-6] if stage == "map" else r
        scale = sigma_m if stage == "map" else 1.0
        return float(r @ r) * scale ** 2

    r0 = evaluate(x0)[0]
    res = least_squares(lambda x: evaluate(x)[0], x0, jac=lambda x: evaluate(x)[1],
                        bounds=(lo, hi), method="trf", x_scale="jac",
                        max_nfev=options.max_nfev)
    x = np.asarray(res.x, dtype=float)
    r1 = evaluate(x)[0]
    if not float(r1 @ r1) <= float(r0 @ r0):
        x = x0
    return _params(pooled, x), mse(x0), mse(x)


@dataclass(frozen=True)
class _Job:
    event: EventSamples
    driver: str
    pooled: PooledHuman
    pooled_idm: IDMParams
    options: PerDriverOptions
    sigma_m: float = 1.0
    alone: DriverParams | None = None
    idm: IDMParams | None = None


def _alone(job: _Job) -> tuple[DriverParams, float, IDMParams, float]:
    """Map 1: the driver's fit alone and its IDM; the pooled model's first-half MSE."""
    t0 = time.perf_counter()
    first, _ = split_halves(job.event)
    params, start_mse, _ = fit_driver(first, job.pooled, job.options, "alone")
    steps = job.options.fit_steps
    idm = calibrate_idm([first if steps is None else first.head(steps + 1)]).params
    return params, start_mse, idm, time.perf_counter() - t0


def _map_and_score(job: _Job) -> DriverFit:
    """Map 2: the driver's MAP fit, then every model on the second half."""
    if job.alone is None or job.idm is None:
        raise ValueError("the MAP stage needs the driver's fit alone and its IDM")
    t0 = time.perf_counter()
    first, second = split_halves(job.event)
    map_params, _, _ = fit_driver(first, job.pooled, job.options, "map", job.sigma_m)
    cap = job.options.eval_steps
    second = second if cap is None else second.head(cap + 1)
    runs = {"pooled": replay_human(second, job.pooled.weights, job.pooled.tau_h_s,
                                   standstill_gap_m=job.pooled.ds_m,
                                   options=job.pooled.replay)}
    for name, p in (("alone", job.alone), ("map", map_params)):
        runs[name] = replay_human(second, p.weights, p.tau_h_s, standstill_gap_m=p.ds_m,
                                  options=driver_replay(job.pooled, p.speed_factor))
    runs["idm"] = simulate_idm(job.idm, [second])[0]
    runs["pooled_idm"] = simulate_idm(job.pooled_idm, [second])[0]
    gap, speed = np.asarray(second.gap_m, float), np.asarray(second.speed_mps, float)
    figures = {m: error_figures(r.gap_m, gap[:r.gap_m.size], r.speed_mps,
                                speed[:r.gap_m.size]) for m, r in runs.items()}
    fit_n = len(first) if job.options.fit_steps is None else \
        min(len(first), job.options.fit_steps + 1)
    return DriverFit(event_id=int(job.event.event_id), driver=job.driver, n_fit_samples=fit_n,
                     alone=job.alone, map=map_params, idm=job.idm, second_half=figures,
                     min_gap_m={m: r.min_gap_m for m, r in runs.items()},
                     fit_time_s=time.perf_counter() - t0)


def per_driver_fits(events: Sequence[EventSamples], drivers: Sequence[str],
                    pooled: PooledHuman, pooled_idm: IDMParams,
                    options: PerDriverOptions | None = None, *,
                    executor: MapExecutor | None = None) -> tuple[tuple[DriverFit, ...], float]:
    """Every event's driver fitted on its first half and scored on its second (module
    docstring), on ``executor`` (None: in this process): the fits in the events' order and
    sigma_e [m], the pooled model's first-half spacing RMSE."""
    options = options if options is not None else PerDriverOptions()
    if not events or len(drivers) != len(events):
        raise ValueError("per_driver_fits needs events and one driver per event")
    run = executor.map if executor is not None else map
    jobs = [_Job(e, d, pooled, pooled_idm, options) for e, d in zip(events, drivers,
                                                                     strict=True)]
    first = list(run(_alone, jobs))
    n = [min(len(e) // 2, (options.fit_steps or len(e)) + 1) for e in events]
    sigma = math.sqrt(sum(m * f[1] for m, f in zip(n, first, strict=True)) / sum(n))
    jobs = [replace(j, sigma_m=max(sigma, 1e-3), alone=f[0], idm=f[2])
            for j, f in zip(jobs, first, strict=True)]
    fits = list(run(_map_and_score, jobs))
    return tuple(replace(f, fit_time_s=f.fit_time_s + a[3])
                 for f, a in zip(fits, first, strict=True)), sigma

