"""The merge's runs of ``socialav sumo --network merge``: the matrix (``merge_jobs``) and one
run reduced to its figures (``run_merge_job``), after the warm-up.

Defaults derived from the network, not tuned per run:

- FollowerStopper's command speed U is the humans' critical speed, the speed of their
  largest steady-state flow on one lane (``humans.critical_speed``: 18.36 m/s for the default
  IDM at the 30 m/s limit), the speed at which the downstream lane carries the most traffic.
- The warm-up (``merge_warmup_s``): 60 s (the main line is 1 km: a vehicle at 20 m/s crosses
  it in 50 s), or half the run when the run is shorter than 120 s.

The per-run figures (``merge_figures``) carry the ring's names (``metrics``): ``mean_speed_mps``
and ``speed_std_mps`` pooled over every vehicle in the network and sample after the warm-up;
``throughput_veh_h``, socialav's count of the vehicles whose main-line position passes the
detector's after the warm-up, per hour, and ``sumo_throughput_veh_h``, the same from SUMO's
induction loop (the vehicles it reported after the warm-up); ``min_ttc_s`` and
``fuel_l_per_100km`` over every vehicle's samples after the warm-up; ``vehicles_inserted``,
``insertion_backlog`` (vehicles whose departure had come but SUMO could not insert by the end:
the entrances were blocked) and ``av_share_inserted`` (the AVs' share of the inserted
vehicles); ``virtual_leader_steps`` (AV steps that followed a merging vehicle mapped onto the
highway, ``merge_control``) and ``junction_slowdowns`` (AV steps SUMO's right of way held below
the command, ``open_road``), ``far_leader_steps`` (Stackelberg AV steps behind the far
leader's stand-in, ``open_road``), ``emergency_brakes`` (AV steps the emergency brake
overrode, ``open_road``); collisions and teleports as on the ring. Per vehicle
(``vehicles``): the studies' metrics of every vehicle with at least ``MIN_SAMPLES`` samples
after the warm-up.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Sequence
from typing import Any

import numpy as np

from ...controllers.metrics import VehicleMetrics
from ...controllers.metrics.settings import DEFAULT_METRIC_SETTINGS
from ...controllers.params import HumanModel
from .control import DT_S, STACKELBERG
from .humans import HumanDriver, critical_speed
from .merge_control import MergeJob, MergeTrace, simulate_merge
from .merge_network import MergeNetwork
from .metrics import GASOLINE_DENSITY_G_PER_L, series_metrics, ssm_figures
from .records import SumoRunResult, adaptation_doc, solver_stats, with_recording
from .trajectory import merge_recording_data, merge_trajectory

MERGE_WARMUP_S = 60.0
MIN_SAMPLES = 10
HUMANS_ONLY = "none"


def merge_warmup_s(steps: int) -> float:
    """60 s, or half the run for runs shorter than 120 s (module docstring)."""
    return min(MERGE_WARMUP_S, 0.5 * steps * DT_S)


def merge_jobs(net: MergeNetwork, human: HumanDriver, *, shares: Sequence[float],
               controllers: Sequence[str], angles: Sequence[float], seeds: Sequence[int],
               steps: int, belief: HumanModel, solver: str, ssm: bool, preview: str = "speed",
               engage_s: float = 0.0, record_dir: str | None = None, adapt: bool = False
               ) -> list[tuple[MergeJob, float]]:
    """The runs of the matrix (as the ring's, ``sweep``): share 0 once per seed without AVs;
    every other share, the Stackelberg AV at every angle and each other controller once."""
    command = critical_speed(human, net.speed_limit_mps)
    out: list[tuple[MergeJob, float]] = []
    for share in shares:
        pairs = ([(HUMANS_ONLY, 0.0)] if share <= 0.0 else
                 [(c, a) for c in controllers for a in (angles if c == STACKELBERG else [0.0])])
        for name, angle in pairs:
            for seed in seeds:
                out.append((MergeJob(
                    run_id=f"run-{uuid.uuid4().hex[:12]}", network=net, human=human,
                    av_share=share, av_controller=name, svo=angle, av_model=belief,
                    command_speed_mps=command, seed=seed, steps=steps, solver=solver,
                    ssm=ssm, preview=preview, engage_s=engage_s, record_dir=record_dir,
                    adapt=adapt), share))
    return out


def merge_vehicle_metrics(trace: MergeTrace, k0: int) -> dict[str, VehicleMetrics]:
    """The studies' metrics of each vehicle with ``MIN_SAMPLES`` samples after the warm-up."""
    out: dict[str, VehicleMetrics] = {}
    for vid, series in trace.series.items():
        s = series.arrays(k0)
        if s["k"].size < MIN_SAMPLES:
            continue
        out[vid] = series_metrics(s["gap_m"], s["speed_mps"], s["accel_mps2"],
                                  s["lead_speed_mps"],
                                  float(s["odometer_m"][-1] - s["odometer_m"][0]))
    return out


def merge_figures(trace: MergeTrace, x_det: float | None, steps: int, k0: int,
                  vehicles: dict[str, VehicleMetrics], avs: set[str] | None = None
                  ) -> dict[str, Any]:
    """The per-run figures (module docstring); ``avs`` the AVs' ids (default: the ids
    ``av...``); ``x_det`` the detector's position along the
    road, None on a user's network (throughput: the vehicles that finished their route, and
    no SUMO loop)."""
    arrays = [s.arrays(k0) for s in trace.series.values()]
    v = np.concatenate([a["speed_mps"] for a in arrays]) if arrays else np.zeros(0)
    duration_s = (steps - k0) * DT_S
    per_h = 3600.0 / duration_s if duration_s > 0 else math.nan
    if x_det is None:
        passed = sum(1 for k in trace.arrived.values() if k >= k0)
        loop: float | None = None
    else:
        passed = sum(1 for a in arrays if a["position_m"].size >= 2
                     and a["position_m"][0] < x_det <= a["position_m"][-1])
        loop = sum(1 for k in trace.detected.values() if k >= k0) * per_h
    ttcs = [m.min_ttc_s for m in vehicles.values() if m.min_ttc_s is not None]
    distance = sum(m.distance_m for m in vehicles.values())
    fuel_ml = sum(m.fuel_ml for m in vehicles.values())
    sumo_fuel_l = float(sum(np.sum(a["fuel_mg_s"]) for a in arrays) * DT_S / 1000.0
                        / GASOLINE_DENSITY_G_PER_L)
    all_distance = float(sum(a["odometer_m"][-1] - a["odometer_m"][0] for a in arrays
                             if a["odometer_m"].size))
    n_av = sum(1 for vid in trace.series if vid in avs) if avs is not None else sum(
        1 for vid in trace.series if vid.startswith("av"))
    gaps = np.concatenate([a["gap_m"] for a in arrays]) if arrays else np.zeros(0)
    return {
        "mean_speed_mps": float(np.mean(v)) if v.size else None,
        "speed_std_mps": float(np.std(v)) if v.size else None,
        "throughput_veh_h": passed * per_h,
        "sumo_throughput_veh_h": loop,
        "min_ttc_s": min(ttcs) if ttcs else None,
        "fuel_l_per_100km": fuel_ml / 1000.0 * 1e5 / distance if distance >= 1.0 else None,
        "collisions": trace.collisions, "av_collisions": trace.av_collisions,
        "teleports": trace.teleports,
        "min_gap_m": float(np.nanmin(gaps)) if np.isfinite(gaps).any() else None,
        "vehicles_inserted": trace.inserted, "insertion_backlog": trace.backlog,
        "virtual_leader_steps": trace.virtual_leader_steps,
        "junction_slowdowns": trace.junction_slowdowns,
        "far_leader_steps": trace.far_leader_steps,
        "emergency_brakes": trace.emergency_brakes,
        "av_share_inserted": n_av / trace.inserted if trace.inserted else 0.0,
        "sumo_fuel_l_per_100km": (sumo_fuel_l * 1e5 / all_distance if all_distance >= 1.0
                                  else None),
        "sumo_emission_class": trace.emission_class,
        **ssm_figures(trace.ssm_xml),
    }


def run_merge_job(job: MergeJob, warmup_s: float, share: float) -> SumoRunResult:
    """A pool worker's task: simulate one merge job and reduce it to its figures."""
    trace = simulate_merge(job)
    k0 = int(math.ceil(warmup_s / DT_S - 1e-9))
    vehicles = merge_vehicle_metrics(trace, k0)
    av_ids = tuple(v for v in trace.series if v.startswith("av"))
    result = SumoRunResult(
        run_id=job.run_id, scenario="sumo:merge", network="merge", ring_length_m=None,
        nominal_ring_length_m=None, network_info=job.network.info(), av_share=share,
        av_ids=av_ids, av_controller=job.av_controller, svo=job.svo, seed=job.seed,
        human=job.human.as_dict(), n_vehicles=trace.inserted, steps=job.steps,
        warmup_s=warmup_s, command_speed_mps=job.command_speed_mps,
        av_model=f"fit:{job.av_model.fit_id}" if job.av_model.fit_id else "default",
        fit_id=job.av_model.fit_id, preview=job.preview, engage_s=job.engage_s, jitter_m=0.0,
        metrics=merge_figures(trace, job.network.detector_position_m, job.steps, k0, vehicles),
        vehicles=vehicles,
        metric_settings={**DEFAULT_METRIC_SETTINGS.as_dict(), "warmup_s": warmup_s},
        solver=solver_stats(np.asarray(trace.decision_s), trace.fallbacks, job.solver),
        wall_s=trace.wall_s, sumo_s=trace.sumo_s, controller_s=trace.controller_s,
        trajectory=merge_trajectory(trace), adaptation=adaptation_doc(trace.beliefs))
    return with_recording(result, job.record_dir, lambda: merge_recording_data(trace, job))
