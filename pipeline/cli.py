"""The `socialav` command line: each command parses, calls one library function, prints."""

from __future__ import annotations

import typer

from . import cmd_evaluate, cmd_fit_irl, cmd_ingest, cmd_pipeline, cmd_report

app = typer.Typer(
    name="socialav",
    help="Socially compatible AV control in mixed traffic (Ozkan & Ma): ingest, fit, evaluate.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

cmd_ingest.register(app)
cmd_fit_irl.register(app)
cmd_evaluate.register(app)
cmd_pipeline.register(app)
cmd_report.register(app)


def main() -> None:
    """Console-script entry point."""
    app()
