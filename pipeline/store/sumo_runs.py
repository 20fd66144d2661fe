"""SUMO runs (``socialav sumo``) in the tables of ``evaluate``'s runs: one ``runs`` row per run
(scenario ``sumo:ring``, its network, share, AV ids, seed, humans and per-run metrics in the
``config`` JSON), one ``run_metrics`` row per vehicle (by SUMO id), and each vehicle's
trajectory once a second in ``run_steps`` (``k``, ``t_s``, ``position_m``, ``speed_mps``,
``gap_m``, ``accel_mps2``; ``pipeline.sumo.trajectory``).

The runs are read through the ``StoredSumoRun`` protocol (``pipeline.sumo.records
.SumoRunResult``), so the store does not import the SUMO package.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any, Protocol

import pandas as pd

from socialav import __version__

from .database import Database
from .runs import STUDY_METRICS


class StoredSumoRun(Protocol):
    """What ``insert_sumo_runs`` reads of a finished SUMO run."""

    @property
    def run_id(self) -> str: ...
    @property
    def sweep_id(self) -> str | None: ...
    @property
    def scenario(self) -> str: ...
    @property
    def svo(self) -> float: ...
    @property
    def fit_id(self) -> str | None: ...
    @property
    def av_model(self) -> str: ...
    @property
    def av_controller(self) -> str: ...
    @property
    def human(self) -> dict[str, Any]: ...
    @property
    def vehicles(self) -> dict[str, Any]: ...
    @property
    def metric_settings(self) -> dict[str, Any]: ...
    @property
    def trajectory(self) -> dict[str, Any]: ...
    @property
    def rrd_path(self) -> str | None: ...
    @property
    def adaptation(self) -> dict[str, Any] | None: ...

    def config(self) -> dict[str, Any]: ...


def insert_sumo_runs(db: Database, runs: Sequence[StoredSumoRun]) -> None:
    """Write finished SUMO runs (module docstring) in one transaction."""
    with db.transaction():
        for r in runs:
            cfg = {**r.config(), "svo": r.svo, "code_version": __version__}
            db.insert_frame("runs", pd.DataFrame([{
                "run_id": r.run_id, "scenario": r.scenario, "svo": r.svo, "fit_id": r.fit_id,
                "config": json.dumps(cfg), "rrd_path": r.rrd_path, "sweep_id": r.sweep_id,
                "av_model": r.av_model, "hv0_model": f"sumo:{r.human['spec']}",
                "adaptation": (None if r.adaptation is None else json.dumps(r.adaptation)),
                "av_controller": r.av_controller,
                "metric_settings": json.dumps(r.metric_settings)}]))
            rows = []
            for name, v in r.vehicles.items():
                d = v.as_dict()
                rows.append({"run_id": r.run_id, "vehicle": name, "mean_gap_m": d["mean_gap_m"],
                             "mean_time_headway_s": d["mean_time_headway_s"],
                             "min_gap_m": d["min_gap_m"],
                             "n_headway_excluded": d["n_headway_excluded"],
                             **{k: d[k] for k in STUDY_METRICS}})
            db.insert_frame("run_metrics", pd.DataFrame(rows))
            if len(r.trajectory.get("k", ())):
                steps = pd.DataFrame({name: r.trajectory[name] for name in (
                    "vehicle", "k", "position_m", "speed_mps", "gap_m", "accel_mps2")})
                db.insert_frame("run_steps", steps.assign(
                    run_id=r.run_id, k=steps["k"].astype("int64"),
                    t_s=steps["k"].astype(float) * 0.1,
                    vehicle=steps["vehicle"].astype(str)))


class SumoRunQueries(Database):
    """Reads and writes of SUMO runs (a base of ``Store``)."""

    def insert_sumo_runs(self, runs: Sequence[StoredSumoRun]) -> None:
        """``insert_sumo_runs`` on this database."""
        insert_sumo_runs(self, runs)

    def sumo_runs(self, sweep_id: str) -> pd.DataFrame:
        """The SUMO runs of one sweep with their per-run figures: ``run_id``, ``scenario``,
        ``av_controller``, ``svo``, ``av_share``, ``seed``, ``speed_std_mps``,
        ``mean_speed_mps``, ``throughput_veh_h``, ``collisions``, ``teleports``, and the whole
        ``config`` JSON (text)."""
        return self.query("""
            SELECT run_id, scenario, av_controller, svo,
                   CAST(json_extract(config, '$.av_share') AS DOUBLE) AS av_share,
                   CAST(json_extract(config, '$.seed') AS BIGINT) AS seed,
                   CAST(json_extract(config, '$.metrics.speed_std_mps') AS DOUBLE)
                       AS speed_std_mps,
                   CAST(json_extract(config, '$.metrics.mean_speed_mps') AS DOUBLE)
                       AS mean_speed_mps,
                   CAST(json_extract(config, '$.metrics.throughput_veh_h') AS DOUBLE)
                       AS throughput_veh_h,
                   CAST(json_extract(config, '$.metrics.collisions') AS BIGINT) AS collisions,
                   CAST(json_extract(config, '$.metrics.teleports') AS BIGINT) AS teleports,
                   CAST(config AS VARCHAR) AS config
            FROM runs WHERE sweep_id = ? AND scenario LIKE 'sumo:%'
            ORDER BY av_share, av_controller, svo, seed""", [sweep_id])

    def sumo_trajectory(self, run_id: str) -> pd.DataFrame:
        """One SUMO run's stored trajectory (module docstring): ``t_s``, ``vehicle``,
        ``position_m``, ``speed_mps``, by vehicle and step."""
        return self.query("SELECT t_s, vehicle, position_m, speed_mps FROM run_steps "
                          "WHERE run_id = ? AND position_m IS NOT NULL ORDER BY vehicle, k",
                          [run_id])
