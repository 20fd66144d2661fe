"""``write_report``: the paper's tables and figures of one sweep into a folder.

``write_report(db, out_dir)`` writes into ``out_dir``:

- ``table2.csv``: Table II, the commute scenario: AV-PV and HV0-AV mean gap and mean time
  headway, egoistic (phi = 0) vs prosocial (phi = pi/4), and the % difference
  100 (prosocial - egoistic) / egoistic.
- ``fig3_speed.png`` and ``fig4_gap.png``: speed (PV, AV, HV0) and gap (AV, HV0) profiles of the
  commute, egoistic vs prosocial, a row per 150 s of the run.
- ``fig5.csv`` and ``fig5_traffic.png``: the traffic mean gap and time headway (means over
  every vehicle behind the PV) of the Stackelberg AV per SVO angle, for the commute and, where
  there are NGSIM runs, the mean over the NGSIM leaders that were run at that angle with its
  bootstrap 95% band (``fig5_bands``), a row of panels per scenario.
- ``table3.csv`` and ``table3_events.csv``: Table III over the NGSIM leaders (scenarios named
  ``ngsim:<event_id>``) run at both phi = 0 and phi = pi/4 (``report.statistics``).
- ``controllers.csv``: per run, its AV controller and phi, HV0's and the platoon's gap,
  headway, min TTC, TET, RMS jerk, fuel and the string amplification (``report.controllers``);
  in report.md a table per scenario.
- ``fig_pulse_speeds.png``: the platoon's speeds under the perturbation, one panel per run of
  a scenario that declares one (``report.pulse_figure``).
- ``fallbacks.csv``: per run of the sweep, the AV's control steps, its fallback steps and
  their share, and a column per fallback kind (``report.fallbacks``).
- ``belief.csv`` and ``fig_belief.png``, of an adaptive sweep (``evaluate --adapt``) only: the
  AV's belief about HV0 over each run, from the prior through every update of the online IRL
  (``report.beliefs``, ``report.belief_figure``).
- ``sumo.csv`` and ``fig_sumo_time_space.png``, of a sweep of ``socialav sumo`` only: per
  (network, AV share, controller, phi) the mean over the seeds of throughput, speed, TTC and
  fuel with 95% intervals, and the time-space diagram (``report.sumo``,
  ``report.time_space``).
- ``report.md``: all tables in Markdown, with a line for each table that has no data, and a
  warning line under the opening when more than 1% of the sweep's steps, or of any run's,
  were fallbacks.

A report covers ONE sweep, the newest unless ``sweep_id`` names one (``report.tables``); the
comparison of several sweeps is ``report.compare_writer``. Table II, Fig. 3-5 and Table III are
the Stackelberg AV's (its SVO angle); Table III's title says when its leaders are the bundled
synthetic platoons, and a flag says when its n leaves no small p possible.
``report.md`` opens with what the sweep was: its id, fit id and the human model's weights, the
AV's and HV0's models, the step limit, the engine, and where its NGSIM leaders came from (the
ingested source files of their events); of an adaptive sweep, that it was adaptive, what HV0
was, and that the weights are the AV's prior (``report.adaptive``). Figure titles name HV0's
model when it is not the AV's own.

Each section of ``report.md`` is one ``report.section`` call (``section``: its CSVs written,
its Markdown and figures; ``no_data``: its ``No data: ...`` line and missing entry), the
sections joined in order.

The folder holds only what this report wrote: the files a report owns (``REPORT_FILES``) that
this report does not write are removed; other files in the folder are left alone. Missing data
never raises: the table says what is missing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ...controllers.params import HumanModel
from ..errors import InputError
from ..progress import Progress, no_progress
from .adaptive import hv0_note, is_adaptive
from .belief_figure import FILE as BELIEF_FIGURE
from .belief_figure import MAX_RUNS as BELIEF_RUNS
from .belief_figure import belief_figure
from .beliefs import BELIEF_CSV, belief_markdown, belief_table, true_model
from .controllers import controllers_markdown, controllers_table
from .fallbacks import fallback_table, fallback_warning
from .figures import figure5, figures_3_4
from .human_model import HUMAN_MODEL_CSV, human_model_section
from .markdown import markdown_table, sweep_lines
from .provenance import (
    OWN_DATA_NOTE,
    small_n_flag,
    synthetic_leaders,
    table3_heading,
    training_data,
)
from .pulse_figure import pulse_speeds_figure
from .reads import ReportStore
from .section import ReportSection, image, no_data, section
from .statistics import DEFAULT_N_BOOT, fig5_bands, table3
from .sumo import SUMO_CSV, TIME_SPACE_FIGURE, is_sumo, sumo_section
from .tables import choose_sweep, fig5_table, sweep_runs, table2, table3_events

DEFAULT_SEED = 20240413
# Every file a report may write; the ones a report does not write this time are removed.
REPORT_FILES = ("report.md", "table2.csv", "fig3_speed.png", "fig4_gap.png", "fig5.csv",
                "fig5_traffic.png", "table3.csv", "table3_events.csv", "fallbacks.csv",
                "controllers.csv", "fig_pulse_speeds.png")
# An adaptive sweep's files beside those; removed like them when this report does not write them.
BELIEF_FILES = (BELIEF_CSV, BELIEF_FIGURE)
# The human model section's table, when the sweep's fit stored a validation.
HUMAN_MODEL_FILES = (HUMAN_MODEL_CSV,)
# A SUMO sweep's table and time-space diagram.
SUMO_FILES = (SUMO_CSV, TIME_SPACE_FIGURE)
# The sections' titles, in report.md's order (Table III's is ``table3_heading``'s).
TABLE2 = "Table II: commute, egoistic (phi = 0) vs prosocial (phi = pi/4)"
FIG34 = "Fig. 3-4: commute speed and gap profiles"
FIG5 = "Fig. 5: traffic mean gap and time headway per SVO angle"
CONTROLLERS = "Controllers: safety, comfort, energy and string stability"
BELIEF = "Belief: the AV's estimate of HV0 over each run (online IRL)"
FALLBACKS = "Fallbacks per run"


@dataclass(frozen=True)
class ReportOutputs:
    """Where the report went and what it could not make."""

    out_dir: Path
    files: tuple[Path, ...]
    missing: tuple[str, ...]
    markdown: Path
    sweep_id: str | None = None
    sweep_ids: tuple[str, ...] = field(default=())
    removed: tuple[Path, ...] = field(default=())


def write_report(db: Path | str, out_dir: Path | str, *, sweep_id: str | None = None,
                 rng: np.random.Generator | None = None, n_boot: int = DEFAULT_N_BOOT,
                 progress: Progress = no_progress) -> ReportOutputs:
    """Write the tables (Markdown + CSV) and figures of one sweep into ``out_dir`` (the
    library side of ``socialav report``; the module docstring lists the files).

    Parameters
    ----------
    db
        The database (opened read-only).
    out_dir
        The report's folder, created if needed.
    sweep_id
        The sweep to report; default: the newest.
    rng
        The bootstrap's generator (default: seeded with ``DEFAULT_SEED``).
    n_boot
        Bootstrap resamples of Table III.

    Returns
    -------
    ReportOutputs
        The files written, what could not be made, and the report files removed.

    Raises
    ------
    InputError
        For a missing database, an ``out_dir`` that is a file, ``n_boot`` < 1, or an unknown
        ``sweep_id``.
    """
    db = Path(db)
    if not db.exists():
        raise InputError("database does not exist (run `socialav evaluate` first)", db)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError("--out: is an existing file, not a folder", out)
    if n_boot < 1:
        raise InputError(f"--n-boot must be at least 1, got {n_boot}")
    rng = rng if rng is not None else np.random.default_rng(DEFAULT_SEED)
    md = ["# socialav report", "", f"Database: `{db}`. % difference = 100 (prosocial - "
          "egoistic) / egoistic.", ""]
    progress("reading runs", 0.0)
    with ReportStore(db, read_only=True) as store:
        sweep = choose_sweep(store, sweep_id)
        if sweep is None:
            runs = sweep_runs(store, "")
            own_data = False
            md += ["No sweep in the database (run `socialav evaluate`): nothing to report.", ""]
        else:
            runs = sweep_runs(store, sweep.sweep_id)
            sumo = store.sumo_runs(sweep.sweep_id)
            runs = runs[~is_sumo(runs)]           # SUMO's runs: their own section, all seeds
            md += sweep_lines(store, sweep, pd.concat([runs, sumo[["run_id", "scenario"]]])
                              if len(sumo) else runs)
            own_data = training_data(store, sweep)[1]
        own_note = [OWN_DATA_NOTE, ""] if own_data else []
        fallbacks = fallback_table(store, runs)
        warning = fallback_warning(fallbacks)
        if warning is not None:
            md += [warning, ""]
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"--out: cannot create the folder: {exc.strerror or exc}",
                             out) from exc
        removed = tuple(out / name for name in (*REPORT_FILES, *BELIEF_FILES,
                                                *HUMAN_MODEL_FILES, *SUMO_FILES)
                        if (out / name).exists())
        for path in removed:
            path.unlink()

        t2, why = table2(store, runs)
        sections = [no_data(TABLE2, why) if t2 is None else
                    section(TABLE2, out, csvs={"table2.csv": t2},
                            lines=[markdown_table(t2), "", *own_note])]

        progress("Fig. 3-4", 0.3)
        note = hv0_note(sweep)
        figs, why = figures_3_4(store, runs, out, hv0=note)
        sections.append(section(FIG34, out, lines=[*map(image, figs), ""], figures=figs)
                        if figs else no_data(FIG34, why))

        progress("controllers", 0.5)
        controllers = controllers_table(store, runs)
        pulse = (None if controllers is None else
                 pulse_speeds_figure(store, controllers, out, hv0=note)[0])
        adaptive = is_adaptive(sweep)
        beliefs = belief_table(store, runs) if adaptive else None
        truth = true_model(store, sweep) if sweep is not None and beliefs is not None else None
        synthetic, known = synthetic_leaders(store, runs["scenario"])
        human = human_model_section(store, sweep, out)
        progress("SUMO", 0.6)
        sumo_part = sumo_section(store, None if sweep is None else sweep.sweep_id, out)

    ev = table3_events(runs)
    t3 = table3(ev, rng, n_boot)      # before Fig. 5's bands: Table III's draws come first
    f5 = fig5_table(runs)
    if f5 is None:
        sections.append(no_data(FIG5, "no commute or NGSIM runs"))
    else:
        f5 = fig5_bands(f5, runs, rng, n_boot)
        fig5 = figure5(f5, out, hv0=note)
        sections.append(section(FIG5, out, csvs={"fig5.csv": f5}, figures=[fig5],
                                lines=[markdown_table(f5), "", image(fig5, "fig5"), ""]))

    progress("Table III", 0.7)
    title3 = table3_heading(synthetic, known)
    sections.append(
        no_data(title3, "no NGSIM leader (scenario ngsim:<id>) was run at both phi = 0 and "
                "phi = pi/4") if t3 is None else
        section(title3, out, csvs={"table3.csv": t3, "table3_events.csv": ev},
                lines=table3_lines(t3, ev, n_boot, own_note)))

    if controllers is None:
        sections.append(no_data(CONTROLLERS, "no runs"))
    else:
        pulse_lines = ([] if pulse is None else
                       ["Platoon speeds under the perturbation (dashed line: its start):", "",
                        image(pulse), ""])
        sections.append(section(CONTROLLERS, out, csvs={"controllers.csv": controllers},
                                lines=[*controllers_markdown(controllers), *pulse_lines],
                                figures=[] if pulse is None else [pulse]))

    if adaptive:
        sections.append(belief_section(out, beliefs, runs, truth, note))
    if human is not None:
        sections.append(human)
    if sumo_part is not None:
        sections.append(sumo_part)

    sections.append(
        section(FALLBACKS, out, lines=["No runs, so no fallbacks to count.", ""])
        if fallbacks is None else
        section(FALLBACKS, out, csvs={"fallbacks.csv": fallbacks},
                lines=["The AV's control steps per run that came from the fallback ladder, by "
                       "kind (DESIGN.md: softened bounds, the previous plan shifted, the "
                       "egoistic plan, ...).", "",
                       markdown_table(fallbacks.drop(columns="run_id"), 2), ""]))

    md += [line for part in sections for line in part.markdown()]
    files = [path for part in sections for path in part.files]
    markdown = out / "report.md"
    markdown.write_text("\n".join(md))
    files.append(markdown)
    progress("report written", 1.0)
    missing = tuple(line for part in sections for line in part.missing)
    return ReportOutputs(out_dir=out, files=tuple(files), missing=missing,
                         markdown=markdown, sweep_id=None if sweep is None else sweep.sweep_id,
                         removed=tuple(p for p in removed if p not in files))


def table3_lines(t3: pd.DataFrame, ev: pd.DataFrame, n_boot: int,
                 own_note: list[str]) -> list[str]:
    """Table III's Markdown: the test it ran, the small-n flag, the table and its leaders."""
    flag = small_n_flag(len(ev))
    return [*own_note,
            f"Paired over {len(ev)} leaders; Wilcoxon signed-rank (two-sided) on prosocial - "
            f"egoistic; bootstrap 95% CI of the % difference of the means ({n_boot} "
            "resamples of the leaders).", "",
            *([flag, ""] if flag else []),
            markdown_table(t3, 4), "",
            "Per leader (by event id):", "", markdown_table(ev), ""]


def belief_section(out: Path, beliefs: pd.DataFrame | None, runs: pd.DataFrame,
                   truth: HumanModel | None, hv0: str) -> ReportSection:
    """The belief section of an adaptive sweep: its table, figure and the runs it draws."""
    if beliefs is None:
        return no_data(BELIEF, "no run of this sweep stored a belief (`run_beliefs`)",
                       missing="Belief: no run stored a belief")
    figure = belief_figure(beliefs, out, truth=truth, hv0=hv0)
    n_runs = beliefs["run_id"].nunique()
    drawn = ([f"The figure draws the first {BELIEF_RUNS} of the {n_runs} runs."]
             if n_runs > BELIEF_RUNS else [])
    return section(BELIEF, out, csvs={BELIEF_CSV: beliefs}, figures=[figure],
                   lines=[*belief_markdown(beliefs, runs), *drawn, image(figure, "belief"), ""])
