"""Bench (issue 6): wall time of the evaluation sweep and the cost of the Rerun recordings.

Run: ``.venv/bin/python bench/evaluate.py DB [--limit K] [--max-steps S] [--workers 1,2]``.
The sweep is the commute plus the leader of every NGSIM event in ``DB`` (the first K with
``--limit``) at the paper's four angles, default human weights (or ``--fit FIT_ID``), without
recordings; it is timed once per worker count. The recording overhead is measured on one run
(the commute at phi = pi/4, truncated by ``--max-steps`` when given): the run's own wall time
versus ``record_run`` on its trace (median of 3 recordings after a warm-up).
Nothing is stored in ``DB`` (opened read-only).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import tempfile
import time
from pathlib import Path

from socialav.pipeline.evaluate import PAPER_SVO, parse_svo_list
from socialav.pipeline.fits import HumanModel, human_model
from socialav.pipeline.recording import record_run
from socialav.pipeline.runs import RunConfig, run_matrix, run_scenario
from socialav.pipeline.scenarios import resolve_scenarios


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("db", type=Path, help="DuckDB database with NGSIM events")
    ap.add_argument("--limit", type=int, default=None, help="use only the first K NGSIM events")
    ap.add_argument("--max-steps", type=int, default=None,
                    help="truncate every PV profile to this many steps")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--fit", default=None, help="fit_id (default: default weights)")
    args = ap.parse_args()

    scenarios = resolve_scenarios("commute") + resolve_scenarios("ngsim", args.db)
    if args.limit is not None:
        scenarios = scenarios[:1 + args.limit]
    scenarios = [s.truncated(args.max_steps) for s in scenarios]
    human = human_model(args.db, args.fit) if args.fit else HumanModel()
    configs = [RunConfig(svo=a, weights=human.weights, tau_h_s=human.tau_h_s,
                         fit_id=human.fit_id) for a in parse_svo_list(PAPER_SVO)]
    steps = sum(s.pv_speed_mps.size - 1 for s in scenarios) * len(configs)
    print(f"sweep: {len(scenarios)} scenarios (commute + {len(scenarios) - 1} NGSIM leaders) x "
          f"{len(configs)} angles = {len(scenarios) * len(configs)} runs, {steps} steps; "
          f"{os.cpu_count()} cores")
    for n in (int(x) for x in args.workers.split(",")):
        t0 = time.perf_counter()
        results = run_matrix(scenarios, configs, workers=n)
        wall = time.perf_counter() - t0
        in_runs = sum(r.wall_s for r in results)
        print(f"  workers {n}: wall {wall:8.1f} s  ({1e3 * wall / steps:.2f} ms/step; "
              f"sum of run times {in_runs:.1f} s)")

    commute = scenarios[0]
    result = run_scenario(commute, RunConfig(svo=math.pi / 4, weights=configs[-1].weights,
                                             tau_h_s=configs[-1].tau_h_s), keep_plans=True)
    result_plain = run_scenario(commute, RunConfig(svo=math.pi / 4, weights=configs[-1].weights,
                                                   tau_h_s=configs[-1].tau_h_s))
    with tempfile.TemporaryDirectory() as tmp:
        record_run(result, Path(tmp) / "warm")
        costs = []
        for i in range(3):
            t0 = time.perf_counter()
            path = Path(record_run(result, Path(tmp) / str(i)))
            costs.append(time.perf_counter() - t0)
        size = path.stat().st_size
    cost = statistics.median(costs)
    print(f"recording ({commute.name}, {result.trace.n_steps} steps, phi = pi/4): run "
          f"{result.wall_s:.2f} s with plans kept, {result_plain.wall_s:.2f} s without; "
          f"record_run {1e3 * cost:.0f} ms = {100 * cost / result.wall_s:.1f}% of the run; "
          f"file {size / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
