"""``socialav sumo`` as a library call: AV controllers inside a SUMO ring among SUMO's drivers.

``run_sumo_sweep`` builds the ring once (``network.build_ring``), makes one run per (AV share,
controller, angle, seed) and runs each in a worker process (libsumo holds one simulation per
process; ``simulate`` is always called in a pool worker, never in the caller), then stores them
as the runs of one sweep (``store.sumo_runs``).

The matrix: share 0 is one human-only run per seed (``av_controller`` ``none``, svo 0); for
every other share, the Stackelberg AV at every angle and each other controller once at svo 0
(as ``evaluate``). round(share N) AVs take the slots offset + floor(j N / n_AV) (mod N), the
offset drawn from the seed (``av_slots``); SUMO gets the seed too.

Defaults derived from the network, not tuned per run:

- FollowerStopper's command speed U is the ring's uniform equilibrium speed of the humans
  (``humans.uniform_equilibrium_speed`` at the bumper gap L / N - 5 m: 3.46 m/s for IDM, 22
  vehicles on 230 m), the speed the ring would run at without waves. PI with saturation
  needs none (its target is its own 38 s mean speed).
- The warm-up (``warmup_s``): 300 s, or half the run when the run is shorter than 600 s; the
  figures are over the samples after it (``metrics``). The AVs are controlled from t = 0
  unless ``engage_s`` says later (they drive as SUMO's humans until then).
- The speed limit is 30 m/s (flow's ring); it is the humans' desired speed and the AVs'.
- The initial disturbance (``jitter_m``): each vehicle's insertion point moves by a seeded
  uniform draw in [-1, 1] m. With IDM humans on 22 vehicles / 230 m the waves are then fully
  formed by 250 s (speed std 2.93 m/s from 250 s on, seeds 0 and 1); from exactly even
  spacing they grow only from rounding, and are still growing at 600 s.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import sys
import tempfile
import uuid
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import closing
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from threadpoolctl import threadpool_limits

from socialav import __version__

from ...controllers.metrics.settings import DEFAULT_METRIC_SETTINGS
from ...controllers.params import HumanModel
from ...controllers.qp import SOLVERS
from ..engine.local import init_worker
from ..engine.ray_tasks import ray_batches
from ..errors import InputError
from ..evaluate import parse_av_controllers, parse_svo_list
from ..fits import human_model
from ..models import parse_model_spec
from ..progress import Progress, no_progress
from ..store import Store, SweepRow
from ..store.sumo_runs import insert_sumo_runs
from .control import DT_S, PREVIEWS, STACKELBERG, SumoJob, simulate
from .humans import VEHICLE_LENGTH_M, HumanDriver, parse_human, uniform_equilibrium_speed
from .matrix import av_slots, n_avs, parse_seed_list, parse_share_list
from .merge_control import MergeJob
from .merge_network import MergeSettings, build_merge
from .merge_runs import merge_jobs, merge_warmup_s, run_merge_job
from .metrics import run_figures, vehicle_metrics, warmup_index
from .network import RingNetwork, build_ring, require_sumo
from .records import (
    SumoRunResult,
    SumoSweepResult,
    adaptation_doc,
    solver_stats,
    with_recording,
)
from .trajectory import ring_recording_data, ring_trajectory
from .user_network import UserJob, read_user_config
from .user_runs import run_user_job, user_jobs

NETWORKS = ("ring", "merge")
RING_SPEED_LIMIT_MPS = 30.0
DEFAULT_WARMUP_S = 300.0
DEFAULT_JITTER_M = 1.0
HUMANS_ONLY = "none"   # the av_controller of a run without AVs
USER_HUMANS: dict[str, object] = {"name": "sumocfg", "spec": "sumocfg", "attributes": {}}


def default_warmup_s(steps: int) -> float:
    """300 s, or half the run for runs shorter than 600 s (module docstring)."""
    return min(DEFAULT_WARMUP_S, 0.5 * steps * DT_S)


def run_job(job_and_warmup: tuple[SumoJob | MergeJob | UserJob, float, float]
            ) -> SumoRunResult:
    """A pool worker's task: simulate one job and reduce it to its figures."""
    job, warmup_s, share = job_and_warmup
    if isinstance(job, MergeJob):
        return run_merge_job(job, warmup_s, share)
    if isinstance(job, UserJob):
        return run_user_job(job, warmup_s, share, USER_HUMANS)
    trace = simulate(job)
    k0 = warmup_index(trace.t_s, warmup_s)
    vehicles = vehicle_metrics(trace, job, k0)
    result = SumoRunResult(
        run_id=job.run_id, scenario="sumo:ring", network="ring",
        ring_length_m=job.network.length_m, nominal_ring_length_m=job.network.nominal_length_m,
        network_info={"ring_length_built_m": job.network.length_m,
                      "nominal_ring_length_m": job.network.nominal_length_m,
                      "speed_limit_mps": job.network.speed_limit_mps},
        av_share=share, av_ids=job.av_ids,
        av_controller=job.av_controller, svo=job.svo,
        seed=job.seed, human=job.human.as_dict(), n_vehicles=job.n_vehicles, steps=job.steps,
        warmup_s=warmup_s, command_speed_mps=job.command_speed_mps,
        av_model=_model_label(job.av_model), fit_id=job.av_model.fit_id, preview=job.preview,
        engage_s=job.engage_s, jitter_m=job.jitter_m,
        metrics=run_figures(trace, job, k0, vehicles), vehicles=vehicles,
        metric_settings={**DEFAULT_METRIC_SETTINGS.as_dict(), "warmup_s": warmup_s},
        solver=solver_stats(trace.decision_s, trace.fallbacks, job.solver),
        wall_s=trace.wall_s, sumo_s=trace.sumo_s, controller_s=trace.controller_s,
        trajectory=ring_trajectory(trace, job), adaptation=adaptation_doc(trace.beliefs))
    return with_recording(result, job.record_dir, lambda: ring_recording_data(trace, job))


