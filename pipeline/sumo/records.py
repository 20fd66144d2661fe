"""The named results of ``socialav sumo``: one run (``SumoRunResult``) and a sweep
(``SumoSweepResult``), each with the JSON form of DESIGN.md's "SUMO (pinned names)"."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...controllers.metrics import VehicleMetrics


def solver_stats(decision_s: np.ndarray, fallbacks: dict[str, int], backend: str
                 ) -> dict[str, Any]:
    """The AVs' decision times (ms: median, p99, max over every AV and step; None without
    AVs), how many decisions there were, fallbacks (total and by kind) and the QP backend,
    as ``evaluate``'s ``solver``."""
    ms = np.asarray(decision_s, dtype=float).ravel() * 1e3
    ms = ms[np.isfinite(ms)]                 # NaN: a step before the controllers took over
    has = ms.size > 0
    return {"median_step_ms": float(np.median(ms)) if has else None,
            "p99_step_ms": float(np.percentile(ms, 99)) if has else None,
            "max_step_ms": float(ms.max()) if has else None,
            "decisions": int(ms.size), "fallbacks": int(sum(fallbacks.values())),
            "fallbacks_by_kind": dict(sorted(fallbacks.items())), "backend": backend}


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


@dataclass(frozen=True)
class SumoRunResult:
    """One SUMO run: what it ran (the JSON's names; ``ring_length_m`` None off the ring, where
    ``network_info`` gives the network's settings and lengths as built), its per-run
    ``metrics``, its stored ``trajectory`` (``sumo.trajectory``), each vehicle's
    studies' metrics (``vehicles``, by SUMO id), the metrics' settings, the AVs' ``solver``
    figures, and its wall time split into libsumo's and the controllers' share [s]."""

    run_id: str
    scenario: str
    network: str
    ring_length_m: float | None
    nominal_ring_length_m: float | None
    network_info: dict[str, Any]
    av_share: float
    av_ids: tuple[str, ...]
    av_controller: str
    svo: float
    seed: int
    human: dict[str, Any]
    n_vehicles: int
    steps: int
    warmup_s: float
    command_speed_mps: float
    av_model: str
    fit_id: str | None
    preview: str
    engage_s: float
    jitter_m: float
    metrics: dict[str, Any]
    vehicles: dict[str, VehicleMetrics]
    metric_settings: dict[str, Any]
    solver: dict[str, Any]
    wall_s: float
    sumo_s: float
    controller_s: float
    sweep_id: str | None = None
    trajectory: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    rrd_path: str | None = None
    adaptation: dict[str, Any] | None = None

    def config(self) -> dict[str, Any]:
        """The ``runs.config`` JSON: what the run was and its per-run metrics."""
        return {"network": self.network, "ring_length_m": self.ring_length_m,
                "nominal_ring_length_m": self.nominal_ring_length_m,
                "network_info": self.network_info,
                "av_share": self.av_share, "av_ids": list(self.av_ids), "seed": self.seed,
                "human": self.human, "n_vehicles": self.n_vehicles, "steps": self.steps,
                "warmup_s": self.warmup_s, "command_speed_mps": self.command_speed_mps,
                "preview": self.preview, "engage_s": self.engage_s,
                "jitter_m": self.jitter_m, "adaptation": self.adaptation,
                "metrics": {k: _finite(v) for k, v in self.metrics.items()},
                "solver": self.solver,
                "timing_s": {"wall": self.wall_s, "sumo": self.sumo_s,
                             "controller": self.controller_s}}

    def to_dict(self) -> dict[str, Any]:
        """One item of ``socialav sumo --json``'s ``runs``."""
        return {"run_id": self.run_id, "sweep_id": self.sweep_id, "scenario": self.scenario,
                **self.config(), "av_controller": self.av_controller, "svo": self.svo,
                "av_model": self.av_model, "fit_id": self.fit_id,
                "vehicles": {name: v.as_dict() for name, v in self.vehicles.items()},
                "metric_settings": self.metric_settings, "rrd": self.rrd_path}


@dataclass(frozen=True)
class SumoSweepResult:
    """The runs of one ``socialav sumo`` in (share, controller, angle, seed) order."""

    sweep_id: str
    runs: tuple[SumoRunResult, ...]
    workers: int
    stored: bool
    options: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"sweep_id": self.sweep_id, "runs": [r.to_dict() for r in self.runs],
                "stored": self.stored}


def with_recording(result: SumoRunResult, record_dir: str | None, data: Any) -> SumoRunResult:
    """``result`` with its recording written into ``record_dir`` (``sumo.recording``) from
    ``data`` (a ``RecordingData``, or a callable that makes it), unchanged without a folder."""
    if record_dir is None:
        return result
    from dataclasses import replace
    from pathlib import Path

    from .recording import meta_markdown, recording_name, write_recording

    name = recording_name(result.network, result.av_controller, result.av_share, result.svo,
                          result.seed, result.run_id)
    built = data() if callable(data) else data
    path = write_recording(Path(record_dir) / name, result.run_id, built,
                           meta_markdown({**result.to_dict(), "solver": result.solver}))
    return replace(result, rrd_path=path)


def adaptation_doc(beliefs: dict[str, list[Any]]) -> dict[str, Any] | None:
    """``adaptation`` of an adaptive run: per AV, as ``evaluate``'s (DESIGN.md: the updates,
    the final weights, tau_H and d_s) and the beliefs over time (``t_s``: since the AV's
    controller took over; a restart behind a new follower is a belief equal to the prior);
    None without beliefs."""
    if not beliefs:
        return None
    by_av = {}
    for vid, seq in beliefs.items():
        last = seq[-1]
        by_av[vid] = {"updates": len(seq) - 1, "final_weights": last.weights.as_dict(),
                      "final_tau_h_s": last.tau_h_s, "final_ds_m": last.ds_m,
                      "beliefs": [{"t_s": b.t_s, **b.weights.as_dict(), "tau_h_s": b.tau_h_s,
                                   "ds_m": b.ds_m, "rms_mps2": _finite(b.rms_mps2)}
                                  for b in seq]}
    return {"by_av": by_av}
