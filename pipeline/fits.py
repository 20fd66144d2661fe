"""IRL fits in the store: run a fit over stored events (``fit_irl``, the library side of
``socialav fit-irl``) and read one back (``load_fit``, ``human_model``).

Held-out split of the chosen events: the events whose ``split`` column is 'test' when any of
the chosen events has one; otherwise every 5th event in ``event_id`` order (positions 4, 9,
14, ... counting from 0), and when that leaves none (2-4 events) the last event. A single event
is fitted without validation. The fit uses the training events only; d_s and tau_H are
estimated from them unless given (irl.human_model). The speed limit of each window is its event's
``event_samples.speed_limit_mps``; ``irl_fits.speed_limit_mps`` stores the median over the
training events for reference.
"""

from __future__ import annotations

import math
import time
import uuid
from collections.abc import Hashable, Mapping
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from socialav import __version__

from ..irl.demos import EventSamples, WindowSet, scale_speed_limit, windows_from_events
from ..irl.fit import FitOptions, FitResult
from ..irl.human_model import (
    HumanFit,
    HumanFitOptions,
    fit_human,
    validate_human,
)
from ..irl.replay import ReplayOptions
from ..irl.validate import ValidationReport, calibrate_idm
from .engine import LocalEngine
from .errors import InputError
from .human_models import fit_human_model, human_model, load_fit
from .plausibility import check_ds, check_tau_h
from .progress import Progress, no_progress
from .store import FitRow, Store, select_event_ids

METHOD = "maxent-irl-laplace (Levine & Koltun 2012), L-BFGS-B on log w"
REFINED_METHOD = ("maxent-irl-laplace + trajectory calibration (Nelder-Mead on the replay "
                  "spacing MSE of the training events; weight ratios, tau_H, d_s)")
# --method trajectory / one-step: irl_fits.method holds the token, options the description
METHOD_DESCRIPTIONS = {
    "trajectory": ("trajectory-level inverse optimal control: least_squares (trf) with the "
                   "exact Jacobian (irl.sensitivity) on the replay error of the training "
                   "events, from the max-entropy fit; w_a fixed at the start's (the scale)"),
    "one-step": ("one-step inverse MPC offline: least_squares (trf) with the exact Jacobian "
                 "on the recorded first inputs of the training events, from the max-entropy "
                 "fit; w_a fixed at the start's (the scale)"),
}

__all__ = ["ChosenEvents", "FitIRLReport", "fit_human_model", "fit_irl", "fit_recipe",
           "human_model", "human_model_doc", "load_chosen_events", "load_fit", "split_events"]


@dataclass(frozen=True)
class FitIRLReport:
    """What ``fit_irl`` did: the stored fit id (the refined fit's with ``--refine``, whose IRL
    start is stored too, as ``base_fit_id``), the fitted human (both stages), the validation
    of the final model and of the IRL stage (None without held-out events), and the event ids
    used."""

    fit_id: str
    human: HumanFit
    validation: ValidationReport | None
    train_event_ids: tuple[int, ...]
    test_event_ids: tuple[int, ...]
    split_rule: str
    tau_estimated: bool
    base_fit_id: str | None = None
    base_validation: ValidationReport | None = None

    def __post_init__(self) -> None:
        if not self.train_event_ids:
            raise ValueError("FitIRLReport needs at least one training event")

    @property
    def fit(self) -> FitResult:
        """The max-entropy IRL stage."""
        return self.human.irl

    def to_dict(self) -> dict[str, Any]:
        f = self.fit
        h = self.human
        doc: dict[str, Any] = {
            "fit_id": self.fit_id,
            "method": h.options.method if h.stage is not None else
            REFINED_METHOD if h.refined is not None else METHOD,
            "weights": h.weights.as_dict(),
            "tau_h_s": h.tau_h_s,
            "ds_m": h.ds_m,
            "tau_h_estimated": self.tau_estimated,
            "ds_estimated": h.ds_estimated,
            "n_windows": f.n_windows,
            "log_likelihood": h.log_likelihood,
            "mean_log_likelihood": h.log_likelihood / f.n_windows,
            "optimizer": {"converged": f.converged, "message": f.message,
                          "iterations": f.n_iterations, "evaluations": f.n_evaluations,
                          "starts": f.n_starts, "at_bound": list(f.at_bound),
                          "fit_time_s": f.fit_time_s},
            "human_model": human_model_doc(h.options.replay),
            "n_train_events": len(self.train_event_ids),
            "n_test_events": len(self.test_event_ids),
            "split_rule": self.split_rule,
            "validation": None if self.validation is None else self.validation.as_dict(),
        }
        if h.stage is not None:
            # its own objective; n_windows and log_likelihood (DESIGN.md's fit-irl contract)
            # stay: the training windows' likelihood under the final model, for reference
            doc["method_description"] = METHOD_DESCRIPTIONS[h.options.method]
            doc["objective"] = h.stage.as_dict()
            doc["human_model"] = human_model_doc(h.replay)
            doc["optimizer"]["fit_time_s"] = h.fit_time_s
        if h.final is not None:
            if h.refined is not None:
                doc["refine"] = h.refined.as_dict()
            doc["base_fit"] = {
                "fit_id": self.base_fit_id, "method": METHOD, "weights": f.weights.as_dict(),
                "tau_h_s": f.tau_h_s, "ds_m": h.irl_ds_m, "log_likelihood": f.log_likelihood,
                "validation": None if self.base_validation is None
                else self.base_validation.as_dict()}
        return doc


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