def _model_label(model: HumanModel) -> str:
    return f"fit:{model.fit_id}" if model.fit_id else "default"


def sumo_jobs(ring: RingNetwork, human: HumanDriver, *, vehicles: int, shares: Sequence[float],
              controllers: Sequence[str], angles: Sequence[float], seeds: Sequence[int],
              steps: int, belief: HumanModel, solver: str, ssm: bool, preview: str = "speed",
              engage_s: float = 0.0, jitter_m: float = 0.0, record_dir: str | None = None,
              adapt: bool = False) -> list[tuple[SumoJob, float]]:
    """The runs of the matrix (module docstring), with their shares."""
    gap = ring.length_m / vehicles - VEHICLE_LENGTH_M
    command = uniform_equilibrium_speed(human, gap, ring.speed_limit_mps)
    out: list[tuple[SumoJob, float]] = []
    for share in shares:
        n_av = n_avs(share, vehicles)
        pairs = ([(HUMANS_ONLY, 0.0)] if n_av == 0 else
                 [(c, a) for c in controllers for a in (angles if c == STACKELBERG else [0.0])])
        for name, angle in pairs:
            for seed in seeds:
                out.append((SumoJob(
                    run_id=f"run-{uuid.uuid4().hex[:12]}", network=ring, human=human,
                    n_vehicles=vehicles, av_slots=av_slots(n_av, vehicles, seed),
                    av_controller=name, svo=angle, av_model=belief,
                    command_speed_mps=command, seed=seed, steps=steps, solver=solver,
                    ssm=ssm, preview=preview, engage_s=engage_s,
                    jitter_m=jitter_m, record_dir=record_dir, adapt=adapt), share))
    return out


