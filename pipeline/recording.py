"""Rerun recordings of closed-loop runs (one ``.rrd`` file per run).

``record_run(result, out_dir)`` writes ``<out_dir>/<scenario>_svo<phi>_<run_id>.rrd``. Everything
is logged in columns (``send_columns``) on the timeline ``sim_time`` (seconds), so the cost is
a few milliseconds per thousand steps; nothing is subsampled. Layout of the recording:

- ``vehicles/<NAME>/speed``, ``/gap``, ``/accel``, ``/time_headway`` for PV, AV, HV0..HV3 (the
  PV has no gap or headway; its acceleration is the forward difference of its profile). Time
  headway is gap / speed, logged only at samples with speed >= 1 m/s (the metric's rule).
- ``solver/step_ms``, ``solver/iterations``, ``solver/fallback`` (index into
  ``controllers.loop.FALLBACK_CODES``, 0 = none), ``solver/br_error`` (logged only where finite:
  NaN means the step was not certified).
- ``plan/av_speed`` and ``plan/hv0_speed``: at each step, the AV's planned speed and HV0's
  predicted best-response speed over the horizon, as a 2-D line strip in (lookahead steps of
  0.1 s, m/s); ``plan/pv_preview`` is the PV speed preview the plan used. They need the plans
  (``run_scenario(..., keep_plans=True)``); without them the ``plan/`` entities are left out.
- ``road/vehicles``: the six vehicles as boxes on a straight road, in a frame that moves with
  the AV (x = position - AV position, m; y = 0), and static lane lines under ``road/lanes``.

Non-finite values are never handed to Rerun: each series is logged at its finite samples only.
The default blueprint opens on the speed and gap time series, the road view, the plan view and
the solver series.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..controllers.loop import FOLLOWERS, VEHICLE_LENGTH_M, VEHICLES
from .runs import RunResult

TIMELINE = "sim_time"
MIN_HEADWAY_SPEED_MPS = 1.0
COLORS: dict[str, tuple[int, int, int]] = {
    "PV": (150, 150, 150), "AV": (230, 60, 50), "HV0": (40, 120, 230),
    "HV1": (60, 170, 90), "HV2": (240, 170, 40), "HV3": (150, 90, 200),
}
ROAD_BEHIND_M = 300.0
ROAD_AHEAD_M = 80.0
LANE_HALF_WIDTH_M = 1.85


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


def _styles(rec: rr.RecordingStream) -> None:
    for name in VEHICLES:
        for what in ("speed", "gap", "accel", "time_headway"):
            if name == "PV" and what in ("gap", "time_headway"):
                continue
            rec.log(f"vehicles/{name}/{what}",
                    rr.SeriesLines(names=name, colors=[COLORS[name]], widths=1.5), static=True)
    for what in ("step_ms", "iterations", "fallback", "br_error"):
        rec.log(f"solver/{what}", rr.SeriesLines(names=what, widths=1.0), static=True)


def _log_vehicles(rec: rr.RecordingStream, result: RunResult) -> None:
    tr = result.trace
    t = tr.t_s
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
    _series(rec, "solver/step_ms", t, tr.av_step_s * 1e3)
    _series(rec, "solver/iterations", t, tr.iterations.astype(np.float64))
    _series(rec, "solver/fallback", t, tr.fallback.astype(np.float64))
    _series(rec, "solver/br_error", t, tr.br_error)


def _strips(t: np.ndarray, speeds: list[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Finite (lookahead step, speed) strips and their step times."""
    keep_t: list[float] = []
    strips: list[np.ndarray] = []
    for tk, v in zip(t, speeds, strict=True):
        v = np.asarray(v, dtype=np.float64)
        if v.size < 2 or not np.all(np.isfinite(v)):
            continue
        keep_t.append(float(tk))
        strips.append(np.column_stack([np.arange(v.size, dtype=np.float64), v]))
    return np.asarray(keep_t, dtype=np.float64), strips


