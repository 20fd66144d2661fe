"""The Rerun recording of one SUMO run (``socialav sumo --record DIR``): the road from above
with every vehicle, speed as colour, the AVs marked and their plans at the time cursor.

Entities, on the timeline ``sim_time`` (seconds), every 0.1 s step, nothing subsampled:

- ``road/lane`` (static): the road's centre line (the ring's circle of its built length; the
  merge's main line along x and its ramp joining at 20 degrees, from the nominal geometry);
- ``road/vehicles``: a point per vehicle in the network, coloured by speed (viridis, 0 to the
  speed limit: dark slow, yellow fast); ``road/avs``: a red ring around each AV;
- ``road/plans``: each Stackelberg AV's planned positions over its horizon (from its planned
  speeds), as a red line ahead of it; baselines plan nothing;
- ``traffic/mean_speed_mps`` and ``traffic/vehicles``: the mean speed and the count of the
  vehicles in the network; ``solver/step_ms``: the slowest AV decision of the step;
- ``meta``: the run (network, share, controller, phi, seed, humans) and its figures.

Road coordinates: the ring's position p (metres from the start of ``ring_a``) is the angle
-pi/2 + 2 pi p / L on a circle of radius L / (2 pi), counter-clockwise as netconvert builds
it; the merge's main-line position p is x = p on y = 0, and a ramp vehicle's (p < 0) lies on
the ramp's line, |p| back from the merge node.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import rerun_bindings

from ..recording.series import TIMELINE, line_strips
from ..recording.time_panel import whole_run
from .control import DT_S
from .merge_network import RAMP_ANGLE_DEG

AV_RING = (230, 40, 40)
# Sizes in the viewer's ui points (Rerun: a negative radius), so a car stays visible on a 1 km
# road at any zoom.
VEHICLE_RADIUS_UI = -4.0
AV_RING_RADIUS_UI = -7.0
LANE_RADIUS_UI = -1.5
PLAN_RADIUS_UI = -2.0


@dataclass(frozen=True)
class RecordingData:
    """What a recording draws, as long arrays over (step, vehicle) samples: step ``k``,
    vehicle id, road position [m] and speed [m/s]; the AVs' plans as {(vehicle, k): planned
    speeds v[0..N]}; the AVs' slowest decision time [s] by step; the road (``ring`` with its
    built length, or ``merge`` with the main-line position of its merge node and its main
    line's length [m]) and the speed limit; of a user's network (``user``), SUMO's x, y [m]
    and heading [degrees, 0 north, clockwise] of every sample and the lanes' shapes."""

    k: np.ndarray
    vehicle: np.ndarray
    position_m: np.ndarray
    speed_mps: np.ndarray
    plans: dict[tuple[str, int], np.ndarray]
    step_s: dict[int, float]
    network: str
    length_m: float
    speed_limit_mps: float
    total_m: float = 0.0
    xy_m: np.ndarray | None = None
    heading_deg: np.ndarray | None = None
    lanes: tuple[np.ndarray, ...] = ()


def road_xy(data: RecordingData, position_m: np.ndarray) -> np.ndarray:
    """(n, 2) road coordinates of positions (module docstring); y points down in Rerun's 2-D
    view, so the ramp is drawn at -y to come from below."""
    p = np.asarray(position_m, dtype=float)
    if data.network == "user":
        raise ValueError("a user network's positions are SUMO's x, y (RecordingData.xy_m)")
    if data.network == "ring":
        r = data.length_m / (2.0 * math.pi)
        theta = -math.pi / 2 + 2.0 * math.pi * p / data.length_m
        return np.column_stack([r * np.cos(theta), -r * np.sin(theta)])
    a = math.radians(RAMP_ANGLE_DEG)
    ramp = p < 0
    x = np.where(ramp, data.length_m + p * math.cos(a), p)
    y = np.where(ramp, -p * math.sin(a), 0.0)
    return np.column_stack([x, y])


def _lane(data: RecordingData) -> list[np.ndarray]:
    if data.network == "user":
        return [np.column_stack([lane[:, 0], -lane[:, 1]]) for lane in data.lanes]
    if data.network == "ring":
        s = np.linspace(0.0, data.length_m, 181)
        return [road_xy(data, s)]
    main = road_xy(data, np.array([0.0, data.total_m]))
    ramp = road_xy(data, np.array([-200.0, -1e-6]))     # p < 0: on the ramp, to the node
    return [main, ramp]


def _speed_colors(speed: np.ndarray, limit: float) -> np.ndarray:
    from matplotlib import colormaps

    rgba = colormaps["viridis"](np.clip(speed / max(limit, 1e-6), 0.0, 1.0))
    return (rgba[:, :3] * 255).astype(np.uint8)