def _check_pins(tau_h_s: float | None, ds_m: float | None) -> None:
    if tau_h_s is not None and not (math.isfinite(tau_h_s) and tau_h_s > 0):
        raise InputError(f"--tau-h must be a positive number of seconds, got {tau_h_s}")
    if ds_m is not None and not (math.isfinite(ds_m) and ds_m > 0):
        raise InputError(f"--ds must be a positive number of metres, got {ds_m}")
    check_tau_h(tau_h_s, "--tau-h")
    check_ds(ds_m, "--ds")


def _filtered_ids(path: Path, events_where: str | None, driver_id: str | None
                  ) -> list[int] | None:
    """The events the user's ``--events`` filter selects, resolved on a sandboxed read-only
    connection before any writer opens (None without a filter)."""
    if events_where is None:
        return None
    return select_event_ids(path, events_where, "--events", driver_id=driver_id)


def _chosen_events(store: Store, events_where: str | None, driver_id: str | None,
                   filtered: list[int] | None, allow_collisions: bool
                   ) -> tuple[list[int], list[Any], dict[int, EventSamples]]:
    chosen = store.list_events(event_ids=filtered, driver_id=driver_id)
    if chosen.empty:
        what = "the database has no events" if not (events_where or driver_id) else \
            "no events match the filter"
        raise InputError(f"{what} (run `socialav ingest` first)", store.path)
    if not allow_collisions and "n_negative_gap" in chosen.columns:
        crashed = [int(e) for e in chosen.loc[chosen["n_negative_gap"] > 0, "event_id"]]
        if crashed:
            raise InputError(
                f"{len(crashed)} of the {len(chosen)} chosen events have negative gaps "
                f"(collisions; event_id {', '.join(map(str, crashed[:5]))}"
                f"{', ...' if len(crashed) > 5 else ''}): leave them out with --events "
                "\"n_negative_gap = 0\" or fit on them with --allow-collisions", store.path)
    ids = [int(e) for e in chosen["event_id"]]
    splits = [None if s is None or (isinstance(s, float) and math.isnan(s)) else str(s)
              for s in chosen["split"]]
    by_id = {e.event_id: e for e in store.load_events(ids)}
    missing = [e for e in ids if e not in by_id]
    if missing:
        raise InputError(f"events without samples: {missing[:5]}", store.path)
    return ids, splits, by_id


def _human_options(tau_h_s: float | None, ds_m: float | None,
                   options: HumanFitOptions | FitOptions | None) -> HumanFitOptions:
    if isinstance(options, HumanFitOptions):
        return replace(options, tau_h_s=tau_h_s if tau_h_s is not None else options.tau_h_s,
                       ds_m=ds_m if ds_m is not None else options.ds_m)
    return HumanFitOptions(tau_h_s=tau_h_s, ds_m=ds_m,
                           fit=options if options is not None else FitOptions())


def fit_recipe(tau_h_s: float | None, ds_m: float | None,
               options: HumanFitOptions | FitOptions | None,
               max_replay_steps: int | None = None) -> HumanFitOptions:
    """The recipe ``fit_irl`` fits with: the pins checked (``InputError``) and applied, the
    replay's step cap set."""
    _check_pins(tau_h_s, ds_m)
    if max_replay_steps is not None and max_replay_steps < 1:
        raise InputError(f"the replay step cap must be positive, got {max_replay_steps}")
    recipe = _human_options(tau_h_s, ds_m, options)
    if max_replay_steps is not None:
        recipe = replace(recipe, replay=replace(recipe.replay, max_steps=max_replay_steps))
    return recipe