def _log_plans(rec: rr.RecordingStream, result: RunResult) -> None:
    tr = result.trace
    plans = tr.plans
    if not plans:
        return
    t = tr.t_s[:len(plans)]
    n = plans[0].av_states.shape[0] - 1
    pv = tr.pv_speed_mps
    previews = [np.r_[pv[k:k + n + 1], np.full(max(0, k + n + 1 - pv.size), pv[-1])]
                for k in range(len(plans))]
    for path, speeds, color in (
        ("plan/pv_preview", previews, COLORS["PV"]),
        ("plan/av_speed", [p.av_states[:, 1] for p in plans], COLORS["AV"]),
        ("plan/hv0_speed", [p.human_states[:, 1] for p in plans], COLORS["HV0"]),
    ):
        rec.log(path, rr.LineStrips2D.from_fields(colors=[color], radii=0.08), static=True)
        times, strips = _strips(t, speeds)
        if not strips:
            continue
        rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=times)],
                         columns=rr.LineStrips2D.columns(strips=strips))


def _log_road(rec: rr.RecordingStream, result: RunResult) -> None:
    tr = result.trace
    rel = tr.position_m - tr.position_m[:, 1:2]           # moving frame: AV front at x = 0
    centers = np.zeros((rel.shape[0] * rel.shape[1], 3))
    centers[:, 0] = (rel - VEHICLE_LENGTH_M / 2).ravel()
    centers[:, 2] = 0.75
    ok = np.isfinite(centers).all(axis=1).reshape(rel.shape)
    lengths = ok.sum(axis=1)
    rec.log("road/vehicles", rr.Boxes3D.from_fields(
        half_sizes=[[VEHICLE_LENGTH_M / 2, 0.9, 0.75]] * len(VEHICLES),
        colors=[COLORS[n] for n in VEHICLES], labels=list(VEHICLES),
        fill_mode="solid"), static=True)
    rec.send_columns("road/vehicles", indexes=[rr.TimeColumn(TIMELINE, duration=tr.t_s)],
                     columns=rr.Boxes3D.columns(centers=centers[ok.ravel()]).partition(lengths))
    y = LANE_HALF_WIDTH_M
    rec.log("road/lanes", rr.LineStrips3D(
        [[[-ROAD_BEHIND_M, -y, 0.0], [ROAD_AHEAD_M, -y, 0.0]],
         [[-ROAD_BEHIND_M, y, 0.0], [ROAD_AHEAD_M, y, 0.0]]],
        colors=[(200, 200, 200)]), static=True)


def default_blueprint() -> rrb.Blueprint:
    """Speed and gap time series on top; road, plan and solver views below."""
    speed = rrb.TimeSeriesView(name="speed (m/s)", origin="/vehicles",
                               contents=[f"/vehicles/{n}/speed" for n in VEHICLES])
    gap = rrb.TimeSeriesView(name="gap (m)", origin="/vehicles",
                             contents=[f"/vehicles/{n}/gap" for n in FOLLOWERS])
    headway = rrb.TimeSeriesView(name="time headway (s)", origin="/vehicles",
                                 contents=[f"/vehicles/{n}/time_headway" for n in FOLLOWERS])
    road = rrb.Spatial3DView(name="road (AV frame)", origin="/road")
    plan = rrb.Spatial2DView(name="plan: speed over the horizon", origin="/plan")
    solver_time = rrb.TimeSeriesView(name="solver step (ms)", origin="/solver",
                                     contents=["/solver/step_ms"])
    solver_other = rrb.TimeSeriesView(name="solver iterations / fallback / br_error",
                                      origin="/solver",
                                      contents=["/solver/iterations", "/solver/fallback",
                                                "/solver/br_error"])
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(speed, gap),
            rrb.Horizontal(road, plan),
            rrb.Horizontal(solver_time, solver_other, headway),
        ),
        collapse_panels=False,
    )


def record_run(result: RunResult, out_dir: Path) -> str:
    """Write the run's recording into ``out_dir`` (created if needed); return its path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / recording_filename(result)
    rec = rr.RecordingStream("socialav", recording_id=result.run_id)
    rec.save(path, default_blueprint=default_blueprint())
    try:
        rec.log("meta", rr.TextDocument(
            f"scenario {result.scenario}\nsvo {result.config.svo:.6f} rad\n"
            f"fit {result.config.fit_id or 'default weights'}\n"
            f"speed limit {result.speed_limit_mps:.2f} m/s\nsteps {result.trace.n_steps}"),
            static=True)
        _styles(rec)
        _log_vehicles(rec, result)
        _log_solver(rec, result)
        _log_plans(rec, result)
        _log_road(rec, result)
    finally:
        rec.flush()
        rec.disconnect()
    return str(path)
