"""Bootstrap intervals of the fitted parameters over events (``fit-irl --bootstrap B``).

The recipe is refitted on B resamples of the training events, each drawn with replacement (as
many events as there are), and each parameter's interval is the 2.5th and 97.5th percentile
of its B refits (the percentile bootstrap). The parameters are the final model's four weights,
tau_H [s] and d_s [m], and, where the recipe's second stage fits them, the factor on the speed
bound and the desired speed's ratio to v_L. Resampling events, not windows or samples, keeps
the strong correlation within one event out of the interval's width.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .demos import EventSamples
from .human_model import HumanFit, HumanFitOptions, fit_human
from .replay import MapExecutor

PERCENTILES = (2.5, 97.5)


def fit_parameters(fit: HumanFit) -> dict[str, float]:
    """The parameters of a fitted human the bootstrap reports (module docstring)."""
    out = {f"w_{k}": float(v) for k, v in fit.weights.as_dict().items()}
    out.update(tau_h_s=float(fit.tau_h_s), ds_m=float(fit.ds_m))
    stage = fit.stage
    if stage is not None and getattr(stage.options, "fit_speed_limit", False):
        out["speed_limit_scale"] = float(fit.replay.speed_limit_scale)
    if fit.replay.desired_speed_scale is not None and stage is not None:
        out["desired_speed_scale"] = float(fit.replay.desired_speed_scale)
    return out


@dataclass(frozen=True)
class ParameterInterval:
    """One parameter: its estimate on all the events, the interval's ends, the resamples'
    median and standard deviation."""

    name: str
    estimate: float
    low: float
    high: float
    median: float
    std: float

    @property
    def degenerate(self) -> bool:
        """Every resample gave the same value (a parameter held at its bound, say)."""
        return self.low == self.high

    def as_dict(self) -> dict[str, Any]:
        return {"estimate": self.estimate, "low": self.low, "high": self.high,
                "median": self.median, "std": self.std, "degenerate": self.degenerate}


@dataclass(frozen=True)
class BootstrapResult:
    """B refits of the recipe: each parameter's interval (``PERCENTILES``), the seed, the
    events resampled and the refits' values in draw order."""

    n_resamples: int
    seed: int | None
    n_events: int
    intervals: tuple[ParameterInterval, ...]
    samples: dict[str, tuple[float, ...]]
    fit_time_s: float

    def __post_init__(self) -> None:
        if self.n_resamples < 2:
            raise ValueError("BootstrapResult needs at least 2 resamples")

    def interval(self, name: str) -> ParameterInterval:
        return next(i for i in self.intervals if i.name == name)

    def as_dict(self) -> dict[str, Any]:
        return {"n_resamples": self.n_resamples, "seed": self.seed,
                "n_events": self.n_events, "percentiles": list(PERCENTILES),
                "resampled": "events, with replacement",
                "parameters": {i.name: i.as_dict() for i in self.intervals},
                "samples": {k: list(v) for k, v in self.samples.items()},
                "fit_time_s": self.fit_time_s}


@dataclass(frozen=True)
class _Refit:
    events: tuple[EventSamples, ...]
    recipe: HumanFitOptions


def _refit(job: _Refit) -> dict[str, float]:
    return fit_parameters(fit_human(list(job.events), job.recipe))


def bootstrap_fit(events: Sequence[EventSamples], recipe: HumanFitOptions, n_resamples: int,
                  rng: np.random.Generator, *, estimate: HumanFit | None = None,
                  executor: MapExecutor | None = None, seed: int | None = None
                  ) -> BootstrapResult:
    """Refit ``recipe`` on ``n_resamples`` resamples of ``events`` drawn by ``rng`` (module
    docstring), on ``executor`` (None: in this process); ``estimate`` is the fit on all the
    events (fitted here when None); ``seed`` is recorded only."""
    if not isinstance(n_resamples, int) or n_resamples < 2:
        raise ValueError(f"the bootstrap needs at least 2 resamples, got {n_resamples!r}")
    if len(events) < 2:
        raise ValueError(f"the bootstrap resamples events: it needs at least 2, got "
                         f"{len(events)}")
    t0 = time.perf_counter()
    full = fit_parameters(estimate if estimate is not None else fit_human(events, recipe))
    draws = [rng.integers(0, len(events), size=len(events)) for _ in range(n_resamples)]
    jobs = [_Refit(tuple(events[int(i)] for i in d), recipe) for d in draws]
    done = list((executor.map if executor is not None else map)(_refit, jobs))
    samples = {k: tuple(r[k] for r in done) for k in full}
    intervals = []
    for name, value in full.items():
        x = np.asarray(samples[name])
        low, high = np.percentile(x, PERCENTILES)
        intervals.append(ParameterInterval(name=name, estimate=value, low=float(low),
                                           high=float(high), median=float(np.median(x)),
                                           std=float(np.std(x, ddof=1))))
    return BootstrapResult(n_resamples=n_resamples, seed=seed, n_events=len(events),
                           intervals=tuple(intervals), samples=samples,
                           fit_time_s=time.perf_counter() - t0)
