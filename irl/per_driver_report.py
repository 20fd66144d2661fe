"""The per-driver study (``fit-irl --per-driver``, bench/irl.py): the pooled models fitted on
every event's first half, each driver's fits (``irl.per_driver``), and the second-half figures
of each human model next to its like: the per-driver human against the per-driver IDM, the
pooled human against the pooled IDM.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..controllers.params import IDMParams
from .demos import EventSamples
from .error_figures import ErrorFigures
from .human_model import HumanFitOptions, fit_human
from .idm_calibration import calibrate_idm
from .per_driver import (
    MODELS,
    DriverFit,
    PerDriverOptions,
    PooledHuman,
    per_driver_fits,
    split_halves,
)
from .replay import MapExecutor

# Each human model against its like: per-driver human against per-driver IDM, pooled against
# pooled.
AGAINST = {"alone": "idm", "map": "idm", "pooled": "pooled_idm"}


@dataclass(frozen=True)
class PerDriverReport:
    """The per-driver study: every event's ``DriverFit``, the pooled models, sigma_e [m], the
    options and the times [s] (the pooled fits', the drivers', both wall)."""

    fits: tuple[DriverFit, ...]
    pooled: PooledHuman
    pooled_idm: IDMParams
    sigma_m: float
    options: PerDriverOptions
    pooled_fit_time_s: float
    drivers_time_s: float
    pooled_method: str = "maxent"

    def __post_init__(self) -> None:
        if not self.fits:
            raise ValueError("PerDriverReport needs at least one driver's fit")

    def figures(self, model: str) -> ErrorFigures:
        """``model``'s figures pooled over every event's second-half samples."""
        parts = [f.second_half[model] for f in self.fits]
        n = np.array([p.n_samples for p in parts], dtype=float)
        spacing = np.array([p.spacing_rmse_m for p in parts])
        obs_ms = (spacing / np.array([p.nrmse for p in parts])) ** 2
        rmse = float(np.sqrt(n @ spacing ** 2 / n.sum()))
        speed = float(np.sqrt(n @ np.array([p.speed_rmse_mps for p in parts]) ** 2 / n.sum()))
        return ErrorFigures(spacing_rmse_m=rmse, speed_rmse_mps=speed,
                            nrmse=rmse / float(np.sqrt(n @ obs_ms / n.sum())),
                            n_samples=int(n.sum()))

    def ratio(self, model: str) -> float:
        """Pooled second-half spacing RMSE of ``model`` over its like's (``AGAINST``)."""
        return self.figures(model).spacing_rmse_m / self.figures(AGAINST[model]).spacing_rmse_m

    def share_better(self, model: str) -> float:
        """Share of events where ``model`` has the lower second-half spacing RMSE."""
        return float(np.mean([f.second_half[model].spacing_rmse_m
                              < f.second_half[AGAINST[model]].spacing_rmse_m
                              for f in self.fits]))

    def n_collisions(self, model: str) -> int:
        return sum(f.min_gap_m[model] <= 0.0 for f in self.fits)

    def as_dict(self) -> dict[str, Any]:
        models = {}
        for m in MODELS:
            row: dict[str, Any] = {**self.figures(m).as_dict(),
                                   "n_collisions": self.n_collisions(m),
                                   "ratio_to_pooled_idm": self.figures(m).spacing_rmse_m
                                   / self.figures("pooled_idm").spacing_rmse_m}
            if m in AGAINST:
                per = [f.second_half[m].spacing_rmse_m
                       / f.second_half[AGAINST[m]].spacing_rmse_m for f in self.fits]
                row.update(against=AGAINST[m], ratio_spacing_rmse=self.ratio(m),
                           share_events_better=self.share_better(m),
                           median_event_ratio=float(np.median(per)))
            models[m] = row
        p = self.pooled
        return {"n_events": len(self.fits), "n_drivers": len({f.driver for f in self.fits}),
                "models": models, "sigma_e_m": self.sigma_m,
                "pooled_fit": {"method": self.pooled_method, "weights": p.weights.as_dict(),
                               "tau_h_s": p.tau_h_s, "ds_m": p.ds_m,
                               "replay": p.replay.as_dict()},
                "pooled_idm": {k: float(v) for k, v in self.pooled_idm.__dict__.items()},
                "options": self.options.as_dict(),
                "pooled_fit_time_s": self.pooled_fit_time_s,
                "drivers_time_s": self.drivers_time_s,
                "per_event": [f.as_dict() for f in self.fits]}


def per_driver_study(events: Sequence[EventSamples], drivers: Sequence[str],
                     recipe: HumanFitOptions | None = None,
                     options: PerDriverOptions | None = None, *,
                     executor: MapExecutor | None = None) -> PerDriverReport:
    """Fit the pooled human (``recipe``) and the pooled IDM on every event's first half
    (capped at ``options.fit_steps`` for the IDM, as for the drivers), then each driver
    (``per_driver_fits``) and score every model on the second halves."""
    recipe = recipe if recipe is not None else HumanFitOptions()
    options = options if options is not None else PerDriverOptions()
    if recipe.replay.preview != "perfect":
        raise ValueError("the per-driver fits replay with the perfect preview only")
    t0 = time.perf_counter()
    firsts = [split_halves(e)[0] for e in events]
    fit = fit_human(firsts, recipe)
    cap = options.fit_steps
    idm = calibrate_idm(firsts if cap is None else [f.head(cap + 1) for f in firsts])
    # the second halves' replays are capped by options.eval_steps alone
    pooled = PooledHuman(weights=fit.weights, tau_h_s=fit.tau_h_s, ds_m=fit.ds_m,
                         replay=replace(fit.replay, max_steps=None))
    t1 = time.perf_counter()
    fits, sigma = per_driver_fits(events, drivers, pooled, idm.params, options,
                                  executor=executor)
    return PerDriverReport(fits=fits, pooled=pooled, pooled_idm=idm.params, sigma_m=sigma,
                           options=options, pooled_fit_time_s=t1 - t0,
                           drivers_time_s=time.perf_counter() - t1,
                           pooled_method=recipe.method)
