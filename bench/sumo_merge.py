"""Bench (issue 30): the merge sweep at AV shares, its table and its speed. Measurement only.

Run: ``.venv/bin/python bench/sumo_merge.py [--workers 2] [--steps 3000] [--seeds 0,1,2]
[--no-full]``.

The merge of ``pipeline.sumo.merge_network`` at its defaults (2000 veh/h on the highway, 300
on the ramp, SUMO's IDM humans), the Stackelberg AV at phi = 0 and pi/4 believing the default
human, 5 simulated minutes a run (3000 steps; the figures after the 60 s warm-up), three
seeds, through ``run_sumo_sweep`` into a temporary database:

1. shares 0, 0.1, 0.25 and 0.5 as ONE sweep (4 shares x 2 angles x 3 seeds; share 0 is one
   humans-only run per seed): its wall time against the issue's 10 minutes on 2 cores;
2. share 1 (every highway vehicle an AV) as a sweep of its own (``--full-seeds``, default
   seed 0 only, ``--full-steps``), its time reported (``--no-full`` leaves it out): with about
   35 AVs in the network at once a 5-minute run takes about 15 minutes of one core.

Printed: each sweep's wall time, the sum of its runs' wall times and libsumo's share of them,
and the report's SUMO table (``report.sumo``: means over the seeds with Student-t 95%
intervals) of both sweeps; the load average (the machine may be shared).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

# Run as a script, this file's folder is sys.path[0] and its name would shadow nothing here,
# but bench/sumo.py shadows eclipse-sumo's ``sumo``: drop the folder as that script does.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from socialav.pipeline.report.reads import ReportStore  # noqa: E402
from socialav.pipeline.report.sumo import sumo_markdown, sumo_table  # noqa: E402
from socialav.pipeline.sumo.sweep import run_sumo_sweep  # noqa: E402


def _sweep(db: Path, shares: str, args: argparse.Namespace, seeds: str, steps: int
           ) -> tuple[str, float, float, float]:
    t0 = time.perf_counter()
    result = run_sumo_sweep(db, network="merge", av_share=shares, av_controller="stackelberg",
                            svo="0,pi/4", seeds=seeds, steps=steps, workers=args.workers,
                            ssm=True, record_dir=None)
    wall = time.perf_counter() - t0
    runs = sum(r.wall_s for r in result.runs)
    sumo = sum(r.sumo_s for r in result.runs)
    return result.sweep_id, wall, runs, sumo


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--no-full", action="store_true")
    ap.add_argument("--full-seeds", default="0", help="seeds of the 100%% sweep")
    ap.add_argument("--full-steps", type=int, default=3000, help="steps of the 100%% sweep")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "merge.duckdb"
        sweeps = [("shares 0-50%", "0,0.1,0.25,0.5", args.seeds, args.steps)]
        if not args.no_full:
            sweeps.append(("share 100%", "1", args.full_seeds, args.full_steps))
        done = []
        for label, shares, seeds, steps in sweeps:
            sweep_id, wall, runs, sumo = _sweep(db, shares, args, seeds, steps)
            done.append(sweep_id)
            print(f"{label} ({steps} steps, seeds {seeds}): sweep wall {wall:.1f} s on "
                  f"{args.workers} worker(s) "
                  f"({wall / 60:.2f} min); runs' wall {runs:.1f} s, libsumo "
                  f"{100 * sumo / runs:.1f}% of it", flush=True)
            if label.startswith("shares"):
                print(f"  target: <= 10 min on 2 cores: {'yes' if wall <= 600 else 'NO'}")
        with ReportStore(db, read_only=True) as store:
            for sweep_id in done:
                table = sumo_table(store, sweep_id)
                if table is not None:
                    print("\n".join(sumo_markdown(table)[:-2]))
                    print(table[["av_share", "svo", "median_step_ms", "fallback_pct"]]
                          .to_string(index=False))
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(f"{args.steps} steps a run, seeds {args.seeds}; load average {load[0]:.2f} "
          f"{load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