@dataclass(frozen=True)
class ChosenEvents:
    """The events a filter chose, in ``event_id`` order: their ids, ``split`` column values,
    samples and drivers (``driver_key``)."""

    path: Path
    event_ids: tuple[int, ...]
    splits: tuple[str | None, ...]
    events: tuple[EventSamples, ...]
    drivers: tuple[str, ...]


def driver_key(row: Mapping[Hashable, Any]) -> str:
    """Who drove an event: its ``driver_id`` (simulator demonstrations), else its follower
    vehicle, which NGSIM numbers per location and period (56 of the 120 shared I-80 pairs
    share their follower_id with a pair of another period), else the event itself."""
    if not pd.isna(row.get("driver_id")):
        return f"driver {row['driver_id']}"
    if not pd.isna(row.get("follower_id")):
        return (f"source {row.get('source_id')} / {row.get('location')} / {row.get('period')}"
                f" / vehicle {int(row['follower_id'])}")
    return f"event {int(row['event_id'])}"


def load_chosen_events(db: Path | str, *, events_where: str | None = None,
                       driver_id: str | None = None, allow_collisions: bool = False
                       ) -> ChosenEvents:
    """The chosen events of ``db`` read-only, refused (``InputError``) as ``fit_irl``
    refuses them: a missing database, no match, collisions unless allowed, NaN samples."""
    path = Path(db)
    if not path.exists():
        raise InputError("database does not exist (run `socialav ingest` first)", path)
    filtered = _filtered_ids(path, events_where, driver_id)
    with Store(path, read_only=True) as store:
        ids, splits, by_id = _chosen_events(store, events_where, driver_id, filtered,
                                            allow_collisions)
        rows = store.list_events(event_ids=ids).to_dict("records")
    drivers = {int(r["event_id"]): driver_key(r) for r in rows}
    events = tuple(by_id[e] for e in ids)
    _windows(list(events), "events")
    return ChosenEvents(path=path, event_ids=tuple(ids), splits=tuple(splits), events=events,
                        drivers=tuple(drivers[e] for e in ids))


