"""`socialav ingest`: not yet (issue 4)."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command("ingest")
    def ingest() -> None:
        """Ingest NGSIM I-80 files and simulator demonstrations into DuckDB (not yet)."""
        typer.echo("socialav ingest: not yet implemented (issue 4)", err=True)
        raise typer.Exit(3)