def _send_points(rec: rr.RecordingStream, path: str, t: np.ndarray, xy: np.ndarray,
                 lengths: np.ndarray, **fields: Any) -> None:
    rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                     columns=rr.Points2D.columns(positions=xy, **fields).partition(lengths))


def log_sumo_run(rec: rr.RecordingStream, data: RecordingData, meta_md: str) -> None:
    """Every entity of the module docstring into ``rec``."""
    order = np.lexsort((data.vehicle.astype(str), data.k))
    k, vid = data.k[order], data.vehicle[order]
    pos, v = data.position_m[order], data.speed_mps[order]
    steps = np.unique(k)
    t = steps * DT_S
    index = np.searchsorted(steps, k)
    lengths = np.bincount(index, minlength=steps.size)
    if data.xy_m is not None:          # SUMO's x, y; Rerun's 2-D y points down
        xy = np.column_stack([data.xy_m[order, 0], -data.xy_m[order, 1]])
    else:
        xy = road_xy(data, pos)
    rec.log("meta", rr.TextDocument(meta_md, media_type="text/markdown"), static=True)
    rec.log("road/lane", rr.LineStrips2D(_lane(data), colors=[(110, 110, 110)],
                                         radii=LANE_RADIUS_UI,
                                         draw_order=0.0), static=True)
    rec.log("road/vehicles", rr.Points2D.from_fields(radii=VEHICLE_RADIUS_UI, draw_order=3.0),
            static=True)
    _send_points(rec, "road/vehicles", t, xy, lengths,
                 colors=_speed_colors(v, data.speed_limit_mps))
    is_av = np.array([str(x).startswith("av") for x in vid], dtype=bool)
    if is_av.any():
        rec.log("road/avs", rr.Points2D.from_fields(radii=AV_RING_RADIUS_UI, colors=[AV_RING],
                                                    draw_order=2.0), static=True)
        av_steps, av_counts = np.unique(k[is_av], return_counts=True)
        _send_points(rec, "road/avs", av_steps * DT_S, xy[is_av], av_counts)
    if data.plans:
        heading = None if data.heading_deg is None else data.heading_deg[order]
        _log_plans(rec, data, k, vid, pos, xy, heading)
    mean_v = np.bincount(index, weights=v, minlength=steps.size) / np.maximum(lengths, 1)
    rec.send_columns("traffic/mean_speed_mps", indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                     columns=rr.Scalars.columns(scalars=mean_v))
    rec.send_columns("traffic/vehicles", indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                     columns=rr.Scalars.columns(scalars=lengths.astype(float)))
    if data.step_s:
        ks = np.array(sorted(data.step_s))
        rec.send_columns("solver/step_ms",
                         indexes=[rr.TimeColumn(TIMELINE, duration=ks * DT_S)],
                         columns=rr.Scalars.columns(
                             scalars=np.array([data.step_s[x] for x in ks]) * 1e3))


def _log_plans(rec: rr.RecordingStream, data: RecordingData, k: np.ndarray, vid: np.ndarray,
               pos: np.ndarray, xy: np.ndarray, heading: np.ndarray | None) -> None:
    where = {(str(v), int(s)): i for i, (v, s) in enumerate(zip(vid, k, strict=True))}
    by_step: dict[int, list[np.ndarray]] = {}
    for (v, s), speeds in sorted(data.plans.items(), key=lambda item: item[0][1]):
        if (v, s) not in where:
            continue
        i = where[(v, s)]
        along = np.concatenate([[0.0], np.cumsum(speeds[:-1]) * DT_S])
        if heading is None:
            strip = road_xy(data, pos[i] + along)
        else:                               # along the heading (0 north, clockwise)
            a = math.radians(float(heading[i]))
            strip = xy[i] + along[:, None] * np.array([math.sin(a), -math.cos(a)])
        by_step.setdefault(s, []).append(strip)
    if not by_step:
        return
    steps = np.array(sorted(by_step))
    strips = np.stack([strip for s in steps for strip in by_step[int(s)]])
    rec.log("road/plans", rr.LineStrips2D.from_fields(colors=[AV_RING], radii=PLAN_RADIUS_UI,
                                                      draw_order=4.0), static=True)
    rec.send_columns("road/plans", indexes=[rr.TimeColumn(TIMELINE, duration=steps * DT_S)],
                     columns=rr.LineStrips2D.columns(strips=line_strips(strips)).partition(
                         np.array([len(by_step[int(s)]) for s in steps])))


