"""IRL fits in the store: run a fit over stored events (``fit_irl``, the library side of
``socialav fit-irl``) and read one back (``load_fit``, ``human_model``).

Held-out split of the chosen events: the events whose ``split`` column is 'test' when any of
the chosen events has one; otherwise every 5th event in ``event_id`` order (positions 4, 9,
14, ... counting from 0), and when that leaves none (2-4 events) the last event. A single event
is fitted without validation. The fit uses the training events only; tau_H is estimated from
them unless given (irl.fit). The speed limit of each window is its event's
``event_samples.speed_limit_mps``; ``irl_fits.speed_limit_mps`` stores the median over the
training events for reference.
"""

from __future__ import annotations

import json
import math
import time
import uuid
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from socialav import __version__

from ..controllers.params import (
    DEFAULT_HUMAN_WEIGHTS,
    DEFAULT_STANDSTILL_GAP_M,
    DEFAULT_TAU_H_S,
    HumanWeights,
)
from ..irl.demos import EventSamples, WindowSet, windows_from_events
from ..irl.fit import FitOptions, FitResult, estimate_tau_h, fit_weights
from ..irl.validate import ValidationReport, validate
from .errors import InputError
from .progress import Progress, no_progress
from .store import Store

METHOD = "maxent-irl-laplace (Levine & Koltun 2012), L-BFGS-B on log w"


@dataclass(frozen=True)
class FitIRLReport:
    """What ``fit_irl`` did: the stored fit id, the fit, the validation (None without held-out
    events), and the event ids used."""

    fit_id: str
    fit: FitResult
    validation: ValidationReport | None
    train_event_ids: tuple[int, ...]
    test_event_ids: tuple[int, ...]
    split_rule: str
    tau_estimated: bool

    def __post_init__(self) -> None:
        if not self.train_event_ids:
            raise ValueError("FitIRLReport needs at least one training event")

    def to_dict(self) -> dict[str, Any]:
        f = self.fit
        return {
            "fit_id": self.fit_id,
            "weights": f.weights.as_dict(),
            "tau_h_s": f.tau_h_s,
            "tau_h_estimated": self.tau_estimated,
            "n_windows": f.n_windows,
            "log_likelihood": f.log_likelihood,
            "mean_log_likelihood": f.mean_log_likelihood,
            "optimizer": {"converged": f.converged, "message": f.message,
                          "iterations": f.n_iterations, "evaluations": f.n_evaluations,
                          "starts": f.n_starts, "at_bound": list(f.at_bound),
                          "fit_time_s": f.fit_time_s},
            "n_train_events": len(self.train_event_ids),
            "n_test_events": len(self.test_event_ids),
            "split_rule": self.split_rule,
            "validation": None if self.validation is None else self.validation.as_dict(),
        }


def split_events(event_ids: list[int], splits: list[Any]) -> tuple[list[int], list[int], str]:
    """(train ids, test ids, the rule used) for the chosen events (module docstring)."""
    marked = [e for e, s in zip(event_ids, splits, strict=True) if s == "test"]
    if marked:
        train = [e for e in event_ids if e not in set(marked)]
        if train:
            return train, marked, "split column ('test' rows held out)"
    ordered = sorted(event_ids)
    if len(ordered) < 2:
        return ordered, [], "single event: no held-out validation"
    test = [e for i, e in enumerate(ordered) if i % 5 == 4] or [ordered[-1]]
    held = set(test)
    return [e for e in ordered if e not in held], test, "every 5th event by event_id"


def _windows(events: list[EventSamples], what: str) -> WindowSet:
    try:
        return windows_from_events(events)
    except ValueError as exc:
        raise InputError(f"{what}: {exc}") from exc


