"""`socialav ingest PATH...`: NGSIM raw files, NGSIM pairs and simulator demonstrations."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from .errors import SocialAVError
from .ingest import FORMATS, format_summary, ingest
from .store import DEFAULT_DB


def register(app: typer.Typer) -> None:
    @app.command("ingest")
    def ingest_command(
        paths: list[Path] = typer.Argument(  # noqa: B008
            ..., help="Files or folders (a pairs folder with manifest.csv) to ingest."
        ),
        fmt: str = typer.Option(
            "auto", "--format", help=f"Input format: {'|'.join(FORMATS)}."
        ),
        db: Path = typer.Option(DEFAULT_DB, "--db", help="DuckDB database file."),  # noqa: B008
        min_event_s: float = typer.Option(
            30.0, "--min-event-s", help="Shortest car-following event kept, in seconds."
        ),
    ) -> None:
        """Ingest NGSIM I-80 files and simulator demonstrations into DuckDB (SI units)."""
        console = Console(stderr=True)
        progress = Progress(
            TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn(),
            console=console, transient=True, disable=not console.is_terminal,
        )
        task = progress.add_task("ingest", total=1.0)

        def report(stage: str, fraction: float) -> None:
            progress.update(task, description=stage, completed=fraction)

        try:
            with progress:
                result = ingest(paths, db=db, fmt=fmt, min_event_s=min_event_s, progress=report)
        except SocialAVError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(exc.exit_code) from None
        typer.echo(format_summary(result), err=True)
