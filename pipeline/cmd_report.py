"""`socialav report`: Tables II-III and Fig. 3-5 of the paper from the stored runs."""

from __future__ import annotations

from pathlib import Path

import typer

from .errors import SocialAVError
from .report import DEFAULT_N_BOOT, DEFAULT_SEED, build_report
from .store import DEFAULT_DB

DEFAULT_REPORT_DIR = Path("report")


def register(app: typer.Typer) -> None:
    @app.command("report")
    def report_command(
        db: Path = typer.Option(DEFAULT_DB, "--db", help="DuckDB database file."),  # noqa: B008
        out: Path = typer.Option(DEFAULT_REPORT_DIR, "--out",  # noqa: B008
                                 help="Folder for report.md, the CSV tables and the PNGs."),
        seed: int = typer.Option(DEFAULT_SEED, "--seed", help="Seed of the bootstrap."),
        n_boot: int = typer.Option(DEFAULT_N_BOOT, "--n-boot", help="Bootstrap resamples."),
    ) -> None:
        """Write the paper's tables (Markdown + CSV) and figures (PNG) from the stored runs."""
        import numpy as np

        try:
            result = build_report(db, out, rng=np.random.default_rng(seed), n_boot=n_boot)
        except SocialAVError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(exc.exit_code) from None
        for line in result.missing:
            typer.echo(f"missing: {line}", err=True)
        typer.echo(f"report: {result.markdown}", err=True)
        for path in result.files:
            typer.echo(str(path))
