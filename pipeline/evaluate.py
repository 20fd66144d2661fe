"""Closed-loop evaluation: scenarios x SVO angles, metrics, solver statistics, storage.

``evaluate`` runs the mixed-traffic loop (controllers.loop) for every (scenario, phi) pair, in
worker processes when asked, stores each run in ``runs``, ``run_metrics`` and ``run_steps``,
and returns the JSON-ready document of DESIGN.md's CLI contract.
"""

from __future__ import annotations

import json
import math
import re
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from socialav import __version__

from ..controllers.human import HumanPlanner
from ..controllers.loop import FALLBACK_CODES, FOLLOWERS, Trace, simulate
from ..controllers.metrics import RunMetrics, compute_metrics
from ..controllers.params import DEFAULT_HUMAN_WEIGHTS, DEFAULT_TAU_H_S, HumanWeights, IDMParams
from ..controllers.stackelberg import StackelbergController
from .errors import InputError
from .scenarios import commute_profile, read_profile_csv
from .store import Store

PAPER_SVO = "0,pi/12,pi/6,pi/4"
ProgressCallback = Callable[[int, int], None]


def parse_svo_list(text: str) -> list[float]:
    """'0,pi/12,pi/6,pi/4' -> radians. Items are numbers or pi/K (also 'pi', 'K*pi/M')."""
    out: list[float] = []
    for raw in text.split(","):
        item = raw.strip().lower().replace(" ", "")
        if not item:
            raise InputError(f"--svo: empty item in {text!r}")
        m = re.fullmatch(r"(?:(\d+(?:\.\d*)?)\*?)?pi(?:/(\d+(?:\.\d*)?))?", item)
        try:
            if m:
                value = float(m.group(1) or 1.0) * math.pi / float(m.group(2) or 1.0)
            else:
                value = float(item)
        except (ValueError, ZeroDivisionError) as exc:
            raise InputError(f"--svo: cannot read {raw!r} as an angle in radians") from exc
        if not (math.isfinite(value) and -1e-12 <= value <= math.pi / 4 + 1e-12):
            raise InputError(f"--svo: {raw!r} = {value:.4f} rad is outside [0, pi/4]")
        out.append(min(max(value, 0.0), math.pi / 4))
    return out


@dataclass(frozen=True)
class Scenario:
    """A named PV speed profile (m/s at dt = 0.1 s) and its speed limit v_L (Table I: max v_PV)."""

    name: str
    pv_speed_mps: np.ndarray
    speed_limit_mps: float

    def __post_init__(self) -> None:
        if self.pv_speed_mps.ndim != 1 or self.pv_speed_mps.shape[0] < 2:
            raise ValueError(f"scenario {self.name}: the PV profile needs at least 2 samples")
        if not self.speed_limit_mps > 0:
            raise ValueError(f"scenario {self.name}: the speed limit must be positive")


def _from_profile(name: str, pv: np.ndarray, limit: float | None = None) -> Scenario:
    pv = np.maximum(np.asarray(pv, dtype=float), 0.0)
    v_l = float(limit) if limit is not None and math.isfinite(limit) else float(pv.max())
    return Scenario(name=name, pv_speed_mps=pv, speed_limit_mps=max(v_l, float(pv.max()), 1.0))


def resolve_scenarios(spec: str, db: Path | None = None, pv_csv: Path | None = None
                      ) -> list[Scenario]:
    """``commute``, ``ngsim`` (the leader of every NGSIM event in the database), ``ngsim:ID``,
    a comma-separated list of these (``commute,ngsim`` is the full sweep), or ``pv_csv`` (a
    ``t_s, speed_mps`` file, which replaces the scenario)."""
    spec = spec.strip()
    if "," in spec and pv_csv is None:
        return [s for part in spec.split(",") for s in resolve_scenarios(part, db, None)]
    if pv_csv is not None:
        return [_from_profile(f"csv:{Path(pv_csv).name}", read_profile_csv(Path(pv_csv)))]
    if spec == "commute":
        return [_from_profile("commute", commute_profile())]
    if spec == "ngsim" or spec.startswith("ngsim:"):
        if db is None or not Path(db).exists():
            raise InputError("scenario ngsim needs an existing database with NGSIM events "
                             "(run `socialav ingest` first)", db)
        with Store(db, read_only=True) as store:
            where = "source_id IN (SELECT source_id FROM sources WHERE kind LIKE 'ngsim%')"
            events = store.list_events(where)
            if spec.startswith("ngsim:"):
                try:
                    wanted = int(spec.split(":", 1)[1])
                except ValueError as exc:
                    raise InputError(f"--scenario {spec!r}: the event id must be an integer",
                                     db) from exc
                events = events[events["event_id"] == wanted]
                if events.empty:
                    raise InputError(f"no NGSIM event with event_id {wanted}", db)
            if events.empty:
                raise InputError("the database holds no NGSIM events", db)
            samples = store.load_events([int(e) for e in events["event_id"]])
        return [_from_profile(f"ngsim:{s.event_id}", s.lead_speed_mps,
                              float(np.nanmax(s.speed_limit_mps))) for s in samples]
    raise InputError(f"unknown scenario {spec!r}: use commute, ngsim, ngsim:EVENT_ID, or "
                     "--pv-csv FILE")


