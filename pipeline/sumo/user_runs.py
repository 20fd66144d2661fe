"""The runs of ``socialav sumo --network FILE.sumocfg`` (``user_network``): the matrix
(``user_jobs``, as the merge's) and one run reduced to its figures (``run_user_job``, the
merge's figures without the induction loop; module docstring of ``merge_runs``)."""

from __future__ import annotations

import math
import uuid
from collections.abc import Sequence

import numpy as np

from ...controllers.metrics.settings import DEFAULT_METRIC_SETTINGS
from ...controllers.params import HumanModel
from .control import DT_S, STACKELBERG
from .humans import HumanDriver, critical_speed
from .merge_runs import HUMANS_ONLY, merge_figures, merge_vehicle_metrics
from .records import SumoRunResult, adaptation_doc, solver_stats, with_recording
from .trajectory import merge_trajectory, user_recording_data
from .user_network import UserJob, UserNetwork, simulate_user


def user_jobs(net: UserNetwork, human: HumanDriver, *, shares: Sequence[float],
              controllers: Sequence[str], angles: Sequence[float], seeds: Sequence[int],
              steps: int, belief: HumanModel, solver: str, ssm: bool, preview: str = "speed",
              engage_s: float = 0.0, record_dir: str | None = None, adapt: bool = False
              ) -> list[tuple[UserJob, float]]:
    """The runs of the matrix: share 0 once per seed without AVs; every other share, the
    Stackelberg AV at every angle and each other controller once. FollowerStopper's U: the
    critical speed of ``human``'s model at the network's speed limit (``user_network``)."""
    command = critical_speed(human, net.speed_limit_mps)
    out: list[tuple[UserJob, float]] = []
    for share in shares:
        pairs = ([(HUMANS_ONLY, 0.0)] if share <= 0.0 else
                 [(c, a) for c in controllers for a in (angles if c == STACKELBERG else [0.0])])
        for name, angle in pairs:
            for seed in seeds:
                out.append((UserJob(
                    run_id=f"run-{uuid.uuid4().hex[:12]}", network=net, av_share=share,
                    av_controller=name, svo=angle, av_model=belief, command_speed_mps=command,
                    seed=seed, steps=steps, solver=solver, ssm=ssm, preview=preview,
                    engage_s=engage_s, record_dir=record_dir, adapt=adapt), share))
    return out


def run_user_job(job: UserJob, warmup_s: float, share: float,
                 human: dict[str, object]) -> SumoRunResult:
    """A pool worker's task: simulate one job on the user's network, reduce it to its
    figures (``human``: what the JSON says of the humans: the config's own)."""
    trace, avs = simulate_user(job)
    k0 = int(math.ceil(warmup_s / DT_S - 1e-9))
    vehicles = merge_vehicle_metrics(trace, k0)
    return with_recording(SumoRunResult(
        run_id=job.run_id, scenario=f"sumo:{job.network.config_file.name}",
        network=str(job.network.config_file), ring_length_m=None, nominal_ring_length_m=None,
        network_info=job.network.info(), av_share=share,
        av_ids=tuple(v for v in trace.series if v in avs), av_controller=job.av_controller,
        svo=job.svo, seed=job.seed, human=human, n_vehicles=trace.inserted, steps=job.steps,
        warmup_s=warmup_s, command_speed_mps=job.command_speed_mps,
        av_model=f"fit:{job.av_model.fit_id}" if job.av_model.fit_id else "default",
        fit_id=job.av_model.fit_id, preview=job.preview, engage_s=job.engage_s, jitter_m=0.0,
        metrics=merge_figures(trace, None, job.steps, k0, vehicles, avs), vehicles=vehicles,
        metric_settings={**DEFAULT_METRIC_SETTINGS.as_dict(), "warmup_s": warmup_s},
        solver=solver_stats(np.asarray(trace.decision_s), trace.fallbacks, job.solver),
        wall_s=trace.wall_s, sumo_s=trace.sumo_s, controller_s=trace.controller_s,
        trajectory=merge_trajectory(trace), adaptation=adaptation_doc(trace.beliefs)),
        job.record_dir,
        lambda: user_recording_data(trace, job, avs))
