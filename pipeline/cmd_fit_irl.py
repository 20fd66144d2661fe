"""`socialav fit-irl`: max-entropy IRL of the human cost over stored events.

``--method trajectory`` (irl.trajectory_fit) or ``one-step`` (irl.one_step_fit) adds a
gradient-based second stage from the max-entropy fit, stored as a second fit whose
``irl_fits.method`` is the token; ``--refine`` (the older Nelder-Mead stage, irl.refine) is
superseded by ``--method trajectory`` and kept as it was. Instead of storing a fit, ``--cv K``
cross-validates the recipe with folds by driver, ``--per-driver`` fits each event's driver on
its first half and scores it on its second (``--prior-log-sd`` / ``--prior-ds-sd`` the
widths of its MAP prior), ``--bootstrap B`` gives bootstrap intervals of the
fitted parameters (pipeline.validation_fits).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from ..irl.bootstrap import BootstrapResult
from ..irl.human_model import FIT_METHODS, CrossValidation, HumanFitOptions
from ..irl.one_step_fit import OneStepFitOptions
from ..irl.per_driver import PerDriverOptions
from ..irl.per_driver_report import PerDriverReport
from ..irl.refine import RefineOptions
from ..irl.replay import I80_SPEED_LIMIT_MPS
from ..irl.trajectory_fit import TrajectoryFitOptions
from ..irl.validate import PREVIEWS, ReplayOptions
from .cmd_common import DbOption, WorkersOption, echo_json, stderr_progress, user_errors
from .errors import InputError
from .fits import FitIRLReport, fit_irl
from .options import check_db_path, check_int32, check_workers
from .store import DEFAULT_DB
from .validation_fits import bootstrap_irl, cross_validate_irl, per_driver_irl

MODEL_LABELS = {"pooled": "pooled human", "alone": "driver human", "map": "driver MAP",
                "idm": "driver IDM", "pooled_idm": "pooled IDM"}


def _cv_table(cv: CrossValidation) -> Table:
    d = cv.as_dict()
    table = Table(title=f"{d['k']}-fold cross-validation by {d['fold_by']} ({d['n_drivers']} "
                        "drivers; spacing RMSE ratio IRL / IDM)")
    for col in ("fold", "events", "IRL m", "IDM m", "ratio", "IRL better"):
        table.add_column(col, justify="right")
    for f in d["folds"]:
        table.add_row(str(f["fold"]), str(f["n_events"]), f"{f['irl']['spacing_rmse_m']:.3f}",
                      f"{f['idm']['spacing_rmse_m']:.3f}", f"{f['ratio']:.3f}",
                      f"{f['share_events_irl_better']:.0%}")
    table.add_row("mean +- sd", "", "", "", f"{d['ratio_mean']:.3f} +- {d['ratio_std']:.3f}",
                  f"{d['pooled']['share_events_irl_better']:.0%}")
    return table


def _per_driver_table(report: PerDriverReport) -> Table:
    d = report.as_dict()
    table = Table(title=f"Per-driver fits: first half -> second half of {d['n_events']} events "
                        f"({d['n_drivers']} drivers)",
                  caption=f"driver: fitted on its first half alone, MAP: with the pooled fit "
                          f"as prior; ratio: spacing RMSE over its like's (driver IDM; pooled "
                          f"IDM for the pooled human), median: of the events' ratios, /pIDM: "
                          f"over the pooled IDM's; sigma_e {d['sigma_e_m']:.3f} m; pooled "
                          f"fits {d['pooled_fit_time_s']:.1f} s, drivers "
                          f"{d['drivers_time_s']:.1f} s")
    for col in ("model", "spc m", "spd m/s", "ratio", "median", "better", "coll", "/pIDM"):
        table.add_column(col, justify="left" if col == "model" else "right", no_wrap=True)
    for name, m in d["models"].items():
        like = "against" in m
        table.add_row(MODEL_LABELS[name], f"{m['spacing_rmse_m']:.3f}",
                      f"{m['speed_rmse_mps']:.3f}",
                      f"{m['ratio_spacing_rmse']:.3f}" if like else "",
                      f"{m['median_event_ratio']:.3f}" if like else "",
                      f"{m['share_events_better']:.0%}" if like else "", str(m["n_collisions"]),
                      f"{m['ratio_to_pooled_idm']:.3f}")
    return table


def _bootstrap_table(boot: BootstrapResult) -> Table:
    d = boot.as_dict()
    table = Table(title=f"Bootstrap over {d['n_events']} training events: {d['n_resamples']} "
                        f"resamples (seed {d['seed']})")
    for col in ("parameter", "estimate", "2.5%", "97.5%", "sd"):
        table.add_column(col, justify="left" if col == "parameter" else "right")
    for name, p in d["parameters"].items():
        table.add_row(name, f"{p['estimate']:.4g}", f"{p['low']:.4g}", f"{p['high']:.4g}",
                      f"{p['std']:.3g}" + (" (every resample)" if p["degenerate"] else ""))
    return table


def _table(report: FitIRLReport) -> Table:
    d = report.to_dict()
    table = Table(title=f"IRL fit {d['fit_id']}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    at_bound = set(d["optimizer"]["at_bound"])
    for name, value in d["weights"].items():
        flag = "  (at the fit's bound: not identified)" if name in at_bound else ""
        table.add_row(f"w {name}", escape(f"{value:.5g}{flag}"))
    # row labels carry units in brackets, which rich would read as markup
    label_rows: list[tuple[str, str]] = []
    label_rows.append(("method", d["method"]))
    label_rows.append(("tau_H [s]", f"{d['tau_h_s']:.3f}"
                       + (" (estimated)" if d["tau_h_estimated"] else "")))
    label_rows.append(("d_s [m]", f"{d['ds_m']:.3f}"
                       + (" (estimated)" if d["ds_estimated"] else "")))
    if "base_fit" in d:
        label_rows.append(("IRL start (stored as)", str(d["base_fit"]["fit_id"])))
    if "objective" in d:
        o = d["objective"]
        label_rows.append(("objective", o["objective"]))
        label_rows.append(("objective start -> final",
                           f"{o['objective_start']:.4f} -> {o['objective_final']:.4f}"))
        label_rows.append(("samples (train events)", f"{o['n_samples']} ({o['n_events']})"))
    else:
        label_rows.append(("windows (train events)",
                           f"{d['n_windows']} ({d['n_train_events']})"))
        label_rows.append(("log-likelihood (per window)",
                           f"{d['log_likelihood']:.1f} ({d['mean_log_likelihood']:.3f})"))
    label_rows.append(("fit time [s]", f"{d['optimizer']['fit_time_s']:.2f}"))
    v: dict[str, Any] | None = d["validation"]
    if v is not None:
        label_rows.append(("held-out events / rule", f"{v['n_events']} / {d['split_rule']}"))
        label_rows.append(("held-out log-lik per window",
                           f"{v['heldout_mean_log_likelihood']:.3f}"))
        for label, key, unit in (("spacing RMSE", "spacing_rmse_m", "m"),
                                 ("speed RMSE", "speed_rmse_mps", "m/s"),
                                 ("spacing NRMSE", "nrmse", "-")):
            label_rows.append((f"{label} [{unit}] IRL / IDM",
                               f"{v['irl'][key]:.3f} / {v['idm'][key]:.3f}"))
    for label, value in label_rows:
        table.add_row(escape(label), escape(value))
    return table


def _check_priors(per_driver: bool, log_sd: float | None, ds_sd: float | None) -> None:
    """The per-driver prior's widths: --per-driver's only, each a positive finite number."""
    given = [n for n, v in (("--prior-log-sd", log_sd), ("--prior-ds-sd", ds_sd))
             if v is not None]
    if given and not per_driver:
        raise InputError(f"{' and '.join(given)}: the prior of the per-driver study "
                         "(--per-driver) only")
    for name, value in (("--prior-log-sd", log_sd), ("--prior-ds-sd", ds_sd)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise InputError(f"{name} must be a positive number, got {value}")


def register(app: typer.Typer) -> None:
    @app.command("fit-irl")
    def fit_irl_command(
        db: DbOption = Path(DEFAULT_DB),
        tau_h: float | None = typer.Option(
            None, "--tau-h", help="Human time headway tau_H [s]; estimated if omitted."
        ),
        ds: float | None = typer.Option(
            None, "--ds", help="Human standstill gap d_s [m]; estimated if omitted."
        ),
        method: str = typer.Option(
            "maxent", "--method",
            help="maxent (the paper's max-entropy IRL), trajectory (then least squares with "
                 "exact gradients on the training replays' spacing error) or one-step (then "
                 "least squares on the recorded first inputs); the latter two are stored as a "
                 "second fit next to their max-entropy start."
        ),
        fit_steps: int | None = typer.Option(
            None, "--fit-steps", min=1,
            help="--method trajectory: replayed steps of each training event (default "
                 f"{TrajectoryFitOptions().max_steps}); --per-driver: of each first half "
                 f"(default {PerDriverOptions().fit_steps})."
        ),
        fit_evals: int | None = typer.Option(
            None, "--fit-evals", min=1,
            help="--method trajectory / one-step: residual evaluations of least squares "
                 f"(default {TrajectoryFitOptions().max_nfev}); --per-driver: of each "
                 f"driver's fit (default {PerDriverOptions().max_nfev})."
        ),
        speed_weight: float = typer.Option(
            0.0, "--speed-weight", min=0.0,
            help="--method trajectory: the mixed objective, speed error [m/s] times this [s] "
                 "next to the spacing error [m] (0: spacing only)."
        ),
        fit_speed_limit: bool = typer.Option(
            False, "--fit-speed-limit",
            help="--method trajectory: also fit the factor on each event's v_L (desired speed "
                 "and bound, the paper's structure)."
        ),
        refine: bool = typer.Option(
            False, "--refine",
            help="Add the Nelder-Mead trajectory stage (weights, tau_H, d_s tuned on the "
                 "replay spacing error of the training events); stored as a second fit. "
                 "Superseded by --method trajectory (exact gradients, faster)."
        ),
        refine_evals: int = typer.Option(
            RefineOptions().max_evaluations, "--refine-evals", min=1,
            help="Replay evaluations of the trajectory stage."
        ),
        cv: int | None = typer.Option(
            None, "--cv",
            help="K-fold cross-validation over the events, each driver's events in one fold "
                 "(stores no fit)."
        ),
        per_driver: bool = typer.Option(
            False, "--per-driver",
            help="Fit each event's driver on its first half (alone, and MAP with the pooled "
                 "fit as prior) and an IDM likewise; score on the second halves (stores no "
                 "fit; --fit-steps / --fit-evals cap the fits, --max-replay-steps the "
                 "second halves' replays, --prior-log-sd / --prior-ds-sd set the prior)."
        ),
        prior_log_sd: float | None = typer.Option(
            None, "--prior-log-sd",
            help="--per-driver: the MAP prior's standard deviation on log w_ds, log w_rs, "
                 "log w_rd, log tau_H and the log factor on the driver's speed [-] (default "
                 f"{PerDriverOptions().prior_log_sd}); smaller keeps each driver nearer the "
                 "pooled fit."
        ),
        prior_ds_sd: float | None = typer.Option(
            None, "--prior-ds-sd",
            help="--per-driver: the MAP prior's standard deviation on d_s [m] (default "
                 f"{PerDriverOptions().prior_ds_sd_m})."
        ),
        bootstrap: int | None = typer.Option(
            None, "--bootstrap",
            help="B refits on the training events resampled with replacement: 2.5/97.5 "
                 "percentile intervals of the fitted parameters (stores no fit)."
        ),
        seed: int = typer.Option(0, "--seed", help="--bootstrap: the resampling's seed."),
        preview: str = typer.Option(
            "perfect", "--preview",
            help="The human's preview of its leader in the replay: " + ", ".join(PREVIEWS)
        ),
        speed_limit_scale: float = typer.Option(
            1.0, "--speed-limit-scale", help="Factor on the human's speed bound."
        ),
        speed_bound: str = typer.Option(
            "leader-max", "--speed-bound",
            help="The human's speed bound in the replay: leader-max (each event's v_L, the "
                 "leader's maximum for NGSIM pairs: the paper's structure, desired speed = "
                 "bound) or road (the road's limit, --road-speed-limit, or v_L where higher; "
                 "the desired speed stays v_L)."
        ),
        road_speed_limit: float = typer.Option(
            I80_SPEED_LIMIT_MPS, "--road-speed-limit",
            help="--speed-bound road: the road's speed limit [m/s] (default I-80's 65 mph)."
        ),
        workers: WorkersOption = 0,
        events: str | None = typer.Option(
            None, "--events", help="SQL WHERE over the events table, e.g. \"lane = 2\"."
        ),
        driver: str | None = typer.Option(None, "--driver", help="Fit one driver_id only."),
        max_replay_steps: int | None = typer.Option(
            None, "--max-replay-steps",
            help="Cap the replayed steps per held-out event (and the training steps the IDM is "
                 "calibrated on)."
        ),
        allow_collisions: bool = typer.Option(
            False, "--allow-collisions",
            help="Fit on events with negative gaps (collisions) too; refused by default."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON document."),
    ) -> None:
        """Fit the human's cost weights by IRL; validate on held-out events.

        Max-entropy IRL (the paper's), optionally followed by a trajectory or one-step stage
        (--method); validated on the held-out events against a calibrated IDM."""
        with user_errors(), stderr_progress("fit-irl") as progress:
            check_db_path(db)
            workers = check_workers(workers)
            check_int32(max_replay_steps, "--max-replay-steps")
            check_int32(refine_evals, "--refine-evals")
            check_int32(fit_steps, "--fit-steps")
            check_int32(fit_evals, "--fit-evals")
            if method not in FIT_METHODS:
                raise InputError(f"--method must be one of {', '.join(FIT_METHODS)}, got "
                                 f"{method!r}")
            if speed_bound != "road" and road_speed_limit != I80_SPEED_LIMIT_MPS:
                raise InputError("--road-speed-limit is the bound of --speed-bound road only")
            studies = [n for n, on in (("--cv", cv is not None), ("--per-driver", per_driver),
                                       ("--bootstrap", bootstrap is not None)) if on]
            if len(studies) > 1:
                raise InputError(f"choose one of --cv, --per-driver, --bootstrap (got "
                                 f"{' and '.join(studies)})")
            _check_priors(per_driver, prior_log_sd, prior_ds_sd)
            if seed != 0 and bootstrap is None:
                raise InputError("--seed is the seed of --bootstrap only")
            check_int32(bootstrap, "--bootstrap")
            check_int32(seed, "--seed")
            try:
                replay = ReplayOptions(preview=preview,  # type: ignore[arg-type]
                                       speed_limit_scale=speed_limit_scale,
                                       speed_bound=speed_bound,  # type: ignore[arg-type]
                                       road_speed_limit_mps=road_speed_limit)
                recipe = HumanFitOptions(
                    replay=replay, method=method,  # type: ignore[arg-type]
                    refine=RefineOptions(max_evaluations=refine_evals,
                                         workers=max(workers, 2)) if refine else None,
                    trajectory=TrajectoryFitOptions(
                        max_steps=fit_steps or TrajectoryFitOptions().max_steps,
                        max_nfev=fit_evals or TrajectoryFitOptions().max_nfev,
                        workers=max(workers, 2), speed_weight_s=speed_weight,
                        fit_speed_limit=fit_speed_limit),
                    one_step=OneStepFitOptions(
                        max_nfev=fit_evals or TrajectoryFitOptions().max_nfev,
                        workers=max(workers, 2)))
            except ValueError as exc:
                raise InputError(str(exc)) from exc
            study: PerDriverReport | BootstrapResult | None = None
            if per_driver:
                try:
                    drivers = PerDriverOptions(
                        fit_steps=fit_steps or PerDriverOptions().fit_steps,
                        max_nfev=fit_evals or PerDriverOptions().max_nfev,
                        eval_steps=max_replay_steps,
                        prior_log_sd=prior_log_sd or PerDriverOptions().prior_log_sd,
                        prior_ds_sd_m=prior_ds_sd or PerDriverOptions().prior_ds_sd_m)
                except ValueError as exc:
                    raise InputError(str(exc)) from exc
                study = per_driver_irl(db, tau_h_s=tau_h, ds_m=ds, events_where=events,
                                       driver_id=driver, options=recipe, per_driver=drivers,
                                       workers=workers, allow_collisions=allow_collisions,
                                       progress=progress)
            elif bootstrap is not None:
                study = bootstrap_irl(db, bootstrap, seed=seed, tau_h_s=tau_h, ds_m=ds,
                                      events_where=events, driver_id=driver, options=recipe,
                                      workers=workers, allow_collisions=allow_collisions,
                                      progress=progress)
            elif cv is not None:
                folds = cross_validate_irl(db, cv, tau_h_s=tau_h, ds_m=ds, events_where=events,
                                           driver_id=driver, max_replay_steps=max_replay_steps,
                                           options=recipe, workers=workers,
                                           allow_collisions=allow_collisions,
                                           progress=progress)
            else:
                result = fit_irl(db, tau_h_s=tau_h, ds_m=ds, events_where=events,
                                 driver_id=driver, max_replay_steps=max_replay_steps,
                                 options=recipe, workers=workers,
                                 allow_collisions=allow_collisions, progress=progress)
        if study is not None:
            if as_json:
                echo_json(study.as_dict())
            else:
                Console().print(_per_driver_table(study) if isinstance(study, PerDriverReport)
                                else _bootstrap_table(study))
        elif cv is not None:
            if as_json:
                echo_json(folds.as_dict())
            else:
                Console().print(_cv_table(folds))
        elif as_json:
            echo_json(result.to_dict())
        else:
            Console().print(_table(result))
