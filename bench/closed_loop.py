"""Issue 2 bench: the commute closed loop with the egoistic AV (phi = 0) and HV0's QP.

Prints the number of steps, total seconds, per-step median and p99 of each controller (the
AV's egoistic MPC and HV0's eq.-19 QP, both DAQP; HV0 also with the OSQP backend side by side),
and the real-time factor (simulated seconds per wall second).

    .venv/bin/python bench/closed_loop.py [--steps K]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from socialav.controllers import EgoisticController, HumanParams, HumanPlanner, IDMParams
from socialav.controllers.loop import simulate
from socialav.controllers.metrics import compute_metrics
from socialav.pipeline.scenarios import commute_profile
from threadpoolctl import threadpool_limits


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=0, help="limit the commute to K steps")
    args = parser.parse_args()
    pv = commute_profile()
    v_max = float(pv.max())
    if args.steps:
        pv = pv[: args.steps + 1]
    print(f"commute: {pv.shape[0] - 1} steps ({(pv.shape[0] - 1) * 0.1:.0f} s simulated), "
          f"speed limit {v_max:.1f} m/s")
    print(f"{'HV0 backend':12s} {'total s':>8s} {'AV med ms':>10s} {'AV p99 ms':>10s} "
          f"{'HV0 med ms':>11s} {'HV0 p99 ms':>11s} {'RT factor':>10s} {'min gap m':>10s}")
    for backend in ("daqp", "osqp"):
        av = EgoisticController(v_max_mps=v_max)
        human = HumanPlanner(HumanParams(speed_limit_mps=v_max), backend=backend)  # type: ignore[arg-type]
        with threadpool_limits(1):
            t0 = time.perf_counter()
            trace = simulate(pv, av, human, IDMParams(desired_speed_mps=v_max))
            total = time.perf_counter() - t0
        av_ms = trace.av_step_s * 1e3
        h_ms = trace.human_step_s * 1e3
        m = compute_metrics(trace)
        min_gap = min(v.min_gap_m for v in m.vehicles.values())
        print(f"{backend:12s} {total:8.2f} {np.median(av_ms):10.3f}"
              f" {np.percentile(av_ms, 99):10.3f}"
              f" {np.median(h_ms):11.3f} {np.percentile(h_ms, 99):11.3f}"
              f" {trace.n_steps * 0.1 / total:10.1f} {min_gap:10.2f}")


if __name__ == "__main__":
    main()