def _check(network: str, vehicles: int, steps: int, workers: int, solver: str, *,
           adapt: bool, engine: str, record_dir: Path | None) -> None:
    if network.endswith(".sumocfg"):
        read_user_config(network)
    elif network not in NETWORKS:
        raise InputError(f"--network: unknown network {network!r}: use ring, merge or a "
                         "FILE.sumocfg")
    if engine not in ("local", "ray"):
        raise InputError(f"--engine must be local or ray, got {engine!r}")
    if vehicles < 2:
        raise InputError(f"--vehicles must be at least 2, got {vehicles}")
    if steps < 10:
        raise InputError(f"--steps must be at least 10, got {steps}")
    if workers < 0:
        raise InputError(f"--workers must be at least 1 (or 0 for the core count), got {workers}")
    if solver not in SOLVERS:
        raise InputError(f"--solver must be one of {', '.join(SOLVERS)}, got {solver!r}")


def run_sumo_sweep(db: Path | str, *, network: str = "ring", vehicles: int = 22,
                   ring_length_m: float = 230.0, av_share: str | Sequence[float] = "0,1/22",
                   av_controller: str | Sequence[str] = "follower-stopper,pi-saturation,"
                   "stackelberg", svo: str | Sequence[float] = "0,pi/4", human: str = "idm",
                   av_model: str | None = None, seeds: str | Sequence[int] = (0,),
                   steps: int = 6000, warmup_s: float | None = None, workers: int = 0,
                   solver: str = "daqp", ssm: bool = True, store: bool = True,
                   adapt: bool = False, engine: str = "local", record_dir: Path | None = None,
                   preview: str = "speed", engage_s: float = 0.0,
                   jitter_m: float = DEFAULT_JITTER_M, highway_veh_h: float | None = None,
                   ramp_veh_h: float | None = None, ray_address: str | None = None,
                   progress: Progress = no_progress) -> SumoSweepResult:
    """Run the SUMO sweep (module docstring) and store it in ``db`` (``store``).

    ``human``: SUMO's humans (``humans.parse_human``); ``av_model``: what the Stackelberg AV
    believes the human behind it is (a SPEC as ``evaluate --av-model``; default the newest fit
    in ``db``, else the default human); ``ssm``: run SUMO's SSM device (its TTC and DRAC; about
    3x libsumo's time); ``preview``: the AVs' leader preview, ``speed`` (constant speed) or
    ``accel`` (constant acceleration; ``control``); ``engage_s``: when the controllers take
    over [s] (the AVs drive as SUMO's humans before); ``jitter_m``: the seeded initial
    disturbance of the spacing [m] (``control``); ``highway_veh_h`` and ``ramp_veh_h``: the
    merge's demand (``merge_network``; its defaults when None); ``engine``: ``local`` (a pool
    of worker processes) or ``ray`` (each run a Ray task, on a local Ray of ``workers`` CPUs
    or the cluster at ``ray_address``; a job carries its network's XML, so it runs on any
    node with socialav[sumo]); ``record_dir``: a Rerun recording of each run there
    (``sumo.recording``; None: none), removed again when the sweep fails or is interrupted.
    ``adapt``: each Stackelberg AV learns the human behind it online, from ``av_model`` as
    its prior (``evaluate --adapt``'s estimator; on an open network it starts again from the
    prior when another vehicle takes the place behind, ``open_road``). ``network``: ``ring``,
    ``merge`` or a user's ``FILE.sumocfg`` (``user_network``: their vehicles are the humans;
    ``human`` only sets FollowerStopper's command speed there).
    InputError for bad options; nothing is stored then."""
    db = Path(db)
    _check(network, vehicles, steps, workers, solver, adapt=adapt, engine=engine,
           record_dir=record_dir)
    seed_list = parse_seed_list(seeds)
    if preview not in PREVIEWS:
        raise InputError(f"--preview must be one of {', '.join(PREVIEWS)}, got {preview!r}")
    spacing = ring_length_m / max(vehicles, 1) - VEHICLE_LENGTH_M
    if network == "ring" and not (math.isfinite(jitter_m) and 0.0 <= jitter_m <= 0.25 * spacing):
        raise InputError(f"--jitter-m must be in [0, a quarter of the nominal bumper spacing, "
                         f"{0.25 * spacing:.2f} m], got {jitter_m!r}")
    if not (math.isfinite(engage_s) and 0.0 <= engage_s < steps * DT_S):
        raise InputError(f"--engage-s must be in [0, the run's {steps * DT_S:g} s), got "
                         f"{engage_s!r}")
    merge = MergeSettings(**{k: float(v) for k, v in (("highway_veh_h", highway_veh_h),
                                                      ("ramp_veh_h", ramp_veh_h))
                             if v is not None})
    if network == "merge":
        merge.check()
    shares = parse_share_list(av_share)
    angles = parse_svo_list(svo) if isinstance(svo, str) else [float(a) for a in svo]
    controllers = parse_av_controllers(av_controller)
    driver = parse_human(human)
    auto_warm = default_warmup_s(steps) if network == "ring" else merge_warmup_s(steps)
    warm = auto_warm if warmup_s is None else float(warmup_s)
    if not (math.isfinite(warm) and 0.0 <= warm < steps * DT_S - 1.0):
        raise InputError(f"--warmup-s must be in [0, the run's {steps * DT_S:g} s - 1 s), "
                         f"got {warmup_s!r}")
    belief = (parse_model_spec(av_model, db).model if av_model is not None
              else human_model(db, None))
    require_sumo()
    n_workers = workers if workers > 0 else (os.cpu_count() or 1)
    sweep_id = f"sweep-{datetime.now(UTC):%Y%m%dT%H%M%S}-{uuid.uuid4().hex[:8]}"
    options: dict[str, Any] = {
        "network": network, "av_share": shares, "av_controllers": controllers, "svo": angles,
        "human": driver.as_dict(), "av_model": _model_label(belief), "seeds": seed_list,
        "steps": steps, "warmup_s": warm, "ssm": ssm, "preview": preview,
        "engage_s": engage_s, "solver": solver, "workers": n_workers,
        "scenarios": [f"sumo:{network}"], "engine": engine}
    rec = None if record_dir is None else str(Path(record_dir).resolve())
    with tempfile.TemporaryDirectory(prefix="socialav-sumo-") as tmp:
        jobs: list[tuple[SumoJob | MergeJob | UserJob, float]]
        if network.endswith(".sumocfg"):
            user = read_user_config(network)
            jobs = list(user_jobs(user, driver, shares=shares, controllers=controllers,
                                  angles=angles, seeds=seed_list, steps=steps, belief=belief,
                                  solver=solver, ssm=ssm, preview=preview, engage_s=engage_s,
                                  record_dir=rec, adapt=adapt))
            options.update(sumocfg=user.info(), scenarios=[f"sumo:{user.config_file.name}"])
            what = f"{user.config_file.name}, speed limit {user.speed_limit_mps:g} m/s"
        elif network == "ring":
            ring = build_ring(Path(tmp), ring_length_m, RING_SPEED_LIMIT_MPS)
            jobs = list(sumo_jobs(ring, driver, vehicles=vehicles, shares=shares,
                                  controllers=controllers, angles=angles, seeds=seed_list,
                                  steps=steps, belief=belief, solver=solver, ssm=ssm,
                                  preview=preview, engage_s=engage_s, jitter_m=jitter_m,
                                  record_dir=rec, adapt=adapt))
            options.update(vehicles=vehicles, ring_length_m=ring_length_m,
                           ring_length_built_m=ring.length_m, jitter_m=jitter_m)
            what = f"ring {ring.length_m:.2f} m, {vehicles} vehicles"
        else:
            net = build_merge(Path(tmp), merge)
            jobs = list(merge_jobs(net, driver, shares=shares, controllers=controllers,
                                   angles=angles, seeds=seed_list, steps=steps, belief=belief,
                                   solver=solver, ssm=ssm, preview=preview, engage_s=engage_s,
                                   record_dir=rec, adapt=adapt))
            options.update(merge=net.info())
            what = (f"merge {net.length_m:.0f} m, highway {merge.highway_veh_h:g} veh/h, ramp "
                    f"{merge.ramp_veh_h:g} veh/h")
        progress(f"{what}, {len(jobs)} run(s), {min(n_workers, len(jobs))} worker(s), humans "
                 f"{driver.spec}", 0.0)
        try:
            results = (_run_ray(jobs, warm, n_workers, ray_address, progress)
                       if engine == "ray" else _run_all(jobs, warm, n_workers, progress))
        except BaseException:
            _remove_recordings(rec, [job.run_id for job, _ in jobs])
            raise
    results = [replace(r, sweep_id=sweep_id) for r in results]
    if store:
        with Store(db) as writer, writer.transaction():
            writer.insert_sweep(SweepRow(
                sweep_id=sweep_id, options=options, av_model=_model_label(belief),
                hv0_model=f"sumo:{driver.spec}", fit_id=belief.fit_id, max_steps=steps,
                engine=engine, n_runs=len(results), code_version=__version__))
            insert_sumo_runs(writer, results)
    elif rec is not None:
        progress("not stored: the recordings are kept", 1.0)
    return SumoSweepResult(sweep_id=sweep_id, runs=tuple(results), workers=n_workers,
                           stored=store, options=options)


