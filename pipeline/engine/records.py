"""The records of a closed-loop run: what it is given (``RunConfig``) and what it gives back
(``RunResult``, with its solver figures and its JSON form, DESIGN.md's ``evaluate --json``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...controllers.loop import FALLBACK_CODES, Trace
from ...controllers.metrics import RunMetrics
from ...controllers.params import HumanModel
from ...irl.online import Belief
from ..models import HV0Model


@dataclass(frozen=True)
class RunConfig:
    """What a run needs besides its scenario: the angle, the human model and its provenance,
    HV0, adaptation, the solver backend and the AV's controller (``stackelberg`` or a
    baseline, ``controllers.baselines``; baselines have no angle and run at svo 0)."""

    svo: float
    human: HumanModel = HumanModel()
    av_spec: str | None = None
    hv0: HV0Model = HV0Model("same")
    adapt: bool = False
    solver: str = "daqp"
    av_controller: str = "stackelberg"
    # the human models a scenario file names for its own humans, resolved (SPEC -> model)
    humans: tuple[tuple[str, HV0Model], ...] = ()

    def human_for(self, spec: str) -> HV0Model:
        """The resolved model of a scenario file's human SPEC (``humans``)."""
        for name, model in self.humans:
            if name == spec:
                return model
        raise ValueError(f"the human model {spec!r} of the scenario was not resolved for "
                         "this run")

    @property
    def av_model(self) -> str:
        """The AV's belief about the human as a SPEC (DESIGN.md): ``fit:ID``, ``weights:...``
        or ``default``."""
        if self.av_spec is not None:
            return self.av_spec
        return f"fit:{self.human.fit_id}" if self.human.fit_id else "default"

    @property
    def hv0_model(self) -> str:
        """What HV0 really is, as a SPEC: ``same``, ``idm`` or a model SPEC."""
        return self.hv0.spec


@dataclass(frozen=True)
class RunResult:
    """A finished run: its trace and metrics, where its recording is, and its belief over time
    when the AV adapted (``extra["beliefs"]`` holds the same as columns for the recording)."""

    run_id: str
    scenario: str
    config: RunConfig
    speed_limit_mps: float
    trace: Trace
    metrics: RunMetrics
    rrd_path: str | None = None
    wall_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)
    sweep_id: str | None = None
    beliefs: tuple[Belief, ...] = ()

    def adaptation(self) -> dict[str, Any] | None:
        """DESIGN.md's ``adaptation`` (None without ``--adapt``)."""
        if not self.config.adapt or not self.beliefs:
            return None
        last = self.beliefs[-1]
        return {"updates": len(self.beliefs) - 1, "final_weights": last.weights.as_dict(),
                "final_tau_h_s": last.tau_h_s, "final_ds_m": last.ds_m}

    def solver_stats(self) -> dict[str, Any]:
        """The AV's solver figures: step times (wall and the plan's thread CPU time, ms),
        iterations, fallbacks by kind, the certificate's br_error and HV0's prediction error."""
        ms = self.trace.av_step_s * 1e3
        cpu_ms = self.trace.av_step_cpu_s * 1e3
        cpu_ok = cpu_ms[np.isfinite(cpu_ms)]
        behind = "HV0" in self.trace.names      # a scenario may have no human behind the AV
        nothing = np.full(self.trace.n_steps, np.nan)
        br = self.trace.br_error if behind else nothing
        finite = br[np.isfinite(br)]
        counts = np.bincount(self.trace.fallback, minlength=len(FALLBACK_CODES))
        return {
            "median_step_ms": float(np.median(ms)),
            "p99_step_ms": float(np.percentile(ms, 99)),
            "max_step_ms": float(ms.max()),
            # the plan's thread CPU time: a wall time far above it is a wait for a CPU
            "p99_step_cpu_ms": float(np.percentile(cpu_ok, 99)) if cpu_ok.size else None,
            "max_step_cpu_ms": float(cpu_ok.max()) if cpu_ok.size else None,
            "mean_iterations": float(self.trace.iterations.mean()),
            "fallbacks": int(np.count_nonzero(self.trace.fallback)),
            "fallbacks_by_kind": {FALLBACK_CODES[i] or "none": int(c)
                                  for i, c in enumerate(counts) if c and i},
            "max_br_error": float(finite.max()) if finite.size else None,
            "share_br_error_le_1e-5": float(np.mean(finite <= 1e-5)) if finite.size else None,
            "human_failures": (int(np.count_nonzero(~self.trace.human_status_ok)) if behind
                               else 0),
            "rejected_walks": self.extra.get("rejected_walks"),
            # the d_s the AV planned with at the end: below the believed one where HV0 kept
            # a smaller gap (the relaxed model, ``controllers.bilevel.relaxation.relaxed_gap``)
            "planned_ds_m": self.extra.get("planned_ds_m"),
            # likewise v_max, above the believed one where HV0 drove faster
            "planned_speed_bound_mps": self.extra.get("planned_speed_bound_mps"),
            "backend": self.config.solver,
            **_prediction_stats(self.trace.prediction_error if behind else nothing),
        }

    def to_dict(self) -> dict[str, Any]:
        """The run as one item of ``evaluate --json``'s ``runs`` (DESIGN.md's CLI contract)."""
        m = self.metrics
        return {
            "run_id": self.run_id,
            "sweep_id": self.sweep_id,
            "av_controller": self.config.av_controller,
            "av_model": self.config.av_model,
            "hv0_model": self.config.hv0_model,
            "adaptation": self.adaptation(),
            "scenario": self.scenario,
            "svo": self.config.svo,
            "fit_id": self.config.human.fit_id,
            "speed_limit_mps": self.speed_limit_mps,
            "steps": self.trace.n_steps,
            # per vehicle: the gap and headway figures and the studies' safety, comfort and
            # energy metrics (controllers.metrics, DESIGN.md's pinned names)
            "vehicles": {name: v.as_dict() for name, v in m.vehicles.items()},
            "traffic": {"mean_gap_m": m.traffic_mean_gap_m,
                        "mean_time_headway_s": m.traffic_mean_time_headway_s},
            "min_gap_m": {name: v.min_gap_m for name, v in m.vehicles.items()},
            "string_amplification": m.string_amplification,
            "string_amplification_peak": m.string_amplification_peak,
            "string_amplification_by_vehicle": m.string_amplification_by_vehicle,
            "metric_settings": m.metric_settings(),
            "solver": self.solver_stats(),
            "rrd": self.rrd_path,
            "wall_s": self.wall_s,
        }


def _prediction_stats(err: np.ndarray) -> dict[str, float | None]:
    """The AV's prediction error of HV0's applied input u_H[0] [m/s^2] (median, p99, max)."""
    finite = err[np.isfinite(err)]
    if not finite.size:
        return {"median_prediction_error": None, "p99_prediction_error": None,
                "max_prediction_error": None}
    return {"median_prediction_error": float(np.median(finite)),
            "p99_prediction_error": float(np.percentile(finite, 99)),
            "max_prediction_error": float(finite.max())}


def belief_columns(beliefs: Sequence[Belief]) -> dict[str, np.ndarray]:
    """The beliefs as columns: ``t_s``, the four weights, ``tau_h_s``, ``ds_m``."""
    return {"t_s": np.array([b.t_s for b in beliefs]),
            **{name: np.array([b.weights.as_dict()[name] for b in beliefs])
               for name in beliefs[0].weights.as_dict()},
            "tau_h_s": np.array([b.tau_h_s for b in beliefs]),
            "ds_m": np.array([b.ds_m for b in beliefs])}
