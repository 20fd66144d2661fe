"""`socialav fit-irl`: not yet (issue 5)."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command("fit-irl")
    def fit_irl() -> None:
        """Fit the human cost weights by max-entropy IRL (not yet)."""
        typer.echo("socialav fit-irl: not yet implemented (issue 5)", err=True)
        raise typer.Exit(3)
