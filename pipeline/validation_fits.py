"""Studies of the fit recipe over stored events that store no fit: K-fold cross-validation
with folds by driver (``fit-irl --cv K``, ``irl.folds``), per-driver fits on each event's
first half scored on its second (``fit-irl --per-driver``, ``irl.per_driver_report``) and
bootstrap intervals of the fitted parameters (``fit-irl --bootstrap B``, ``irl.bootstrap``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..irl.bootstrap import BootstrapResult, bootstrap_fit
from ..irl.fit import FitOptions
from ..irl.human_model import CrossValidation, HumanFitOptions, cross_validate
from ..irl.per_driver import PerDriverOptions
from ..irl.per_driver_report import PerDriverReport, per_driver_study
from .engine import LocalEngine
from .errors import InputError
from .fits import fit_recipe, load_chosen_events, split_events
from .progress import Progress, no_progress

__all__ = ["bootstrap_irl", "cross_validate_irl", "per_driver_irl"]


def cross_validate_irl(
    db: Path | str,
    k: int,
    *,
    tau_h_s: float | None = None,
    ds_m: float | None = None,
    events_where: str | None = None,
    driver_id: str | None = None,
    max_replay_steps: int | None = None,
    options: HumanFitOptions | FitOptions | None = None,
    workers: int = 1,
    allow_collisions: bool = False,
    progress: Progress = no_progress,
) -> CrossValidation:
    """K-fold cross-validation over ALL chosen events (the split column is ignored) of the
    human recipe against an IDM calibrated per fold, the events of one driver in one fold
    (``fits.driver_key``; every event its own driver where each has one); the replays capped
    at ``max_replay_steps`` (and the IDM calibrated on those steps) where given."""
    if k < 2:
        raise InputError(f"--cv needs K >= 2 folds, got {k}")
    recipe = fit_recipe(tau_h_s, ds_m, options, max_replay_steps)
    progress("loading events", 0.05)
    chosen = load_chosen_events(db, events_where=events_where, driver_id=driver_id,
                                allow_collisions=allow_collisions)
    n_drivers = len(set(chosen.drivers))
    if n_drivers < k:
        raise InputError(f"--cv {k} needs at least {k} drivers, the filter chose "
                         f"{len(chosen.events)} events of {n_drivers}", chosen.path)
    progress(f"{k}-fold cross-validation over {len(chosen.events)} events of {n_drivers} "
             "drivers", 0.1)
    try:
        return cross_validate(list(chosen.events), k, recipe, drivers=chosen.drivers,
                              executor=LocalEngine(workers) if workers > 1 else None)
    except ValueError as exc:
        raise InputError(str(exc), chosen.path) from exc


def per_driver_irl(
    db: Path | str,
    *,
    tau_h_s: float | None = None,
    ds_m: float | None = None,
    events_where: str | None = None,
    driver_id: str | None = None,
    options: HumanFitOptions | FitOptions | None = None,
    per_driver: PerDriverOptions | None = None,
    workers: int = 1,
    allow_collisions: bool = False,
    progress: Progress = no_progress,
) -> PerDriverReport:
    """``irl.per_driver_report.per_driver_study`` on ALL chosen events (the split column is
    ignored: every event's second half is held out); nothing is stored."""
    recipe = fit_recipe(tau_h_s, ds_m, options)
    progress("loading events", 0.05)
    chosen = load_chosen_events(db, events_where=events_where, driver_id=driver_id,
                                allow_collisions=allow_collisions)
    progress(f"per-driver fits of {len(chosen.events)} events (first half -> second half)",
             0.1)
    try:
        return per_driver_study(list(chosen.events), chosen.drivers, recipe, per_driver,
                                executor=LocalEngine(workers) if workers > 1 else None)
    except ValueError as exc:
        raise InputError(str(exc), chosen.path) from exc


def bootstrap_irl(
    db: Path | str,
    n_resamples: int,
    *,
    seed: int = 0,
    tau_h_s: float | None = None,
    ds_m: float | None = None,
    events_where: str | None = None,
    driver_id: str | None = None,
    options: HumanFitOptions | FitOptions | None = None,
    workers: int = 1,
    allow_collisions: bool = False,
    progress: Progress = no_progress,
) -> BootstrapResult:
    """Bootstrap intervals (``irl.bootstrap``) of the recipe's parameters over the training
    events ``fit_irl`` would fit on (``fits.split_events``), resampled with
    ``np.random.default_rng(seed)``; nothing is stored."""
    if n_resamples < 2:
        raise InputError(f"--bootstrap needs B >= 2 resamples, got {n_resamples}")
    recipe = fit_recipe(tau_h_s, ds_m, options)
    progress("loading events", 0.05)
    chosen = load_chosen_events(db, events_where=events_where, driver_id=driver_id,
                                allow_collisions=allow_collisions)
    train, _, _ = split_events(list(chosen.event_ids), list(chosen.splits))
    by_id = dict(zip(chosen.event_ids, chosen.events, strict=True))
    if len(train) < 2:
        raise InputError(f"--bootstrap resamples the training events: it needs at least 2, "
                         f"the filter left {len(train)}", chosen.path)
    progress(f"{n_resamples} bootstrap refits over {len(train)} training events", 0.1)
    try:
        return bootstrap_fit([by_id[e] for e in train], recipe, n_resamples,
                             np.random.default_rng(seed), seed=seed,
                             executor=LocalEngine(workers) if workers > 1 else None)
    except ValueError as exc:
        raise InputError(str(exc), chosen.path) from exc
