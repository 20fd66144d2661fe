"""Rerun recordings of closed-loop runs (one ``.rrd`` file per run), laid out for a researcher.

``record_run(result, out_dir)`` writes ``<out_dir>/<scenario>_svo<phi>_<run_id>.rrd``. Everything
is logged in columns (``send_columns``) on the timeline ``sim_time`` (seconds), so the cost is
a few milliseconds per thousand steps; nothing is subsampled. Non-finite values are never
handed to Rerun: each series is logged at its finite samples only. Entities:

- ``vehicles/<NAME>/speed``, ``/gap``, ``/accel``, ``/time_headway`` for PV, AV, HV0..HV3 (the
  PV has no gap or headway; its acceleration is the forward difference of its profile). Time
  headway is gap / speed, logged only at samples with speed >= 1 m/s (the metric's rule).
- ``solver/step_ms``, ``solver/iterations``; ``solver/fallback`` (index into
  ``controllers.loop.FALLBACK_CODES``, logged only at fallback steps) and
  ``solver/fallbacks_total`` (the running count); ``solver/br_error`` (HV0's response vs the
  AV's prediction, inf-norm of u_H, m/s^2, logged where finite: NaN means not certified) and
  ``solver/log10_br_error``; ``solver/prediction_error`` and ``solver/log10_prediction_error``
  (|u_H[0] predicted - applied|, m/s^2) when the trace has them. Rerun's plots have no log
  axis, so the log10 series carry the log scale; values below ``LOG_FLOOR`` are shown at it.
- ``road/``: a top-down road in a frame that moves with the AV (x = position - AV front
  bumper, m; y lateral): ``road/vehicles`` (each vehicle a filled 5 m x 1.8 m bar with its
  name), ``road/marks`` (lane marks fixed to the road, so motion shows), static lane edges and
  a distance scale. The default view frames +-``ROAD_VIEW_M`` around the AV.
- ``plan/``: the AV's planned speed (``plan/av_speed``), HV0's predicted best response
  (``plan/hv0_speed``), the PV preview the plan used (``plan/pv_preview``) and what HV0 then
  really did (``plan/hv0_actual``, points) over the horizon at the current step, drawn as a
  chart: x = lookahead time (s, scaled by ``plan_scale(result)``), y = -speed, so that speed
  points up in Rerun's y-down 2-D view; static axes with tick labels in s and m/s. The plans
  need ``run_scenario(..., keep_plans=True)``; without them ``plan/`` is left out.
- ``belief/<name>``: the AV's belief over time when the run adapted (``result.extra
  ["beliefs"]``: a mapping or data frame with ``t_s`` and any of the four weight names,
  ``tau_h_s``, ``ds_m``).
- ``meta``: the run's metadata and headline figures as a Markdown text document.

The default blueprint (``default_blueprint(result)``): the whole run's speed, gap (time headway
in a tab) and acceleration on top; the road, the plan and the metadata in the middle; solver
step time, iterations, fallbacks and the log10 errors (and the belief, when present) below.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
import rerun_bindings
from rerun.components import LineStrip2DBatch

from ..controllers.loop import FALLBACK_CODES, FOLLOWERS, VEHICLE_LENGTH_M, VEHICLES
from .runs import RunResult

TIMELINE = "sim_time"
MIN_HEADWAY_SPEED_MPS = 1.0
COLORS: dict[str, tuple[int, int, int]] = {
    "PV": (170, 170, 170), "AV": (235, 70, 55), "HV0": (60, 140, 240),
    "HV1": (70, 185, 100), "HV2": (245, 180, 50), "HV3": (170, 110, 220),
}
ROAD_VIEW_M = 60.0
ROAD_BEHIND_M = 400.0
ROAD_AHEAD_M = 150.0
LANE_HALF_WIDTH_M = 1.85
VEHICLE_HALF_WIDTH_M = 0.9
MARK_SPACING_M = 12.0
MARK_LENGTH_M = 3.0
LOG_FLOOR = 1e-12
BELIEF_NAMES = ("acceleration", "desired_speed", "relative_speed", "relative_distance",
                "tau_h_s", "ds_m")
TEXT_COLOR = (200, 200, 200)
GRID_COLOR = (75, 75, 75)


def recording_filename(result: RunResult) -> str:
    """``<scenario-safe>_svo<phi, 4 decimals>_<run_id>.rrd``."""
    safe = re.sub(r"[^A-Za-z0-9._-]+", "-", result.scenario).strip("-") or "run"
    return f"{safe}_svo{result.config.svo:.4f}_{result.run_id}.rrd"


def _series(rec: rr.RecordingStream, path: str, t: np.ndarray, values: np.ndarray) -> None:
    """One scalar series on ``sim_time``, at its finite samples only."""
    values = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(values)
    if not ok.any():
        return
    rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=t[ok])],
                     columns=rr.Scalars.columns(scalars=values[ok]))


def _strips(points: np.ndarray) -> pa.Array:
    """Strips of equal length (n, k, 2) as Rerun's LineStrip2D Arrow array, built from their
    offsets at once (the SDK's numpy path walks the strips in Python: about 20 ms a run for
    the road's lane marks)."""
    n, k = points.shape[0], points.shape[1]
    dt = LineStrip2DBatch._ARROW_DATATYPE
    inner = pa.FixedSizeListArray.from_arrays(
        pa.array(np.ascontiguousarray(points, dtype=np.float32).reshape(-1)), type=dt.value_type)
    return pa.ListArray.from_arrays(pa.array(np.arange(0, k * n + 1, k, dtype=np.int32)),
                                    inner, type=dt)


def _log10(values: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.log10(np.maximum(np.asarray(values, dtype=np.float64), LOG_FLOOR))


def _line_style(rec: rr.RecordingStream, path: str, name: str,
                color: tuple[int, int, int] | None = None, width: float = 1.5) -> None:
    rec.log(path, rr.SeriesLines(names=name, colors=None if color is None else [color],
                                 widths=width), static=True)


def prediction_error(result: RunResult) -> np.ndarray | None:
    """HV0's per-step prediction error from the trace, or None when the trace has none."""
    err = getattr(result.trace, "prediction_error", None)
    return None if err is None else np.asarray(err, dtype=np.float64)


def beliefs(result: RunResult) -> dict[str, np.ndarray] | None:
    """The AV's belief over time from ``result.extra["beliefs"]`` (``t_s`` plus any of
    ``BELIEF_NAMES``), or None when the run did not adapt."""
    raw = result.extra.get("beliefs") if isinstance(result.extra, Mapping) else None
    if raw is None:
        return None
    cols: Any = raw
    if "t_s" not in cols:
        return None
    out = {"t_s": np.asarray(cols["t_s"], dtype=np.float64)}
    for name in BELIEF_NAMES:
        if name in cols:
            out[name] = np.asarray(cols[name], dtype=np.float64)
    return out if len(out) > 1 and out["t_s"].size else None


# -- time series --------------------------------------------------------------------------------
def _log_vehicles(rec: rr.RecordingStream, result: RunResult) -> None:
    tr = result.trace
    t = tr.t_s
    for name in VEHICLES:
        for what in ("speed", "gap", "accel", "time_headway"):
            if name == "PV" and what in ("gap", "time_headway"):
                continue
            _line_style(rec, f"vehicles/{name}/{what}", name, COLORS[name])
    _series(rec, "vehicles/PV/speed", t, tr.pv_speed_mps)
    _series(rec, "vehicles/PV/accel", t, np.r_[np.diff(tr.pv_speed_mps) / 0.1, 0.0])
    for i, name in enumerate(FOLLOWERS):
        gap = tr.gap_m[:, i]
        speed = tr.speed_mps[:, i]
        _series(rec, f"vehicles/{name}/speed", t, speed)
        _series(rec, f"vehicles/{name}/gap", t, gap)
        _series(rec, f"vehicles/{name}/accel", t, tr.accel_mps2[:, i])
        with np.errstate(divide="ignore", invalid="ignore"):
            thw = np.where(speed >= MIN_HEADWAY_SPEED_MPS, gap / speed, np.nan)
        _series(rec, f"vehicles/{name}/time_headway", t, thw)


def _log_solver(rec: rr.RecordingStream, result: RunResult) -> None:
    tr = result.trace
    t = tr.t_s[:-1]
    _line_style(rec, "solver/step_ms", "AV step (ms)", (230, 170, 60), 1.0)
    _line_style(rec, "solver/iterations", "iterations", (120, 200, 160), 1.0)
    _line_style(rec, "solver/fallbacks_total", "fallbacks so far", (235, 70, 55), 2.0)
    rec.log("solver/fallback", rr.SeriesPoints(names="fallback kind (code)",
                                               colors=[(250, 200, 80)], marker_sizes=3.0),
            static=True)
    _line_style(rec, "solver/log10_br_error", "log10 br_error", (60, 140, 240), 1.0)
    _line_style(rec, "solver/br_error", "br_error (m/s^2)", (60, 140, 240), 1.0)
    _series(rec, "solver/step_ms", t, tr.av_step_s * 1e3)
    _series(rec, "solver/iterations", t, tr.iterations.astype(np.float64))
    fb = tr.fallback.astype(np.float64)
    _series(rec, "solver/fallbacks_total", t, np.cumsum(fb > 0).astype(np.float64))
    _series(rec, "solver/fallback", t, np.where(fb > 0, fb, np.nan))
    _series(rec, "solver/br_error", t, tr.br_error)
    _series(rec, "solver/log10_br_error", t, _log10(tr.br_error))
    err = prediction_error(result)
    if err is not None:
        _line_style(rec, "solver/prediction_error", "HV0 prediction error (m/s^2)",
                    (245, 180, 50), 1.0)
        _line_style(rec, "solver/log10_prediction_error", "log10 HV0 prediction error",
                    (245, 180, 50), 1.0)
        _series(rec, "solver/prediction_error", t, err)
        _series(rec, "solver/log10_prediction_error", t, _log10(err))


def _log_beliefs(rec: rr.RecordingStream, result: RunResult) -> None:
    belief = beliefs(result)
    if belief is None:
        return
    for name, values in belief.items():
        if name == "t_s":
            continue
        _line_style(rec, f"belief/{name}", name)
        _series(rec, f"belief/{name}", belief["t_s"], values)


# -- the plan chart -----------------------------------------------------------------------------
def plan_scale(result: RunResult) -> tuple[float, float]:
    """(x units per second of lookahead, top speed of the chart in m/s): the chart of the
    plan view is about 1.4 times wider than tall whatever the speeds."""
    top = 5.0 * math.ceil(max(result.speed_limit_mps, float(np.nanmax(result.trace.pv_speed_mps)),
                              1.0) * 1.05 / 5.0)
    horizon_s = _horizon_steps(result) * 0.1
    return 1.4 * top / max(horizon_s, 0.1), top


def _horizon_steps(result: RunResult) -> int:
    plans = result.trace.plans
    return int(plans[0].av_states.shape[0] - 1) if plans else 30


def plan_points(result: RunResult, speeds_mps: np.ndarray) -> np.ndarray:
    """The chart's points for speeds over the horizon (row j at lookahead j * 0.1 s)."""
    x_scale, _ = plan_scale(result)
    v = np.asarray(speeds_mps, dtype=np.float64)
    return np.column_stack([np.arange(v.size) * 0.1 * x_scale, -v])


def _log_plan_axes(rec: rr.RecordingStream, result: RunResult) -> None:
    x_scale, top = plan_scale(result)
    horizon_s = _horizon_steps(result) * 0.1
    x_end = horizon_s * x_scale
    step = 5.0 if top <= 40 else 10.0
    speeds = np.arange(0.0, top + 1e-9, step)
    times = np.arange(0.0, horizon_s + 1e-9, 0.5)
    grid = [[[0.0, -v], [x_end, -v]] for v in speeds[1:]]
    grid += [[[t * x_scale, 0.0], [t * x_scale, -top]] for t in times[1:]]
    rec.log("plan/axes/grid", rr.LineStrips2D(grid, colors=[GRID_COLOR], radii=0.05,
                                              draw_order=0.0), static=True)
    rec.log("plan/axes/lines", rr.LineStrips2D([[[0.0, 0.0], [x_end, 0.0]],
                                                [[0.0, 0.0], [0.0, -top]]],
                                               colors=[TEXT_COLOR], radii=0.08, draw_order=1.0),
            static=True)
    pad = 0.05 * top
    rec.log("plan/axes/time_ticks", rr.Points2D(
        [[t * x_scale, pad] for t in times], radii=0.01, colors=[TEXT_COLOR],
        labels=[f"{t:g} s" for t in times], show_labels=True), static=True)
    rec.log("plan/axes/speed_ticks", rr.Points2D(
        [[-pad, -v] for v in speeds], radii=0.01, colors=[TEXT_COLOR],
        labels=[f"{v:g}" for v in speeds], show_labels=True), static=True)
    rec.log("plan/axes/titles", rr.Points2D(
        [[x_end / 2, 2.6 * pad], [0.02 * x_end, -top - 2.2 * pad]], radii=0.01, colors=[TEXT_COLOR],
        labels=["lookahead (s)", "speed (m/s)"], show_labels=True), static=True)


def _horizon_rows(series: np.ndarray, n_rows: int, n: int) -> np.ndarray:
    """(n_rows, n + 1): row k is series[k .. k + n], NaN past the series' end."""
    padded = np.r_[np.asarray(series, dtype=np.float64), np.full(n + 1, np.nan)]
    return np.lib.stride_tricks.sliding_window_view(padded, n + 1)[:n_rows].copy()


def _log_plans(rec: rr.RecordingStream, result: RunResult) -> None:
    tr = result.trace
    plans = tr.plans
    if not plans:
        return
    _log_plan_axes(rec, result)
    n = _horizon_steps(result)
    rows = len(plans)
    t = tr.t_s[:rows]
    x_scale, _ = plan_scale(result)
    x = np.arange(n + 1) * 0.1 * x_scale

    def stacked(attr: str) -> np.ndarray:
        out = np.full((rows, n + 1), np.nan)
        for k, p in enumerate(plans):
            v = np.asarray(getattr(p, attr)[:, 1], dtype=np.float64)
            if v.shape == (n + 1,):
                out[k] = v
        return out

    pv = tr.pv_speed_mps
    preview = _horizon_rows(np.r_[pv, np.full(n + 1, pv[-1])], rows, n)
    for path, label, speeds, color in (
        ("plan/pv_preview", "PV preview", preview, COLORS["PV"]),
        ("plan/av_speed", "AV plan", stacked("av_states"), COLORS["AV"]),
        ("plan/hv0_speed", "HV0 predicted", stacked("human_states"), COLORS["HV0"]),
    ):
        rec.log(path, rr.LineStrips2D.from_fields(colors=[color], radii=0.25, labels=[label],
                                                  show_labels=False, draw_order=3.0),
                static=True)
        ok = np.isfinite(speeds).all(axis=1)
        if not ok.any():
            continue
        strips = np.stack([np.broadcast_to(x, speeds[ok].shape), -speeds[ok]], axis=-1)
        rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=t[ok])],
                         columns=rr.LineStrips2D.columns(strips=_strips(strips)))
    _log_plan_legend(rec, result)
    # What HV0 really did over the same horizon (shorter near the end of the run).
    actual = _horizon_rows(tr.speed_mps[:, tr.column("HV0")], rows, n)
    fin = np.isfinite(actual)
    counts = fin.sum(axis=1)
    rec.log("plan/hv0_actual", rr.Points2D.from_fields(colors=[(150, 200, 255)], radii=0.35,
                                                        draw_order=4.0), static=True)
    if counts.any():
        pts = np.column_stack([np.broadcast_to(x, actual.shape)[fin], -actual[fin]])
        rec.send_columns("plan/hv0_actual",
                         indexes=[rr.TimeColumn(TIMELINE, duration=t[counts > 0])],
                         columns=rr.Points2D.columns(positions=pts)
                         .partition(counts[counts > 0]))