def fit_irl(
    db: Path | str,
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
) -> FitIRLReport:
    """Fit the human model on the chosen events of ``db``, validate, store its ``irl_fits``
    row; with a trajectory stage (``HumanFitOptions.refine``) the IRL start and the refined
    model are stored as two rows, each with its method.

    Raises ``InputError`` (and stores nothing) for a missing database, no matching events,
    NaN/inf samples, a pinned ``tau_h_s`` / ``ds_m`` outside ``pipeline.plausibility``'s
    ranges, or chosen events with negative gaps (collisions) unless ``allow_collisions``.
    """
    report = progress
    recipe = fit_recipe(tau_h_s, ds_m, options, max_replay_steps)
    path = Path(db)
    if not path.exists():
        raise InputError("database does not exist (run `socialav ingest` first)", path)
    t0 = time.perf_counter()
    filtered = _filtered_ids(path, events_where, driver_id)
    with Store(path) as store:
        report("loading events", 0.05)
        ids, splits, by_id = _chosen_events(store, events_where, driver_id, filtered,
                                            allow_collisions)
        train_ids, test_ids, rule = split_events(ids, splits)
        train = [by_id[e] for e in train_ids]
        test = [by_id[e] for e in test_ids]
        windows = _windows(scale_speed_limit(train, recipe.replay.speed_limit_scale),
                           "training events")
        if test:
            _windows(test, "held-out events")  # reject NaN before any long work
        stage = "fitting" if recipe.refine is None and recipe.method == "maxent" else \
            f"fitting (maxent, then {recipe.method if recipe.refine is None else 'refine'})"
        report(f"{stage} on {windows.n_windows} windows", 0.2)
        try:
            human = fit_human(train, recipe)
        except ValueError as exc:
            raise InputError(str(exc), path) from exc
        validation = base_validation = None
        if test:
            report(f"validating on {len(test)} held-out events", 0.6)
            # The IDM the human is judged against is calibrated on what the validation
            # replays: with a step cap, the training events' first steps only.
            idm = calibrate_idm(train if max_replay_steps is None else
                                [e.head(max_replay_steps + 1) for e in train])
            executor = LocalEngine(workers) if workers > 1 else None
            validation = validate_human(human, train, test, idm=idm, executor=executor)
            if human.final is not None:
                base_validation = validate_human(human, train, test, idm=idm,
                                                 executor=executor, stage="irl")
        report("storing the fit", 0.95)
        data = {"db": str(path), "events_where": events_where, "driver_id": driver_id,
                "train_event_ids": train_ids, "test_event_ids": test_ids, "split_rule": rule,
                "n_windows": windows.n_windows, "window_stride": windows.horizon}
        limit = float(np.median([float(np.max(e.speed_limit_mps)) for e in train]))
        base_id = _new_fit_id()
        fit_id = base_id if human.final is None else _new_fit_id()
        common = {"tau_h_s_given": tau_h_s is not None, "ds_m_given": ds_m is not None,
                  "allow_collisions": allow_collisions,
                  "max_replay_steps": max_replay_steps, "recipe": recipe.as_dict(),
                  "human_model": human_model_doc(recipe.replay, with_step_cap=False),
                  "total_time_s": time.perf_counter() - t0}
        f = human.irl
        irl_opts = dict(f.options)
        irl_opts.update(common)
        irl_opts.update({"optimizer": {"converged": f.converged, "message": f.message,
                                       "iterations": f.n_iterations,
                                       "at_bound": list(f.at_bound)},
                         "fit_time_s": f.fit_time_s})
        irl_validation = base_validation if human.final is not None else validation
        with store.transaction():
            store.insert_fit(FitRow(
                fit_id=base_id, weights=f.weights, tau_h_s=f.tau_h_s, ds_m=human.irl_ds_m,
                speed_limit_mps=limit, horizon_steps=windows.horizon, method=METHOD,
                log_likelihood=f.log_likelihood, data=data, options=irl_opts,
                validation=None if irl_validation is None else irl_validation.as_dict(),
                code_version=__version__))
            if human.refined is not None:
                r = human.refined
                ref_opts = dict(common)
                ref_opts.update({"base_fit_id": base_id, "refine": r.as_dict(),
                                 "fit_time_s": human.fit_time_s})
                store.insert_fit(FitRow(
                    fit_id=fit_id, weights=r.weights, tau_h_s=r.tau_h_s, ds_m=r.ds_m,
                    speed_limit_mps=limit, horizon_steps=windows.horizon,
                    method=REFINED_METHOD, log_likelihood=human.log_likelihood, data=data,
                    options=ref_opts,
                    validation=None if validation is None else validation.as_dict(),
                    code_version=__version__))
            if human.stage is not None:
                st = human.stage
                st_opts = dict(common)
                st_opts.update({"base_fit_id": base_id, "method": recipe.method,
                                "method_description": METHOD_DESCRIPTIONS[recipe.method],
                                "objective": st.as_dict(), "fit_time_s": human.fit_time_s,
                                "human_model": human_model_doc(human.replay)})
                store.insert_fit(FitRow(
                    fit_id=fit_id, weights=st.weights, tau_h_s=st.tau_h_s, ds_m=st.ds_m,
                    speed_limit_mps=limit, horizon_steps=windows.horizon,
                    method=recipe.method, log_likelihood=human.log_likelihood, data=data,
                    options=st_opts,
                    validation=None if validation is None else validation.as_dict(),
                    code_version=__version__))
    report("done", 1.0)
    return FitIRLReport(fit_id=fit_id, human=human, validation=validation,
                        train_event_ids=tuple(train_ids), test_event_ids=tuple(test_ids),
                        split_rule=rule, tau_estimated=tau_h_s is None,
                        base_fit_id=base_id if human.final is not None else None,
                        base_validation=base_validation)


def human_model_doc(replay: ReplayOptions, with_step_cap: bool = True) -> dict[str, Any]:
    """A fit's ``options.human_model``: its replay's preview (and step cap, where
    ``with_step_cap``) and the structure of its speeds, every field named as HumanModel's
    (``human_models.fit_human_model`` reads them back)."""
    doc = replay.as_dict() if with_step_cap else \
        {"speed_limit_scale": replay.speed_limit_scale, "preview": replay.preview}
    doc.update(speed_bound=replay.speed_bound, road_speed_limit_mps=replay.road_speed_limit_mps,
               desired_speed_scale=replay.desired_speed_scale)
    return doc


def _new_fit_id() -> str:
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    return f"irl-{stamp}-{uuid.uuid4().hex[:8]}"