@dataclass(frozen=True)
class RunConfig:
    """What a run needs besides its scenario: the angle, the human model and its provenance."""

    svo: float
    weights: HumanWeights = DEFAULT_HUMAN_WEIGHTS
    tau_h_s: float = DEFAULT_TAU_H_S
    fit_id: str | None = None


@dataclass(frozen=True)
class RunResult:
    run_id: str
    scenario: str
    config: RunConfig
    speed_limit_mps: float
    trace: Trace
    metrics: RunMetrics
    rrd_path: str | None = None
    wall_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    def solver_stats(self) -> dict[str, Any]:
        ms = self.trace.av_step_s * 1e3
        br = self.trace.br_error
        finite = br[np.isfinite(br)]
        counts = np.bincount(self.trace.fallback, minlength=len(FALLBACK_CODES))
        return {
            "median_step_ms": float(np.median(ms)),
            "p99_step_ms": float(np.percentile(ms, 99)),
            "max_step_ms": float(ms.max()),
            "mean_iterations": float(self.trace.iterations.mean()),
            "fallbacks": int(np.count_nonzero(self.trace.fallback)),
            "fallbacks_by_kind": {FALLBACK_CODES[i] or "none": int(c)
                                  for i, c in enumerate(counts) if c and i},
            "max_br_error": float(finite.max()) if finite.size else None,
            "share_br_error_le_1e-5": float(np.mean(finite <= 1e-5)) if finite.size else None,
            "human_failures": int(np.count_nonzero(~self.trace.human_status_ok)),
        }

    def to_dict(self) -> dict[str, Any]:
        m = self.metrics
        return {
            "run_id": self.run_id,
            "scenario": self.scenario,
            "svo": self.config.svo,
            "fit_id": self.config.fit_id,
            "speed_limit_mps": self.speed_limit_mps,
            "steps": self.trace.n_steps,
            "vehicles": {
                name: {"mean_gap_m": v.mean_gap_m, "mean_time_headway_s": v.mean_time_headway_s,
                       "n_headway_excluded": v.n_headway_excluded}
                for name, v in m.vehicles.items()},
            "traffic": {"mean_gap_m": m.traffic_mean_gap_m,
                        "mean_time_headway_s": m.traffic_mean_time_headway_s},
            "min_gap_m": {name: v.min_gap_m for name, v in m.vehicles.items()},
            "solver": self.solver_stats(),
            "rrd": self.rrd_path,
            "wall_s": self.wall_s,
        }


def run_scenario(scenario: Scenario, config: RunConfig, *, keep_plans: bool = False,
                 progress: ProgressCallback | None = None) -> RunResult:
    """One closed-loop run: the Stackelberg AV at angle phi, HV0 best-responding, IDM behind."""
    import time

    v_l = scenario.speed_limit_mps
    ctrl = StackelbergController(weights=config.weights, svo=config.svo, tau_h=config.tau_h_s,
                                 speed_limit=v_l)
    human = HumanPlanner(ctrl.human_params, ctrl.model)
    t0 = time.perf_counter()
    with threadpool_limits(1):
        trace = simulate(scenario.pv_speed_mps, ctrl, human, IDMParams(desired_speed_mps=v_l),
                         keep_plans=keep_plans, progress=progress)
    return RunResult(run_id=uuid.uuid4().hex[:12], scenario=scenario.name, config=config,
                     speed_limit_mps=v_l, trace=trace, metrics=compute_metrics(trace),
                     wall_s=time.perf_counter() - t0)


