"""What every command of the CLI layer shares: error discipline, progress on stderr, JSON.

Only the CLI layer (``cli.py``, ``cmd_*.py``) writes to the terminal.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, TextColumn, TimeElapsedColumn
from rich.progress import Progress as RichProgress

from .errors import SocialAVError

PLAIN_INTERVAL_S = 5.0

DbOption = Annotated[Path, typer.Option("--db", help="DuckDB database file.")]


@contextmanager
def user_errors() -> Iterator[None]:
    """A ``SocialAVError`` becomes one line on stderr and its exit code (no traceback)."""
    try:
        yield
    except SocialAVError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(exc.exit_code) from None


class ProgressPrinter:
    """A ``Progress`` callback on stderr: a transient bar on a terminal; otherwise one plain
    line at most every ``PLAIN_INTERVAL_S`` seconds (none for a call that ends sooner).
    ``note(text)`` prints a line that stays (a stage's summary)."""

    def __init__(self, label: str) -> None:
        self._console = Console(stderr=True)
        self._label = label
        self._started = time.monotonic()
        self._printed_at = self._started
        self._bar: RichProgress | None = None
        if self._console.is_terminal:
            self._bar = RichProgress(TextColumn("{task.description}"), BarColumn(),
                                     TimeElapsedColumn(), console=self._console, transient=True)
            self._task = self._bar.add_task(label, total=1.0)

    def __call__(self, stage: str, fraction: float) -> None:
        if self._bar is not None:
            line = stage.strip().splitlines()[0] if stage.strip() else self._label
            self._bar.update(self._task, description=line, completed=fraction)
            return
        now = time.monotonic()
        if now - self._printed_at >= PLAIN_INTERVAL_S:
            self._printed_at = now
            print(f"{self._label}: {stage.strip()} ({now - self._started:.0f} s)",
                  file=sys.stderr, flush=True)

    def note(self, text: str) -> None:
        if self._bar is not None:
            self._bar.console.print(text, markup=False, highlight=False)
        else:
            print(text, file=sys.stderr, flush=True)


@contextmanager
def stderr_progress(label: str) -> Iterator[ProgressPrinter]:
    """A ``ProgressPrinter`` for the duration of one command (the bar is removed after)."""
    printer = ProgressPrinter(label)
    if printer._bar is None:
        yield printer
        return
    with printer._bar:
        yield printer


def finite_json(obj: Any) -> Any:
    """JSON has no NaN: non-finite numbers become null, tuples lists."""
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_json(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def echo_json(doc: Any) -> None:
    """One JSON document on stdout (non-finite numbers as null)."""
    typer.echo(json.dumps(finite_json(doc), indent=2, allow_nan=False))
