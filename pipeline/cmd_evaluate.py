"""`socialav evaluate`: closed-loop runs over SVO angles and scenarios."""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path
from typing import Annotated

import typer

from ..controllers.params import DEFAULT_HUMAN_WEIGHTS, DEFAULT_TAU_H_S
from .errors import SocialAVError
from .evaluate import (
    PAPER_SVO,
    RecordHook,
    RunConfig,
    parse_svo_list,
    resolve_scenarios,
    run_matrix,
    store_runs,
)
from .fits import load_fit
from .store import DEFAULT_DB, Store


def _table(doc: dict) -> str:
    lines = []
    for run in doc["runs"]:
        s = run["solver"]
        lines.append(f"scenario {run['scenario']}  svo {run['svo']:.4f} rad  steps {run['steps']}"
                     f"  fit {run['fit_id'] or 'default weights'}")
        lines.append(f"  {'vehicle':8s} {'mean gap m':>11s} {'mean THW s':>11s} {'min gap m':>10s}")
        for name, v in run["vehicles"].items():
            lines.append(f"  {name:8s} {v['mean_gap_m']:11.2f} {v['mean_time_headway_s']:11.3f}"
                         f" {run['min_gap_m'][name]:10.2f}")
        t = run["traffic"]
        lines.append(f"  {'traffic':8s} {t['mean_gap_m']:11.2f} {t['mean_time_headway_s']:11.3f}")
        br = s["max_br_error"]
        lines.append(f"  solver: median {s['median_step_ms']:.2f} ms,"
                     f" p99 {s['p99_step_ms']:.2f} ms,"
                     f" fallbacks {s['fallbacks']}, max br_error "
                     f"{'n/a' if br is None else f'{br:.1e}'}")
        if run["rrd"]:
            lines.append(f"  recording: {run['rrd']}")
    return "\n".join(lines)


def register(app: typer.Typer) -> None:
    @app.command("evaluate")
    def evaluate(
        scenario: Annotated[str, typer.Option(
            help="commute | ngsim | ngsim:EVENT_ID, or a comma-separated list")] = "commute",
        svo: Annotated[str, typer.Option(help="comma-separated angles in radians, numbers or pi/K")]
        = PAPER_SVO,
        fit: Annotated[str | None, typer.Option(help="fit_id of an IRL fit (default: newest)")]
        = None,
        db: Annotated[Path, typer.Option(help="DuckDB database")] = Path(DEFAULT_DB),
        pv_csv: Annotated[Path | None, typer.Option("--pv-csv", help="PV profile CSV with columns"
                                                     " t_s, speed_mps (overrides --scenario)")]
        = None,
        record: Annotated[Path | None, typer.Option(help="folder for the Rerun .rrd recordings "
                                                    "(default: recordings/ next to the db)")]
        = None,
        no_record: Annotated[bool, typer.Option("--no-record", help="write no recordings")]
        = False,
        workers: Annotated[int, typer.Option(help="worker processes (default: core count)")]
        = 0,
        store: Annotated[bool, typer.Option(help="store runs in the database")] = True,
        as_json: Annotated[bool, typer.Option("--json", help="print one JSON document")] = False,
    ) -> None:
        """Closed-loop runs of the socially compatible AV over SVO angles and scenarios."""
        try:
            angles = parse_svo_list(svo)
            scenarios = resolve_scenarios(scenario, db, pv_csv)
            loaded = load_fit(db, fit) if db.exists() or fit is not None else None
            weights, tau_h, fit_id = loaded if loaded else (DEFAULT_HUMAN_WEIGHTS,
                                                            DEFAULT_TAU_H_S, None)
            configs = [RunConfig(svo=a, weights=weights, tau_h_s=tau_h, fit_id=fit_id)
                       for a in angles]
            hook: RecordHook | None = None
            record_dir = None
            if not no_record:
                from .recording import record_run

                hook = record_run
                record_dir = record if record is not None else db.resolve().parent / \
                    "recordings"
                record_dir.mkdir(parents=True, exist_ok=True)
            n_workers = workers if workers > 0 else (os.cpu_count() or 1)
            total = len(scenarios) * len(configs)

            def progress(done: int, n: int) -> None:
                print(f"\rrun {done}/{n}", end="" if done < n else "\n", file=sys.stderr,
                      flush=True)

            print(f"evaluate: {len(scenarios)} scenario(s) x {len(configs)} angle(s) = {total} "
                  f"run(s), {min(n_workers, total)} worker(s), human model "
                  f"{fit_id or 'default weights'}", file=sys.stderr)
            results = run_matrix(scenarios, configs, workers=n_workers, record_dir=record_dir,
                                 record=hook, progress=progress)
            if store:
                with Store(db) as st:
                    store_runs(st, results)
        except SocialAVError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(exc.exit_code) from None
        doc = {"runs": [r.to_dict() for r in results],
               "human": {"weights": weights.as_dict(), "tau_h_s": tau_h, "fit_id": fit_id}}
        if as_json:
            typer.echo(json.dumps(_finite(doc), indent=2, allow_nan=False))
        else:
            typer.echo(_table(doc))


def _finite(obj: object) -> object:
    """JSON has no NaN: non-finite numbers become null."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