def _log_plan_legend(rec: rr.RecordingStream, result: RunResult) -> None:
    """A legend above the chart (2-D views have none of their own)."""
    x_scale, top = plan_scale(result)
    x_end = _horizon_steps(result) * 0.1 * x_scale
    entries = (("AV plan", COLORS["AV"]), ("HV0 predicted", COLORS["HV0"]),
               ("HV0 actual", (150, 200, 255)), ("PV preview", COLORS["PV"]))
    # two rows of two entries above the chart, right of the speed axis title
    at = [(0.30 + 0.40 * (i % 2), -top * (1.17 - 0.09 * (i // 2))) for i in range(len(entries))]
    rec.log("plan/legend/lines", rr.LineStrips2D(
        [[[x * x_end, y], [(x + 0.07) * x_end, y]] for x, y in at],
        colors=[c for _, c in entries], radii=0.3, draw_order=6.0), static=True)
    rec.log("plan/legend/labels", rr.Points2D(
        [[(x + 0.22) * x_end, y - 0.035 * top] for x, y in at], radii=0.01,
        colors=[c for _, c in entries],
        labels=[name for name, _ in entries], show_labels=True, draw_order=6.0), static=True)


# -- the road -----------------------------------------------------------------------------------
def _log_road(rec: rr.RecordingStream, result: RunResult) -> None:
    tr = result.trace
    av = tr.position_m[:, 1:2]
    rel = tr.position_m - av                              # moving frame: AV front at x = 0
    ok = np.isfinite(rel)
    lengths = ok.sum(axis=1)
    r = VEHICLE_HALF_WIDTH_M
    front = rel[ok] - r
    rear = rel[ok] - VEHICLE_LENGTH_M + r
    strips = np.stack([np.column_stack([rear, np.zeros_like(rear)]),
                       np.column_stack([front, np.zeros_like(front)])], axis=1)
    names = np.broadcast_to(np.asarray(VEHICLES, dtype=object), rel.shape)[ok]
    colors = np.array([COLORS[n] for n in names], dtype=np.uint8).reshape(-1, 3)
    rec.log("road/vehicles", rr.LineStrips2D.from_fields(radii=r, show_labels=True,
                                                         draw_order=5.0), static=True)
    rec.send_columns("road/vehicles", indexes=[rr.TimeColumn(TIMELINE, duration=tr.t_s)],
                     columns=rr.LineStrips2D.columns(strips=_strips(strips), labels=list(names),
                                                     colors=colors).partition(lengths))
    # Lane marks fixed to the road: they stream backwards at the AV's speed.
    av_x = np.where(np.isfinite(av[:, 0]), av[:, 0], 0.0)
    first = np.ceil((av_x - ROAD_BEHIND_M) / MARK_SPACING_M)
    count = int((ROAD_BEHIND_M + ROAD_AHEAD_M) // MARK_SPACING_M)
    marks_x = (first[:, None] + np.arange(count)[None, :]) * MARK_SPACING_M - av_x[:, None]
    segs = np.stack([np.column_stack([marks_x.ravel(), np.zeros(marks_x.size)]),
                     np.column_stack([marks_x.ravel() + MARK_LENGTH_M, np.zeros(marks_x.size)])],
                    axis=1)
    e = LANE_HALF_WIDTH_M
    segs[:, :, 1] = e                                     # dashed line to the next lane
    rec.log("road/marks", rr.LineStrips2D.from_fields(colors=[(120, 120, 120)], radii=0.15,
                                                      draw_order=1.0), static=True)
    rec.send_columns("road/marks", indexes=[rr.TimeColumn(TIMELINE, duration=tr.t_s)],
                     columns=rr.LineStrips2D.columns(strips=_strips(segs))
                     .partition(np.full(rel.shape[0], count)))
    rec.log("road/lanes", rr.LineStrips2D(
        [[[-ROAD_BEHIND_M, -e], [ROAD_AHEAD_M, -e]], [[-ROAD_BEHIND_M, 3 * e],
                                                       [ROAD_AHEAD_M, 3 * e]]],
        colors=[(200, 200, 200)], radii=0.12, draw_order=1.0), static=True)
    ticks = np.arange(-ROAD_VIEW_M, ROAD_VIEW_M + 1e-9, 20.0)
    rec.log("road/scale", rr.Points2D(
        [[x, 3 * e + 0.8] for x in ticks], radii=0.3, colors=[TEXT_COLOR],
        labels=[f"{x:+.0f} m" if x else "AV" for x in ticks], show_labels=True), static=True)


# -- metadata -----------------------------------------------------------------------------------
def _fmt(x: Any, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}" if isinstance(x, float) else str(x)


def metadata_markdown(result: RunResult) -> str:
    """The run's metadata and headline figures (the ``meta`` document)."""
    c = result.config
    w = c.weights
    tr = result.trace
    m = result.metrics
    stats = result.solver_stats()
    counts = np.bincount(tr.fallback, minlength=len(FALLBACK_CODES))
    kinds = ", ".join(f"{FALLBACK_CODES[i]} {int(n)}" for i, n in enumerate(counts)
                      if i and n) or "none"
    lines = [
        f"# {result.scenario}, phi = {c.svo:.4f} rad ({math.degrees(c.svo):.1f} deg)",
        "",
        f"- run `{result.run_id}`" + (f", sweep `{result.sweep_id}`" if result.sweep_id else ""),
        f"- AV's human model: `{c.av_model}`; HV0: `{getattr(c, 'hv0_model', 'same')}`",
        f"- weights: acceleration {_fmt(w.acceleration)}, desired_speed "
        f"{_fmt(w.desired_speed)}, relative_speed {_fmt(w.relative_speed)}, relative_distance "
        f"{_fmt(w.relative_distance)}; tau_H {_fmt(c.tau_h_s)} s, d_s {_fmt(c.ds_m)} m",
        f"- speed limit {result.speed_limit_mps:.2f} m/s; {tr.n_steps} steps "
        f"({tr.n_steps * 0.1:.1f} s); run wall time {result.wall_s:.1f} s",
        "",
        "| vehicle | mean gap (m) | mean time headway (s) | min gap (m) |",
        "|---|---|---|---|",
    ]
    for name, v in m.vehicles.items():
        lines.append(f"| {name} | {_fmt(v.mean_gap_m)} | {_fmt(v.mean_time_headway_s)} | "
                     f"{_fmt(v.min_gap_m)} |")
    lines += [
        f"| traffic | {_fmt(m.traffic_mean_gap_m)} | {_fmt(m.traffic_mean_time_headway_s)} | |",
        "",
        f"- solver: median step {_fmt(stats['median_step_ms'])} ms, p99 "
        f"{_fmt(stats['p99_step_ms'])} ms, mean iterations {_fmt(stats['mean_iterations'])}",
        f"- fallbacks: {stats['fallbacks']} ({kinds}); codes: "
        + ", ".join(f"{i} {k}" for i, k in enumerate(FALLBACK_CODES) if i),
        f"- max br_error {_fmt(stats['max_br_error'])} m/s^2",
    ]
    err = prediction_error(result)
    if err is not None and np.isfinite(err).any():
        lines.append(f"- HV0 prediction error: median {_fmt(float(np.nanmedian(err)))}, max "
                     f"{_fmt(float(np.nanmax(err)))} m/s^2")
    return "\n".join(lines) + "\n"


# -- blueprint ----------------------------------------------------------------------------------
def _whole_run(end_s: float | None) -> rrb.TimeAxis:
    """The x axis spans the whole run (Rerun's default is a window around the cursor)."""
    end = (rrb.TimeRangeBoundary.infinite() if end_s is None
           else rrb.TimeRangeBoundary.absolute(seconds=end_s))
    return rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.absolute(seconds=0),
                                                 end=end))


def _plot(name: str, contents: list[str], end_s: float | None, *, legend: bool = True
          ) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name=name, origin="/", contents=contents,
                              axis_x=_whole_run(end_s),
                              plot_legend=rrb.PlotLegend(rrb.Corner2D.RightTop, visible=legend))


def default_blueprint(result: RunResult | None = None) -> rrb.Blueprint:
    """Whole-run vehicle series on top; road, plan and metadata in the middle; solver panels
    below (module docstring). ``result`` decides which optional panels exist."""
    end_s = float(result.trace.t_s[-1]) if result is not None else None
    speed = _plot("speed (m/s)", [f"/vehicles/{n}/speed" for n in VEHICLES], end_s)
    gap = _plot("gap (m)", [f"/vehicles/{n}/gap" for n in FOLLOWERS], end_s)
    headway = _plot("time headway (s)", [f"/vehicles/{n}/time_headway" for n in FOLLOWERS],
                    end_s)
    accel = _plot("acceleration (m/s^2)", [f"/vehicles/{n}/accel" for n in VEHICLES], end_s,
                  legend=False)
    road = rrb.Spatial2DView(
        name=f"road around the AV (+-{ROAD_VIEW_M:.0f} m, moving with it)", origin="/road",
        visual_bounds=rrb.VisualBounds2D(x_range=[-ROAD_VIEW_M, ROAD_VIEW_M],
                                         y_range=[-12.0, 12.0]))
    views: list[rrb.View | rrb.Container] = [road]
    shares = [2.2]
    if result is None or result.trace.plans:
        if result is not None:
            x_scale, top = plan_scale(result)
            x_end = _horizon_steps(result) * 0.1 * x_scale
            bounds = rrb.VisualBounds2D(x_range=[-0.12 * x_end, 1.03 * x_end],
                                        y_range=[-1.24 * top, 0.2 * top])
        else:
            bounds = None
        views.append(rrb.Spatial2DView(
            name="plan at the cursor: speed over the 3 s horizon", origin="/plan",
            visual_bounds=bounds))
        shares.append(1.6)
    views.append(rrb.TextDocumentView(name="run", origin="/meta"))
    shares.append(1.2)
    solver: list[rrb.View | rrb.Container] = [
        _plot("AV solve time per step (ms)", ["/solver/step_ms"], end_s, legend=False),
        _plot("iterations per step", ["/solver/iterations"], end_s, legend=False),
        _plot("fallbacks", ["/solver/fallbacks_total", "/solver/fallback"], end_s),
    ]
    errors = ["/solver/log10_br_error"]
    if result is None or prediction_error(result) is not None:
        errors.append("/solver/log10_prediction_error")
    solver.append(_plot("log10 error of HV0's input (m/s^2)", errors, end_s))
    if result is not None and beliefs(result) is not None:
        solver.append(_plot("AV's belief about HV0", ["/belief/**"], end_s))
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(speed, rrb.Tabs(gap, headway, name="gap | headway"), accel,
                           name="whole run"),
            rrb.Horizontal(*views, column_shares=shares, name="at the time cursor"),
            rrb.Horizontal(*solver, name="solver"),
            row_shares=[1.0, 1.25, 0.85], name="run",
        ),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="paused"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def record_run(result: RunResult, out_dir: Path) -> str:
    """Write the run's recording into ``out_dir`` (created if needed); return its path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / recording_filename(result)
    rec = rr.RecordingStream("socialav", recording_id=result.run_id)
    # The default blueprint goes in through a blueprint stream of our own, which is what
    # rec.save(path, default_blueprint=...) does, except that rerun-sdk 0.41 never
    # disconnects its stream: each recording then leaked it, with two threads (a chunk
    # batcher and a sink); a sweep's worker held two more idle threads for each run.
    # (rerun internals: pyproject keeps rerun-sdk below 0.42 until a new version is checked)
    blueprint = rr.RecordingStream._from_native(rerun_bindings.new_blueprint(
        application_id="socialav", make_default=False, make_thread_default=False,
        default_enabled=True))
    try:
        blueprint.set_time("blueprint", sequence=0)
        default_blueprint(result)._log_to_stream(blueprint)
        rerun_bindings.save(path=str(path), recording=rec.to_native(),
                            default_blueprint=blueprint.memory_recording().storage)
        rec.log("meta", rr.TextDocument(metadata_markdown(result), media_type="text/markdown"),
                static=True)
        _log_vehicles(rec, result)
        _log_solver(rec, result)
        _log_beliefs(rec, result)
        _log_plans(rec, result)
        _log_road(rec, result)
    finally:
        rec.flush()
        rec.disconnect()
        blueprint.disconnect()
        del rec, blueprint
        # dropped streams stay in rerun's registry (with their threads) until this sweep,
        # which only rr.init runs
        rerun_bindings.flush_and_cleanup_orphaned_recordings()
    return str(path)
