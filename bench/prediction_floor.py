"""Bench (issue 25): how well can the AV predict an IDM behind it with a fixed QP human, and
with online IRL? Measurement only.

Run: ``.venv/bin/python bench/prediction_floor.py [--steps 3000] [--nfev 40]``.

The commute's first ``--steps`` steps at phi = pi/4, HV0 an IDM (Table I), the AV believing
the default human. Printed, each the median (and p90) over the steps of |u_H[0] predicted -
the IDM's applied acceleration|:

1. ``belief, in the loop``: the AV's own prediction (``Trace.prediction_error``), the issue's
   measure;
2. ``belief, replayed``: the believed human (its relaxed d_s at the end of the run) re-solved
   on the recorded states with the AV's actual speeds as its preview (a perfect preview: no
   error from the AV's plan changing);
3. ``oracle, in-sample``: the QP human that fits this very IDM run best, by the offline
   one-step inverse MPC (``irl.one_step_fit``, every 3rd step, from the default human, at most
   ``--nfev`` evaluations), scored on the run it was fitted on, as 2. No fixed QP belief does
   better on this run than it does (up to the fit's local optimum): it is the floor of the
   model family, not a belief the AV could hold without observing HV0;
4. ``--adapt, in the loop``: the AV's prediction with online IRL, as ``socialav mismatch``
   runs it (``pipeline.mismatch.mismatch_study``, not stored; its belief-only run beside it);
5. ``--adapt's last belief, replayed``: the belief that run ended with, held fixed and scored
   as 2 on the first run's states (how far the online estimate is from the oracle's).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from socialav.controllers import (
    HumanModel,
    HumanParams,
    HumanPlanner,
    IDMParams,
    LongitudinalModel,
    StackelbergController,
)
from socialav.controllers.loop import IDMFollower, preview, simulate
from socialav.irl.demos import EventSamples
from socialav.irl.one_step_fit import OneStepFitOptions, fit_one_step_offline
from socialav.pipeline.mismatch import commute_head, mismatch_study
from socialav.pipeline.scenarios import commute_profile
from threadpoolctl import threadpool_limits

PHI = np.pi / 4


def stats(err: np.ndarray) -> str:
    e = err[np.isfinite(err)]
    return f"median {np.median(e):6.3f}  p90 {np.percentile(e, 90):6.2f}  mean {e.mean():6.2f}"


def replayed(tr, params: HumanParams, model: LongitudinalModel) -> np.ndarray:  # type: ignore[no-untyped-def]
    human = HumanPlanner(params, model)
    err = np.empty(tr.n_steps)
    for k in range(tr.n_steps):
        x = np.array([tr.gap_m[k, 1], tr.speed_mps[k, 1], tr.accel_mps2[k, 1]])
        plan = human.plan(x, preview(tr.speed_mps[:, 0], k, model.horizon + 1))
        err[k] = abs(plan.u[0] - tr.input_mps2[k, 1])
    return err


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--nfev", type=int, default=40)
    args = ap.parse_args()
    full = commute_profile()
    vmax = float(full.max())
    pv = full[:args.steps + 1]
    idm = IDMParams(desired_speed_mps=vmax)
    believed = HumanModel()
    ctrl = StackelbergController.from_human(believed, PHI, vmax)
    with threadpool_limits(1):
        tr = simulate(pv, ctrl, IDMFollower(idm), idm)
    model = ctrl.model
    print(f"commute, {tr.n_steps} steps, phi = pi/4, HV0 an IDM ({idm}); the AV believes the "
          f"default human (d_s relaxed to {ctrl.human_model.ds_m} m by the end)")
    print(f"IDM's applied |a|: {stats(np.abs(tr.input_mps2[:, 1]))}")
    print(f"1. belief, in the loop        {stats(tr.prediction_error)}")
    print(f"2. belief, replayed           {stats(replayed(tr, ctrl.human_params, model))}")
    n = tr.n_steps + 1
    event = EventSamples(event_id=1, t_s=tr.t_s, gap_m=tr.gap_m[:, 1],
                         speed_mps=tr.speed_mps[:, 1], accel_mps2=tr.accel_mps2[:, 1],
                         lead_speed_mps=tr.speed_mps[:, 0], speed_limit_mps=np.full(n, vmax))
    t0 = time.perf_counter()
    fit = fit_one_step_offline([event], believed.weights, believed.tau_h_s, believed.ds_m,
                               options=OneStepFitOptions(stride=3, max_nfev=args.nfev,
                                                         workers=1))
    w = fit.weights
    oracle = HumanParams(weights=w, tau_h_s=fit.tau_h_s, standstill_gap_m=fit.ds_m,
                         speed_limit_mps=vmax)
    print(f"3. oracle, in-sample          {stats(replayed(tr, oracle, model))}   (fit "
          f"{time.perf_counter() - t0:.0f} s: w_ds {w.desired_speed:.4g}, w_rs "
          f"{w.relative_speed:.4g}, w_rd {w.relative_distance:.4g}, tau_H {fit.tau_h_s:.3f} s, "
          f"d_s {fit.ds_m:.2f} m; RMS {fit.start_objective:.2f} -> {fit.final_objective:.2f})")
    with tempfile.TemporaryDirectory() as tmp:
        study = mismatch_study(Path(tmp) / "unused.duckdb", ["idm"], belief="default",
                               scenario=commute_head(args.steps), workers=1, store=False)
    for row in study.rows:
        print(f"4. mismatch study, {row.av_plans_with:13s} median {row.prediction_error_mps2:6.3f}"
              f"   (the pipeline's run at pi/4)")
    for _, run in study.adaptive_runs:
        last = run.beliefs[-1]
        h = last.human
        params = HumanParams(weights=h.weights, tau_h_s=h.tau_h_s, standstill_gap_m=h.ds_m,
                             speed_limit_mps=vmax)
        print(f"5. --adapt's last belief      {stats(replayed(tr, params, model))}   "
              f"({len(run.beliefs) - 1} refits, the last at {last.t_s:.0f} s: w_ds "
              f"{h.weights.desired_speed:.4g}, w_rs {h.weights.relative_speed:.4g}, w_rd "
              f"{h.weights.relative_distance:.4g}, tau_H {h.tau_h_s:.3f} s, d_s {h.ds_m:.2f} m)")

if __name__ == "__main__":
    main()
