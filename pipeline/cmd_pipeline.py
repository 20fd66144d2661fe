"""`socialav run-all`: the whole pipeline on the bundled datasets (not yet, issue 6)."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command("run-all")
    def run_all() -> None:
        """Run ingest, fit-irl, evaluate and report on the bundled datasets (not yet)."""
        typer.echo("socialav run-all: not yet implemented (issue 6)", err=True)
        raise typer.Exit(3)