def _run_all(jobs: list[tuple[SumoJob | MergeJob | UserJob, float]], warmup_s: float, workers: int,
             progress: Progress) -> list[SumoRunResult]:
    """Every job in a pool of worker processes (even with one worker: libsumo stays out of
    the caller), in the jobs' order."""
    tasks = [(job, warmup_s, share) for job, share in jobs]
    out: list[SumoRunResult | None] = [None] * len(tasks)
    context = multiprocessing.get_context("fork" if sys.platform == "linux" else None)
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=context,
                             initializer=init_worker) as pool:
        futures = {pool.submit(run_job, t): i for i, t in enumerate(tasks)}
        for done, future in enumerate(as_completed(futures), start=1):
            out[futures[future]] = future.result()
            progress(f"run {done}/{len(tasks)}", done / len(tasks))
    return [r for r in out if r is not None]


def run_job_ray(task: tuple[SumoJob | MergeJob | UserJob, float, float]) -> SumoRunResult:
    """A Ray task: one BLAS thread, as a pool worker keeps, then ``run_job``."""
    threadpool_limits(1)
    return run_job(task)


def _run_ray(jobs: list[tuple[SumoJob | MergeJob | UserJob, float]], warmup_s: float, workers: int,
             address: str | None, progress: Progress) -> list[SumoRunResult]:
    """Every job as a Ray task (``engine.ray_tasks.ray_batches``), in the jobs' order."""
    tasks = [(job, warmup_s, share) for job, share in jobs]
    out: list[SumoRunResult | None] = [None] * len(tasks)
    done = 0
    with closing(ray_batches(tasks, run_job_ray, workers=workers, address=address)) as batches:
        for batch in batches:
            for i, result in batch:
                out[i] = result
            done += len(batch)
            progress(f"run {done}/{len(tasks)} (ray)", done / len(tasks))
    return [r for r in out if r is not None]


def _remove_recordings(record_dir: str | None, run_ids: list[str]) -> None:
    """Remove the recordings of an interrupted sweep's runs (none of them was stored)."""
    if record_dir is None or not Path(record_dir).is_dir():
        return
    for run_id in run_ids:
        for path in Path(record_dir).glob(f"sumo-*_{run_id}.rrd"):
            path.unlink(missing_ok=True)
