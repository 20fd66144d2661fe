"""The one progress contract of the library: ``progress(stage, fraction)``.

Library calls take a ``Progress`` callback and report what they are doing (``stage``, a short
human-readable line) and how far they are (``fraction`` of the call's whole work, 0 to 1).
They never print; the CLI decides how to show it (``cmd_common.ProgressPrinter``).
"""

from __future__ import annotations

from collections.abc import Callable

Progress = Callable[[str, float], None]


def no_progress(_stage: str, _fraction: float) -> None:
    """The default callback: report nothing."""


def no_note(_text: str) -> None:
    """The default for a ``note`` callback (a stage's summary line): drop it."""


def within(progress: Progress, start: float, end: float, prefix: str = "") -> Progress:
    """A callback for one part of a longer call: its fractions map onto [start, end] of the
    whole, and its stage lines get ``prefix``."""

    def report(stage: str, fraction: float) -> None:
        progress(prefix + stage, start + (end - start) * min(max(fraction, 0.0), 1.0))

    return report
