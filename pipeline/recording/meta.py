"""The recording's ``meta`` document: the run's metadata and headline figures in Markdown."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ...controllers.params import DT_S
from ..engine import RunResult
from ..fallbacks import counts_by_kind, fallback_summary
from .series import av_solves, prediction_error, vehicle_names

STACKELBERG = "stackelberg"
# the gap table's columns: (header, what it is), the headers short so the table fits the run
# panel (TABLE_WIDTH_CHARS); the key line under the table spells them out
GAP_COLUMNS: tuple[tuple[str, str], ...] = (
    ("gap (m)", "mean gap"), ("min (m)", "min gap"), ("THW (s)", "mean time headway"))
# the studies' per-vehicle metrics: (as_dict key, column header, what it is)
STUDY_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("min_ttc_s", "TTC (s)", "min time to collision (- never closed in)"),
    ("rms_jerk_mps3", "jerk (m/s^3)", "RMS jerk"),
    ("fuel_l_per_100km", "L/100 km", "fuel (- did not move)"))
# the longest table line (Markdown source, pipes included) the run panel shows whole at a
# third of a 1280 px window
TABLE_WIDTH_CHARS = 48


def _fmt(x: Any, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}" if isinstance(x, float) else str(x)


def av_controller(result: RunResult) -> str:
    """The AV's controller as the run's config names it (``stackelberg`` or a baseline)."""
    return result.config.av_controller


def _relaxed_note(planned_ds_m: float | None, believed_ds_m: float,
                  planned_bound_mps: float | None = None,
                  believed_bound_mps: float | None = None) -> str:
    """The d_s and v_max the AV planned with at the end, where HV0 kept a smaller gap or drove
    faster than believed (``controllers.bilevel.relaxation``)."""
    notes = []
    if planned_ds_m is not None and planned_ds_m < believed_ds_m:
        notes.append(f"planned with d_s {_fmt(planned_ds_m)} m by the end: HV0 kept a smaller "
                     f"gap")
    if planned_bound_mps is not None and believed_bound_mps is not None and \
            planned_bound_mps > believed_bound_mps:
        notes.append(f"planned with v_max {_fmt(planned_bound_mps)} m/s by the end, believed "
                     f"{_fmt(believed_bound_mps)}: HV0 drove faster")
    return f" ({'; '.join(notes)})" if notes else ""


def _study_values(vehicle: Any) -> dict[str, Any] | None:
    """A vehicle's studies' metrics (``STUDY_COLUMNS``) when its record has them."""
    as_dict = getattr(vehicle, "as_dict", None)
    if as_dict is None:
        return None
    values = as_dict()
    return values if all(key in values for key, _, _ in STUDY_COLUMNS) else None


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
            *("| " + " | ".join(r) + " |" for r in rows)]


def _key(columns: tuple[tuple[str, str], ...]) -> str:
    return "; ".join(f"{head}: {what}" for head, what in columns)


def vehicle_tables(result: RunResult) -> list[str]:
    """Narrow tables (``TABLE_WIDTH_CHARS``), each with a key line: gaps and headways, then
    the studies' safety, comfort and energy metrics when every vehicle's record has them."""
    m = result.metrics
    rows = [[name, _fmt(v.mean_gap_m), _fmt(v.min_gap_m), _fmt(v.mean_time_headway_s)]
            for name, v in m.vehicles.items()]
    rows.append(["traffic", _fmt(m.traffic_mean_gap_m), "",
                 _fmt(m.traffic_mean_time_headway_s)])
    lines = [*_table(["vehicle", *(head for head, _ in GAP_COLUMNS)], rows), "",
             _key(GAP_COLUMNS)]
    studies = {name: _study_values(v) for name, v in m.vehicles.items()}
    if studies and all(s is not None for s in studies.values()):
        lines += ["", *_table(["vehicle", *(head for _, head, _ in STUDY_COLUMNS)],
                              [[name, *(_fmt(values[key], 3) for key, _, _ in STUDY_COLUMNS)]
                               for name, values in studies.items() if values is not None]),
                  "", _key(tuple((head, what) for _, head, what in STUDY_COLUMNS))]
    return lines


def _solver_lines(result: RunResult) -> list[str]:
    stats = result.solver_stats()
    tr = result.trace
    if not av_solves(result):
        return [f"- AV step: median {_fmt(stats['median_step_ms'])} ms, p99 "
                f"{_fmt(stats['p99_step_ms'])} ms (no optimizer: no iterations, fallbacks or "
                "br_error)"]
    lines = [f"- solver: median step {_fmt(stats['median_step_ms'])} ms, p99 "
             f"{_fmt(stats['p99_step_ms'])} ms, mean iterations {_fmt(stats['mean_iterations'])}",
             f"- {fallback_summary(counts_by_kind(tr.fallback), tr.n_steps)}",
             f"- max br_error {_fmt(stats['max_br_error'])} m/s^2"]
    err = prediction_error(result)
    if err is not None:
        lines.append(f"- HV0 prediction error: median {_fmt(float(np.nanmedian(err)))}, max "
                     f"{_fmt(float(np.nanmax(err)))} m/s^2")
    return lines


def metadata_markdown(result: RunResult) -> str:
    """The run's metadata and headline figures (the ``meta`` document): the title, then the
    tables per vehicle (gaps; the studies' min TTC, RMS jerk and fuel when the metrics have
    them) so they show without scrolling, then the AV's controller, the human model, the
    platoon, string amplification and the AV's solver figures."""
    c = result.config
    w = c.human.weights
    tr = result.trace
    m = result.metrics
    controller = av_controller(result)
    stackelberg = controller == STACKELBERG
    # a level-4 heading: one line in the run panel, more room for the table below it
    title = (f"#### {result.scenario}: AV {controller}, phi = {c.svo:.4f} rad "
             f"({math.degrees(c.svo):.1f} deg)" if stackelberg
             else f"#### {result.scenario}: AV {controller} (no SVO angle)")
    hv0 = (f"HV0 `{c.hv0_model}`" if "HV0" in tr.names
           else "no HV0 in the platoon")
    who = (f"- AV controller `{controller}`; its human model `{c.av_model}`; {hv0}"
           if stackelberg else f"- AV controller `{controller}` (plans nothing, predicts no "
           f"human); {hv0}, human model `{c.av_model}`")
    lines = [
        title,
        "",
        *vehicle_tables(result),
        "",
        f"- run `{result.run_id}`" + (f", sweep `{result.sweep_id}`" if result.sweep_id else ""),
        who,
        f"- weights: acceleration {_fmt(w.acceleration)}, desired_speed "
        f"{_fmt(w.desired_speed)}, relative_speed {_fmt(w.relative_speed)}, relative_distance "
        f"{_fmt(w.relative_distance)}; tau_H {_fmt(c.human.tau_h_s)} s, d_s {_fmt(c.human.ds_m)} m"
        + (_relaxed_note(result.extra.get("planned_ds_m"), c.human.ds_m,
                         result.extra.get("planned_speed_bound_mps"),
                         result.extra.get("believed_speed_bound_mps")) if stackelberg else ""),
        f"- platoon ({len(vehicle_names(result))} vehicles, front to back): "
        + ", ".join(vehicle_names(result)),
        f"- speed limit {result.speed_limit_mps:.2f} m/s; {tr.n_steps} steps "
        f"({tr.n_steps * DT_S:.1f} s); run wall time {result.wall_s:.1f} s",
    ]
    amp = m.string_amplification
    if amp is not None:
        peak = m.string_amplification_peak
        lines.append(f"- string amplification (last follower / PV): L2 {_fmt(amp, 3)}, peak "
                     f"{_fmt(peak, 3)}")
    lines += _solver_lines(result)
    return "\n".join(lines) + "\n"
