"""The figures of a SUMO run, after its warm-up (samples with t >= ``warmup_s``).

socialav's (the names of ``evaluate``'s JSON):

- per vehicle (``vehicle_metrics``): the studies' metrics (``controllers.metrics``) computed
  directly with their functions (``safety_figures``, ``rms_accel_mps2``, ``rms_jerk_mps3``,
  ``fuel_figures``) on each vehicle's series in ring order: its bumper gap to the vehicle
  ahead, its speed, SUMO's acceleration and the speed of the vehicle ahead (a ring has no
  lead profile, so no ``Trace`` is built);
- per run (``run_figures``): ``mean_speed_mps`` and ``speed_std_mps`` pooled over every
  vehicle (AVs included) and sample; ``throughput_veh_h``, the vehicles crossing the start of
  ``ring_a`` per hour (each vehicle's ring position is where SUMO inserted it plus SUMO's
  odometer); ``min_ttc_s`` (the least of the vehicles', None when no one closes in);
  ``fuel_l_per_100km`` (VT-Micro fuel of all vehicles over their distance); ``collisions``
  (SUMO's, every pair once; ``av_collisions`` those with an AV) and ``teleports``.

SUMO's own, prefixed ``sumo_``: ``sumo_fuel_l_per_100km`` from ``getFuelConsumption``
[mg/s, the rate over the step before each sample] of SUMO's emission class
(``sumo_emission_class``) at a gasoline density of ``GASOLINE_DENSITY_G_PER_L``;
``sumo_min_ttc_s`` and ``sumo_max_drac_mps2`` from the SSM device's conflicts
(``--device.ssm.thresholds 3.0 3.0``: TTC below 3 s and DRAC above 3 m/s^2 are logged). The
device logs one extreme per conflict, which on a ring spans the whole run: these two are over
the whole run, warm-up included (None without the device or where no conflict was logged).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from typing import Any

import numpy as np

from ...controllers.metrics import MIN_SPEED_FOR_HEADWAY_MPS, MetricSettings, VehicleMetrics
from ...controllers.metrics.comfort import rms_accel_mps2, rms_jerk_mps3
from ...controllers.metrics.fuel import fuel_figures
from ...controllers.metrics.safety import safety_figures
from ...controllers.metrics.settings import DEFAULT_METRIC_SETTINGS
from .control import DT_S, SimTrace, SumoJob

# EN 228 petrol is 720-775 kg/m^3; SUMO reports fuel as a mass rate.
GASOLINE_DENSITY_G_PER_L = 745.0


def warmup_index(t_s: np.ndarray, warmup_s: float) -> int:
    """The first sample at or after the warm-up."""
    return int(np.searchsorted(t_s, warmup_s - 1e-9))


def series_metrics(g: np.ndarray, v: np.ndarray, a: np.ndarray, v_ahead: np.ndarray,
                   distance_m: float, settings: MetricSettings = DEFAULT_METRIC_SETTINGS
                   ) -> VehicleMetrics:
    """The studies' metrics of one vehicle's series: bumper gap (NaN where it had no leader),
    speed, SUMO's acceleration, the speed of the vehicle ahead, and the distance it drove."""
    moving = v >= MIN_SPEED_FOR_HEADWAY_MPS
    finite = np.isfinite(g)
    th = float(np.mean(g[moving & finite] / v[moving & finite])) if (
        moving & finite).any() else math.nan
    safety = safety_figures(g, v, v_ahead, DT_S, ttc_threshold_s=settings.ttc_threshold_s)
    fuel = fuel_figures(settings.fuel, v, a, distance_m, DT_S,
                        min_distance_m=settings.min_distance_for_fuel_rate_m)
    return VehicleMetrics(
        mean_gap_m=float(np.mean(g[finite])) if finite.any() else math.nan,
        mean_time_headway_s=th,
        min_gap_m=float(np.min(g[finite])) if finite.any() else math.nan,
        n_headway_excluded=int((~moving).sum()), min_ttc_s=safety.min_ttc_s,
        tet_s=safety.tet_s, tit_s2=safety.tit_s2, max_drac_mps2=safety.max_drac_mps2,
        n_collision_steps=safety.n_collision_steps, rms_accel_mps2=rms_accel_mps2(a),
        rms_jerk_mps3=rms_jerk_mps3(a, DT_S), fuel_ml=fuel.fuel_ml,
        fuel_l_per_100km=fuel.fuel_l_per_100km, distance_m=fuel.distance_m,
        n_fuel_clipped=fuel.n_clipped)