RecordHook = Callable[[RunResult, Path], str]


def _run_task(args: tuple[Scenario, RunConfig, Path | None, RecordHook | None]) -> RunResult:
    scenario, config, record_dir, record = args
    result = run_scenario(scenario, config, keep_plans=record is not None)
    if record is not None and record_dir is not None:
        path = record(result, record_dir)
        result = RunResult(**{**result.__dict__, "rrd_path": path,
                              "trace": _drop_plans(result.trace)})
    return result


def _drop_plans(trace: Trace) -> Trace:
    return Trace(**{**trace.__dict__, "plans": []})


def run_matrix(scenarios: Sequence[Scenario], configs: Sequence[RunConfig], *, workers: int = 1,
               record_dir: Path | None = None, record: RecordHook | None = None,
               progress: ProgressCallback | None = None) -> list[RunResult]:
    """All (scenario, config) runs, in ``workers`` processes when > 1, in a stable order."""
    tasks = [(s, c, record_dir, record) for s in scenarios for c in configs]
    results: list[RunResult | None] = [None] * len(tasks)
    if workers <= 1 or len(tasks) == 1:
        for i, task in enumerate(tasks):
            results[i] = _run_task(task)
            if progress is not None:
                progress(i + 1, len(tasks))
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(_run_task, task): i for i, task in enumerate(tasks)}
            for done, fut in enumerate(as_completed(futures), start=1):
                results[futures[fut]] = fut.result()
                if progress is not None:
                    progress(done, len(tasks))
    return [r for r in results if r is not None]


def store_runs(store: Store, results: Sequence[RunResult]) -> None:
    """Write runs, run_metrics and run_steps (one row per step and vehicle) in one transaction."""
    with store.transaction():
        for r in results:
            cfg = {"svo": r.config.svo, "weights": r.config.weights.as_dict(),
                   "tau_h_s": r.config.tau_h_s, "speed_limit_mps": r.speed_limit_mps,
                   "code_version": __version__, "solver": r.solver_stats()}
            store.insert_frame("runs", pd.DataFrame([{
                "run_id": r.run_id, "scenario": r.scenario, "svo": r.config.svo,
                "fit_id": r.config.fit_id, "config": json.dumps(cfg), "rrd_path": r.rrd_path}]))
            store.insert_frame("run_metrics", pd.DataFrame([
                {"run_id": r.run_id, "vehicle": name, "mean_gap_m": v.mean_gap_m,
                 "mean_time_headway_s": v.mean_time_headway_s, "min_gap_m": v.min_gap_m,
                 "n_headway_excluded": v.n_headway_excluded}
                for name, v in r.metrics.vehicles.items()]))
            store.insert_frame("run_steps", steps_frame(r))


def steps_frame(r: RunResult) -> pd.DataFrame:
    """The per-step trace in long form: PV and the five followers, solver columns on the AV."""
    tr = r.trace
    t = tr.n_steps + 1
    ks = np.arange(t)
    frames = []
    pv_acc = np.r_[np.diff(tr.pv_speed_mps) / 0.1, 0.0]
    frames.append(pd.DataFrame({"k": ks, "t_s": tr.t_s, "vehicle": "PV", "gap_m": np.nan,
                                "speed_mps": tr.pv_speed_mps, "accel_mps2": pv_acc,
                                "input_mps2": np.nan}))
    pad = np.full(1, np.nan)
    for i, name in enumerate(FOLLOWERS):
        f = pd.DataFrame({"k": ks, "t_s": tr.t_s, "vehicle": name, "gap_m": tr.gap_m[:, i],
                          "speed_mps": tr.speed_mps[:, i], "accel_mps2": tr.accel_mps2[:, i],
                          "input_mps2": np.r_[tr.input_mps2[:, i], pad]})
        if name == "AV":
            f["step_ms"] = np.r_[tr.av_step_s * 1e3, pad]
            f["iterations"] = np.r_[tr.iterations, -1]
            f["fallback"] = [FALLBACK_CODES[j] for j in tr.fallback] + [""]
            f["br_error"] = np.r_[tr.br_error, pad]
        frames.append(f)
    out = pd.concat(frames, ignore_index=True)
    out.insert(0, "run_id", r.run_id)
    return out