def road_bounds(data: RecordingData) -> rrb.VisualBounds2D:
    """The whole road with a margin: the ring's circle, or the merge's main line and ramp."""
    xy = np.concatenate(_lane(data))
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    pad = 0.08 * float(max(hi - lo))
    return rrb.VisualBounds2D(x_range=[float(lo[0]) - pad, float(hi[0]) + pad],
                              y_range=[float(lo[1]) - pad, float(hi[1]) + pad])


def blueprint(data: RecordingData) -> rrb.Blueprint:
    """The road on the left (the whole road in view), the run's text and time series on the
    right; the time series over the whole run; the recording opens playing, looping."""
    axis = whole_run(float(data.k.max()) * DT_S if data.k.size else None)
    return rrb.Blueprint(rrb.Horizontal(
        rrb.Spatial2DView(name="road (speed as colour, AVs ringed red, their plans red)",
                          origin="/road", visual_bounds=road_bounds(data)),
        rrb.Vertical(rrb.TextDocumentView(name="run", origin="/meta"),
                     rrb.TimeSeriesView(name="traffic mean speed (m/s)",
                                        origin="/traffic/mean_speed_mps", axis_x=axis),
                     rrb.TimeSeriesView(name="vehicles in the network",
                                        origin="/traffic/vehicles", axis_x=axis),
                     rrb.TimeSeriesView(name="slowest AV decision (ms)",
                                        origin="/solver/step_ms", axis_x=axis)),
        column_shares=[3, 2]),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="playing",
                      loop_mode="all"), collapse_panels=True)


def recording_name(network: str, controller: str, share: float, svo: float, seed: int,
                   run_id: str) -> str:
    """``sumo-<network>_<controller>_share<share>_svo<phi>_seed<seed>_<run_id>.rrd``."""
    safe = re.sub(r"[^A-Za-z0-9._-]+", "-", controller).strip("-") or "controller"
    return f"sumo-{network}_{safe}_share{share:.3f}_svo{svo:.4f}_seed{seed}_{run_id}.rrd"


def write_recording(path: Path, run_id: str, data: RecordingData, meta_md: str) -> str:
    """Write the recording to ``path`` (the stream opened and closed as
    ``pipeline.recording.stream.record_run`` does); returns the path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("socialav", recording_id=run_id)
    bp = rr.RecordingStream._from_native(rerun_bindings.new_blueprint(
        application_id="socialav", make_default=False, make_thread_default=False,
        default_enabled=True))
    try:
        bp.set_time("blueprint", sequence=0)
        blueprint(data)._log_to_stream(bp)
        rerun_bindings.save(path=str(path), recording=rec.to_native(),
                            default_blueprint=bp.memory_recording().storage)
        log_sumo_run(rec, data, meta_md)
    finally:
        rec.flush()
        rec.disconnect()
        bp.disconnect()
        del rec, bp
        rerun_bindings.flush_and_cleanup_orphaned_recordings()
    return str(path)


def meta_markdown(doc: dict[str, Any]) -> str:
    """The ``meta`` document of a run from its JSON (``SumoRunResult.to_dict``)."""
    m = doc["metrics"]
    phi = "-" if doc["av_controller"] != "stackelberg" else f"{doc['svo']:.4f}"

    def num(x: Any, spec: str) -> str:
        return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else \
            format(x, spec)

    rows = [("network", doc["network"]), ("AV share", f"{doc['av_share']:.3f}"),
            ("AVs", str(len(doc["av_ids"]))), ("controller", doc["av_controller"]),
            ("phi", phi), ("seed", str(doc["seed"])), ("humans", doc["human"]["spec"]),
            ("AV's model of the human behind", doc["av_model"]),
            ("warm-up", f"{doc['warmup_s']:g} s"),
            ("mean speed", f"{num(m['mean_speed_mps'], '.2f')} m/s"),
            ("speed std", f"{num(m['speed_std_mps'], '.2f')} m/s"),
            ("throughput", f"{num(m['throughput_veh_h'], '.0f')} veh/h"),
            ("min TTC", f"{num(m['min_ttc_s'], '.2f')} s"),
            ("fuel", f"{num(m['fuel_l_per_100km'], '.2f')} L/100 km"),
            ("collisions / teleports", f"{m['collisions']} / {m['teleports']}"),
            ("AV fallbacks", f"{doc['solver']['fallbacks']} of {doc['solver']['decisions']}")]
    table = ["| | |", "|---|---|", *(f"| {a} | {b} |" for a, b in rows)]
    return "\n".join([f"# SUMO run {doc['run_id']}", "", *table, "",
                      "Figures after the warm-up. Road: speed as colour (viridis, 0 to the "
                      "speed limit), AVs ringed red, their plans as red lines."])