def fit_irl(
    db: Path | str,
    *,
    tau_h_s: float | None = None,
    events_where: str | None = None,
    driver_id: str | None = None,
    max_replay_steps: int | None = None,
    options: FitOptions | None = None,
    progress: Progress = no_progress,
) -> FitIRLReport:
    """Fit the human cost on the chosen events of ``db``, validate, store one ``irl_fits`` row.

    Raises ``InputError`` (and stores nothing) for a missing database, no matching events,
    NaN/inf samples, or ``tau_h_s`` <= 0.
    """
    report = progress
    if tau_h_s is not None and not (math.isfinite(tau_h_s) and tau_h_s > 0):
        raise InputError(f"--tau-h must be a positive number of seconds, got {tau_h_s}")
    if max_replay_steps is not None and max_replay_steps < 1:
        raise InputError(f"the replay step cap must be positive, got {max_replay_steps}")
    path = Path(db)
    if not path.exists():
        raise InputError("database does not exist (run `socialav ingest` first)", path)
    t0 = time.perf_counter()
    with Store(path) as store:
        report("loading events", 0.05)
        chosen = store.list_events(events_where, driver_id=driver_id)
        if chosen.empty:
            what = "the database has no events" if not (events_where or driver_id) else \
                "no events match the filter"
            raise InputError(f"{what} (run `socialav ingest` first)", path)
        ids = [int(e) for e in chosen["event_id"]]
        splits = [None if s is None or (isinstance(s, float) and math.isnan(s)) else str(s)
                  for s in chosen["split"]]
        train_ids, test_ids, rule = split_events(ids, splits)
        by_id = {e.event_id: e for e in store.load_events(ids)}
        missing = [e for e in ids if e not in by_id]
        if missing:
            raise InputError(f"events without samples: {missing[:5]}", path)
        train = [by_id[e] for e in train_ids]
        test = [by_id[e] for e in test_ids]
        windows = _windows(train, "training events")
        if test:
            _windows(test, "held-out events")  # reject NaN before any long work
        estimated = tau_h_s is None
        if tau_h_s is None:
            try:
                tau_h_s = estimate_tau_h(train)
            except ValueError as exc:
                raise InputError(str(exc), path) from exc
        report(f"fitting {windows.n_windows} windows", 0.2)
        fit = fit_weights(windows, tau_h_s, options=options)
        validation = None
        if test:
            report(f"validating on {len(test)} held-out events", 0.5)
            validation = validate(fit.weights, fit.tau_h_s, train, test,
                                  max_steps=max_replay_steps)
        report("storing the fit", 0.95)
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
        fit_id = f"irl-{stamp}-{uuid.uuid4().hex[:8]}"
        limits = [float(np.max(e.speed_limit_mps)) for e in train]
        data = {"db": str(path), "events_where": events_where, "driver_id": driver_id,
                "train_event_ids": train_ids, "test_event_ids": test_ids, "split_rule": rule,
                "n_windows": windows.n_windows, "window_stride": windows.horizon}
        opts = dict(fit.options)
        opts.update({"tau_h_s_given": not estimated, "max_replay_steps": max_replay_steps,
                     "optimizer": {"converged": fit.converged, "message": fit.message,
                                   "iterations": fit.n_iterations,
                                   "at_bound": list(fit.at_bound)},
                     "fit_time_s": fit.fit_time_s,
                     "total_time_s": time.perf_counter() - t0})
        w = fit.weights
        with store.transaction():
            store.con.execute(
                "INSERT INTO irl_fits (fit_id, acceleration, desired_speed, relative_speed, "
                "relative_distance, tau_h_s, ds_m, speed_limit_mps, horizon, data, "
                "log_likelihood, method, options, validation, code_version) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [fit_id, w.acceleration, w.desired_speed, w.relative_speed, w.relative_distance,
                 fit.tau_h_s, DEFAULT_STANDSTILL_GAP_M, float(np.median(limits)),
                 windows.horizon, json.dumps(data),
                 fit.log_likelihood, METHOD, json.dumps(opts),
                 None if validation is None else json.dumps(validation.as_dict()),
                 __version__],
            ).fetchall()
    report("done", 1.0)
    return FitIRLReport(fit_id=fit_id, fit=fit, validation=validation,
                        train_event_ids=tuple(train_ids), test_event_ids=tuple(test_ids),
                        split_rule=rule, tau_estimated=estimated)


@dataclass(frozen=True)
class HumanModel:
    """The human a run plans against: weights, tau_H [s], d_s [m] and the fit they came from
    (None for the documented default human, ``controllers.params``)."""

    weights: HumanWeights = DEFAULT_HUMAN_WEIGHTS
    tau_h_s: float = DEFAULT_TAU_H_S
    fit_id: str | None = None
    ds_m: float = DEFAULT_STANDSTILL_GAP_M

    @property
    def label(self) -> str:
        return self.fit_id or "default weights"


def human_model(db: Path | str, fit_id: str | None = None) -> HumanModel:
    """The fit ``fit_id``, else the newest fit in ``db``, else the default human."""
    return load_fit(db, fit_id) or HumanModel()


def load_fit(store_or_db_path: Store | Path | str, fit_id: str | None = None
             ) -> HumanModel | None:
    """The human model of the fit ``fit_id``, or of the newest fit when None.

    Returns None when ``fit_id`` is None and there is no fit (or no database file); raises
    ``InputError`` when a named fit does not exist.
    """
    if isinstance(store_or_db_path, Store):
        return _load_fit(store_or_db_path, fit_id)
    path = Path(store_or_db_path)
    if not path.exists():
        if fit_id is not None:
            raise InputError(f"no fit {fit_id!r}: the database does not exist", path)
        return None
    with Store(path, read_only=True) as store:
        return _load_fit(store, fit_id)


def _load_fit(store: Store, fit_id: str | None) -> HumanModel | None:
    cols = ("acceleration, desired_speed, relative_speed, relative_distance, tau_h_s, fit_id, "
            "ds_m")
    if fit_id is None:
        row = store.fetch_one(
            f"SELECT {cols} FROM irl_fits ORDER BY created_at DESC, fit_id DESC LIMIT 1")
        if row is None:
            return None
    else:
        row = store.fetch_one(f"SELECT {cols} FROM irl_fits WHERE fit_id = ?", [fit_id])
        if row is None:
            raise InputError(f"no IRL fit with fit_id {fit_id!r}", store.path)
    weights = HumanWeights.from_array(np.array(row[:4], dtype=float))
    return HumanModel(weights=weights, tau_h_s=float(row[4]), fit_id=str(row[5]),
                      ds_m=float(row[6]))
