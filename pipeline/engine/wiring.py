"""One closed-loop run wired from its records: the scenario's platoon behind its PV
(``chain.build_chain``: by default the paper's, the AV at angle phi, adaptive with ``--adapt``,
HV0 as the config says, three IDM vehicles behind) in the closed loop (``controllers.loop``)."""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable

from threadpoolctl import threadpool_limits

from ...controllers.loop import run_loop
from ...controllers.metrics import compute_metrics
from ..scenarios import Scenario
from .chain import build_chain
from .records import RunConfig, RunResult


def run_scenario(scenario: Scenario, config: RunConfig, *, keep_plans: bool = False,
                 progress: Callable[[int, int], None] | None = None,
                 run_id: str | None = None) -> RunResult:
    """One closed-loop run of the scenario's platoon (by default the Stackelberg AV at angle
    phi, HV0 best-responding, IDM behind).

    The whole run, the vehicles' set-up included, computes with one BLAS thread, so that it
    gives the same numbers in this process, in a pool worker and on Ray.

    Parameters
    ----------
    scenario
        The PV's speed profile and the speed limit v_L.
    config
        The angle, the AV's human model, HV0, adaptation and the solver backend.
    keep_plans
        Keep every step's plan in the trace (the recording's plan view needs them).
    progress
        Called with (steps done, steps) as the loop goes.
    run_id
        The run's id (default: a new one).

    Returns
    -------
    RunResult
        The trace, its metrics, the wall time, the beliefs (with ``config.adapt``) and the
        count of rejected walks in ``extra``.
    """
    v_l = scenario.speed_limit_mps
    with threadpool_limits(1):
        chain = build_chain(scenario, config)
        t0 = time.perf_counter()
        trace = run_loop(scenario.pv_speed_mps, chain.followers, dt_s=chain.model.dt_s,
                         horizon=chain.model.horizon, initial=chain.initial,
                         keep_plans=keep_plans, progress=progress)
        metrics = compute_metrics(trace, perturbation_start_s=scenario.perturbation_start_s)
        wall_s = time.perf_counter() - t0
    beliefs = tuple(chain.adaptive.beliefs) if chain.adaptive is not None else ()
    rejected = (sum(p.rejected_walks for p in trace.plans) if keep_plans
                else chain.planner.rejected_walks
                if chain.planner is not None and chain.adaptive is None else None)
    planner = chain.current_planner()
    planned_ds = planner.human_model.ds_m if planner is not None else None
    # v_max the AV planned with at the end and the one it believed (above it where HV0 drove
    # faster: ``controllers.bilevel.relaxation``)
    bounds = ((planner.human_params.speed_limit_mps, planner.believed_params.speed_limit_mps)
              if planner is not None else (None, None))
    return RunResult(run_id=run_id if run_id is not None else uuid.uuid4().hex[:12],
                     scenario=scenario.name, config=config,
                     speed_limit_mps=v_l, trace=trace, metrics=metrics, wall_s=wall_s,
                     beliefs=beliefs, extra={"rejected_walks": rejected,
                                             "planned_ds_m": planned_ds,
                                             "planned_speed_bound_mps": bounds[0],
                                             "believed_speed_bound_mps": bounds[1]})
