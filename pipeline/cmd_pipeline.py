"""`socialav run-all`: the whole pipeline on the bundled datasets (issue 6).

1. ingest ``datasets/ngsim_synthetic_raw.txt.gz`` (NGSIM raw layout) and
   ``datasets/sim_demos.csv`` (simulator demonstrations) into ``--db``;
2. fit the human cost by max-entropy IRL on the simulator demonstrations only (the synthetic
   NGSIM followers are IDM vehicles, not people: datasets/README.md);
3. evaluate the commute and the leader of every NGSIM event at the paper's four angles
   (0, pi/12, pi/6, pi/4) with the new fit, one Rerun recording per run;
4. write the report (Tables II-III, Fig. 3-5) into ``--out``.

``--quick`` keeps the commute and the first 3 NGSIM events (and caps the held-out replay of the
fit); ``--max-steps K`` truncates every PV profile to K steps (a smoke test, not a result).
Re-running is safe: the ingest is idempotent and the report uses the newest run of each
(scenario, angle).
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import typer

from .errors import InputError, SocialAVError

DEFAULT_OUT_DB = Path("socialav-out/socialav.duckdb")
DEFAULT_OUT_REPORT = Path("socialav-out/report")
NGSIM_FILE = "ngsim_synthetic_raw.txt.gz"
DEMOS_FILE = "sim_demos.csv"
DEMOS_WHERE = "source_id IN (SELECT source_id FROM sources WHERE kind = 'sim-demos')"
QUICK_NGSIM_EVENTS = 3
QUICK_REPLAY_STEPS = 200


def bundled_datasets() -> Path:
    """The repository's ``datasets/`` folder (next to the ``pipeline`` package)."""
    return Path(__file__).resolve().parent.parent / "datasets"


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def run_all(db: Path, out: Path, *, datasets: Path, quick: bool = False,
            max_steps: int | None = None, workers: int = 0, record: bool = True) -> dict[str, str]:
    """Run the four stages; return where the outputs are. Progress lines go to stderr."""
    import numpy as np

    from .evaluate import (
        PAPER_SVO,
        RunConfig,
        parse_svo_list,
        resolve_scenarios,
        run_matrix,
        store_runs,
    )
    from .fits import fit_irl, load_fit
    from .ingest import format_summary, ingest
    from .report import build_report
    from .store import Store

    files = [datasets / NGSIM_FILE, datasets / DEMOS_FILE]
    for f in files:
        if not f.exists():
            raise InputError("bundled dataset not found (see datasets/README.md)", f)
    if max_steps is not None and max_steps < 2:
        raise InputError(f"--max-steps must be at least 2, got {max_steps}")
    db.parent.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()

    _say(f"[1/4] ingest {files[0].name}, {files[1].name} -> {db}")
    _say(format_summary(ingest(files, db=db)))

    _say("[2/4] fit-irl on the simulator demonstrations")
    t0 = time.perf_counter()
    fit = fit_irl(db, events_where=DEMOS_WHERE,
                  max_replay_steps=QUICK_REPLAY_STEPS if quick else None)
    w = fit.fit.weights
    _say(f"  fit {fit.fit_id}: acceleration {w.acceleration:.4g}, desired_speed "
         f"{w.desired_speed:.4g}, relative_speed {w.relative_speed:.4g}, relative_distance "
         f"{w.relative_distance:.4g}, tau_h {fit.fit.tau_h_s:.3f} s "
         f"({time.perf_counter() - t0:.1f} s)")

    scenarios = resolve_scenarios("commute") + resolve_scenarios("ngsim", db)
    if quick:
        scenarios = scenarios[:1 + QUICK_NGSIM_EVENTS]
    if max_steps is not None:
        scenarios = [replace(s, pv_speed_mps=s.pv_speed_mps[:max_steps + 1]) for s in scenarios]
    loaded = load_fit(db, fit.fit_id)
    assert loaded is not None
    weights, tau_h, fit_id = loaded
    configs = [RunConfig(svo=a, weights=weights, tau_h_s=tau_h, fit_id=fit_id)
               for a in parse_svo_list(PAPER_SVO)]
    n_workers = workers if workers > 0 else (os.cpu_count() or 1)
    record_dir = db.resolve().parent / "recordings"
    hook = None
    if record:
        from .recording import record_run
        hook = record_run
        record_dir.mkdir(parents=True, exist_ok=True)
    total = len(scenarios) * len(configs)
    _say(f"[3/4] evaluate {len(scenarios)} scenario(s) x {len(configs)} angle(s) = {total} "
         f"run(s), {min(n_workers, total)} worker(s)")
    t0 = time.perf_counter()

    def progress(done: int, n: int) -> None:
        print(f"\r  run {done}/{n} ({time.perf_counter() - t0:.0f} s)",
              end="" if done < n else "\n", file=sys.stderr, flush=True)

    results = run_matrix(scenarios, configs, workers=n_workers,
                         record_dir=record_dir if record else None, record=hook,
                         progress=progress)
    with Store(db) as st:
        store_runs(st, results)
    fallbacks = int(sum(np.count_nonzero(r.trace.fallback) for r in results))
    _say(f"  {len(results)} runs stored, {fallbacks} fallback step(s) in all")

    _say(f"[4/4] report -> {out}")
    rep = build_report(db, out)
    for line in rep.missing:
        _say(f"  missing: {line}")
    _say(f"done in {time.perf_counter() - t_all:.0f} s")
    where = {"db": str(db), "report": str(rep.markdown), "report_dir": str(out)}
    if record:
        where["recordings"] = str(record_dir)
    return where


def register(app: typer.Typer) -> None:
    @app.command("run-all")
    def run_all_command(
        db: Path = typer.Option(DEFAULT_OUT_DB, "--db", help="DuckDB database file."),  # noqa: B008
        out: Path = typer.Option(DEFAULT_OUT_REPORT, "--out",  # noqa: B008
                                 help="Folder for the report."),
        datasets: Path = typer.Option(None, "--datasets",  # noqa: B008
                                      help="Folder with the bundled datasets "
                                           "(default: the repository's datasets/)."),
        quick: bool = typer.Option(False, "--quick",
                                   help=f"Commute + {QUICK_NGSIM_EVENTS} NGSIM events only."),
        max_steps: int | None = typer.Option(None, "--max-steps",
                                             help="Truncate every PV profile to this many "
                                                  "steps (smoke test)."),
        workers: int = typer.Option(0, "--workers", help="Worker processes (0: core count)."),
        no_record: bool = typer.Option(False, "--no-record", help="Write no recordings."),
    ) -> None:
        """Run ingest, fit-irl, evaluate and report on the bundled datasets."""
        try:
            where = run_all(db, out, datasets=datasets or bundled_datasets(), quick=quick,
                            max_steps=max_steps, workers=workers, record=not no_record)
        except SocialAVError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(exc.exit_code) from None
        for key, value in where.items():
            typer.echo(f"{key}: {value}")
