"""`socialav fit-irl`: max-entropy IRL of the human cost over stored events (issue 5)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from .cmd_common import DbOption, echo_json, stderr_progress, user_errors
from .fits import FitIRLReport, fit_irl
from .store import DEFAULT_DB


def _table(report: FitIRLReport) -> Table:
    d = report.to_dict()
    table = Table(title=f"IRL fit {d['fit_id']}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for name, value in d["weights"].items():
        table.add_row(f"w {name}", f"{value:.5g}")
    # row labels carry units in brackets, which rich would read as markup
    label_rows: list[tuple[str, str]] = []
    label_rows.append(("tau_H [s]", f"{d['tau_h_s']:.3f}"
                       + (" (estimated)" if d["tau_h_estimated"] else "")))
    label_rows.append(("windows (train events)", f"{d['n_windows']} ({d['n_train_events']})"))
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


def register(app: typer.Typer) -> None:
    @app.command("fit-irl")
    def fit_irl_command(
        db: DbOption = Path(DEFAULT_DB),
        tau_h: float | None = typer.Option(
            None, "--tau-h", help="Human minimum time headway tau_H [s]; estimated if omitted."
        ),
        events: str | None = typer.Option(
            None, "--events", help="SQL WHERE over the events table, e.g. \"lane = 2\"."
        ),
        driver: str | None = typer.Option(None, "--driver", help="Fit one driver_id only."),
        max_replay_steps: int | None = typer.Option(
            None, "--max-replay-steps", help="Cap the replayed steps per held-out event."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON document."),
    ) -> None:
        """Fit the human cost weights by max-entropy IRL and validate on held-out events."""
        with user_errors(), stderr_progress("fit-irl") as progress:
            result = fit_irl(db, tau_h_s=tau_h, events_where=events, driver_id=driver,
                             max_replay_steps=max_replay_steps, progress=progress)
        if as_json:
            echo_json(result.to_dict())
        else:
            Console().print(_table(result))