def vehicle_metrics(trace: SimTrace, job: SumoJob, k0: int,
                    settings: MetricSettings = DEFAULT_METRIC_SETTINGS
                    ) -> dict[str, VehicleMetrics]:
    """Each ring vehicle's studies' metrics over samples k0.. (module docstring)."""
    ahead = np.roll(trace.speed_mps, -1, axis=1)
    return {name: series_metrics(
        trace.gap_m[k0:, i], trace.speed_mps[k0:, i], trace.accel_mps2[k0:, i], ahead[k0:, i],
        float(trace.odometer_m[-1, i] - trace.odometer_m[k0, i]), settings)
        for i, name in enumerate(job.vehicle_ids)}


def ssm_figures(xml_text: str | None) -> dict[str, float | None]:
    """``sumo_min_ttc_s`` and ``sumo_max_drac_mps2`` of an SSM log (module docstring)."""
    if not xml_text:
        return {"sumo_min_ttc_s": None, "sumo_max_drac_mps2": None}
    root = ET.fromstring(xml_text)
    ttc = [float(e.get("value", "nan")) for e in root.iter("minTTC")]
    drac = [float(e.get("value", "nan")) for e in root.iter("maxDRAC")]
    ttc = [x for x in ttc if math.isfinite(x) and x >= 0]
    drac = [x for x in drac if math.isfinite(x)]
    return {"sumo_min_ttc_s": min(ttc) if ttc else None,
            "sumo_max_drac_mps2": max(drac) if drac else None}


def throughput_veh_h(trace: SimTrace, job: SumoJob, k0: int) -> float:
    """Vehicles crossing the start of ``ring_a`` per hour over samples k0.. (odometers)."""
    ring = job.network.length_m
    pos0, pos1 = trace.start_m + trace.odometer_m[k0], trace.start_m + trace.odometer_m[-1]
    crossings = float(np.sum(np.floor(pos1 / ring) - np.floor(pos0 / ring)))
    duration_s = float(trace.t_s[-1] - trace.t_s[k0])
    return crossings * 3600.0 / duration_s if duration_s > 0 else math.nan


def run_figures(trace: SimTrace, job: SumoJob, k0: int,
                vehicles: dict[str, VehicleMetrics]) -> dict[str, Any]:
    """The per-run figures of DESIGN.md's SUMO JSON (module docstring)."""
    v = trace.speed_mps[k0:]
    ttcs = [m.min_ttc_s for m in vehicles.values() if m.min_ttc_s is not None]
    distance = sum(m.distance_m for m in vehicles.values())
    fuel_ml = sum(m.fuel_ml for m in vehicles.values())
    sumo_fuel_l = float(np.sum(trace.fuel_mg_s[k0 + 1:]) * DT_S / 1000.0
                        / GASOLINE_DENSITY_G_PER_L)
    per_100km = 1e5 / distance if distance >= 1.0 else None
    return {
        "mean_speed_mps": float(np.mean(v)),
        "speed_std_mps": float(np.std(v)),
        "throughput_veh_h": throughput_veh_h(trace, job, k0),
        "min_ttc_s": min(ttcs) if ttcs else None,
        "fuel_l_per_100km": None if per_100km is None else fuel_ml / 1000.0 * per_100km,
        "collisions": trace.collisions,
        "av_collisions": trace.av_collisions,
        "teleports": trace.teleports,
        "min_gap_m": float(np.nanmin(trace.gap_m[k0:])),
        "sumo_fuel_l_per_100km": None if per_100km is None else sumo_fuel_l * per_100km,
        "sumo_emission_class": trace.emission_class,
        **ssm_figures(trace.ssm_xml),
    }
