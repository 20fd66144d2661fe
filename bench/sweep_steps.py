"""Bench (issue 12): the control steps of the full default sweep as its target reads them
(commute + every NGSIM leader in ``DB`` x the paper's four angles, recordings on, 2 workers,
the runs stored), with a stall detector beside it, and the runs with the slowest steps run
again alone.

Run: ``.venv/bin/python bench/sweep_steps.py DB [--limit K] [--workers 2]``.
The sweep is ``run_sweep`` as ``socialav evaluate --scenario commute,ngsim --workers 2
--record DIR`` runs it, on a copy of ``DB`` in a temporary folder (``DB`` is not changed).
Reported: wall time; the maximum step (wall and its thread CPU time) and how many steps took
over 20 and 50 ms; the steps that waited for a core (wall - CPU over 5, 10 and 20 ms).

The stall detectors are one process per core, pinned to it (Linux), at the highest priority
they may take (nice -20 needs CAP_SYS_NICE; otherwise the default priority, and they say so).
Each sleeps 2 ms at a time and records every gap over 20 ms, with its core's steal time
(/proc/stat: time the host of a virtual machine ran something else on that virtual core). A
gap seen at the highest priority is a stall of that core, not the sweep's own doing: a step
as slow as such a gap was most likely caught in it.

After the sweep, the runs with a step over RERUN_MS run again in this process, alone and
without recordings (``rerun_slowest``): a run is deterministic, so its slow step's time again
says how much of it was the controller's work.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from socialav.pipeline.evaluate import PAPER_SVO, run_sweep
from socialav.pipeline.runs import RunResult, run_scenario
from socialav.pipeline.scenarios import resolve_scenarios

# A detector (``python -c DETECTOR CPU``), pinned to core CPU: it polls until its stdin
# closes, then prints.
DETECTOR = r"""
import os, sys, time, threading
cpu = int(sys.argv[1])
try:
    os.sched_setaffinity(0, {cpu})
    where = f"core {cpu}"
except (AttributeError, OSError):
    where = "any core"
try:
    os.setpriority(os.PRIO_PROCESS, 0, -20)
    prio = "nice -20"
except OSError:
    prio = "default priority: nice -20 not permitted"
def steal():
    try:
        with open("/proc/stat") as f:
            for line in f:
                if line.startswith(f"cpu{cpu} "):
                    return int(line.split()[8])
    except (OSError, IndexError, ValueError):
        pass
    return -1
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
s0, gaps = steal(), []
t0 = last = time.monotonic()
while not stop.is_set():
    time.sleep(0.002)
    now = time.monotonic()
    if now - last > 0.02:
        gaps.append((now - t0, 1e3 * (now - last)))
    last = now
top = sorted(gaps, key=lambda g: -g[1])[:4]
ticks = steal() - s0 if s0 >= 0 else -1
print(f"stall detector on {where} ({prio}): {len(gaps)} gaps over 20 ms in {now - t0:.0f} s"
      + "; largest " + (", ".join(f"{ms:.1f} ms at {t:.0f} s" for t, ms in top) or "none")
      + (f"; steal {ticks / os.sysconf('SC_CLK_TCK'):.2f} s" if ticks >= 0 else ""))
""".strip()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("db", type=Path, help="DuckDB database with NGSIM events (copied)")
    ap.add_argument("--limit", type=int, default=None, help="only the first K NGSIM leaders")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    scen = "commute,ngsim" if args.limit is None else ",".join(
        ["commute"] + [f"ngsim:{i}" for i in range(1, args.limit + 1)])
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "sweep.duckdb"
        shutil.copy(args.db, db)
        detectors = [subprocess.Popen([sys.executable, "-c", DETECTOR, str(cpu)],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
                     for cpu in range(os.cpu_count() or 1)]
        t0 = time.perf_counter()
        try:
            sweep = run_sweep(db, scenarios=scen, svo=PAPER_SVO, workers=args.workers,
                              record=True, record_dir=Path(tmp) / "recordings",
                              progress=lambda *a: None)
        finally:
            wall = time.perf_counter() - t0
            stalls = [d.communicate("")[0].strip() for d in detectors]
        reruns = rerun_slowest(sweep.runs, db, scen)
    runs = [r for r in sweep.runs if r.config.svo > 0.0]     # phi = 0 plans skip the walk
    w = np.concatenate([r.trace.av_step_s for r in sweep.runs]) * 1e3
    c = np.concatenate([r.trace.av_step_cpu_s for r in sweep.runs]) * 1e3
    wait = w - c
    i = int(np.argmax(w))
    print(f"sweep: {len(sweep.runs)} runs ({len(runs)} at phi > 0), {w.size} steps, "
          f"{args.workers} workers, recordings on; {os.cpu_count()} cores; wall {wall:.1f} s")
    print(f"steps: median {np.median(w):.2f} ms, p99 {np.percentile(w, 99):.2f} ms, max "
          f"{w[i]:.1f} ms (its CPU {c[i]:.1f} ms); max CPU {np.nanmax(c):.1f} ms; over 20 ms "
          f"{int(np.sum(w > 20))}, over 50 ms {int(np.sum(w > 50))}")
    at = [(float(t), r, k) for r in sweep.runs for k, t in enumerate(r.trace.av_step_s)]
    for t, r, k in sorted(at, key=lambda x: -x[0])[:3]:
        print(f"  {1e3 * t:.1f} ms: {r.scenario} phi {r.config.svo:.4f} step {k} of "
              f"{r.trace.n_steps}, {int(r.trace.iterations[k])} piece QPs, CPU "
              f"{1e3 * float(r.trace.av_step_cpu_s[k]):.1f} ms")
    print(f"waiting for a core (wall - CPU): over 5 ms {int(np.sum(wait > 5))}, over 10 ms "
          f"{int(np.sum(wait > 10))}, over 20 ms {int(np.sum(wait > 20))}; max "
          f"{np.nanmax(wait):.1f} ms")
    kinds: dict[str, int] = {}
    for r in sweep.runs:
        for kind, n in r.solver_stats()["fallbacks_by_kind"].items():
            if kind != "none":
                kinds[kind] = kinds.get(kind, 0) + n
    br = np.concatenate([r.trace.br_error for r in sweep.runs])
    br = br[np.isfinite(br)]
    print(f"fallbacks {sum(kinds.values())} {kinds}; br_error <= 1e-5 on "
          f"{100 * np.mean(br <= 1e-5):.4f}% of {br.size} certified steps, max {br.max():.1e}")
    print("\n".join(stalls))
    if reruns:
        print(f"the {len(reruns)} runs with a step over {RERUN_MS:.0f} ms run again, alone "
              f"(a run is deterministic: the same piece QPs, checked):")
        fast = {}
        for r, again in reruns:
            k = int(np.argmax(r.trace.av_step_s))
            fast[id(r)] = np.minimum(r.trace.av_step_s, again.trace.av_step_s)
            print(f"  {r.scenario} phi {r.config.svo:.4f} step {k}: "
                  f"{1e3 * r.trace.av_step_s[k]:.1f} ms in the sweep, "
                  f"{1e3 * again.trace.av_step_s[k]:.2f} ms again; the run's "
                  f"slowest step again {1e3 * again.trace.av_step_s.max():.1f} ms")
        best = max(float(fast.get(id(r), r.trace.av_step_s).max()) for r in sweep.runs)
        print(f"max step over the sweep with those runs' steps at the faster of the two times: "
              f"{1e3 * best:.1f} ms")


# Runs with a step slower than this are run again after the sweep (``rerun_slowest``).
RERUN_MS = 20.0
RERUN_MAX = 12


def rerun_slowest(runs: list[RunResult], db: Path, scen: str
                  ) -> list[tuple[RunResult, RunResult]]:
    """The runs (at most RERUN_MAX, slowest first) with a step over RERUN_MS, each run again
    in this process without a recording, with the detectors stopped. A run is deterministic,
    so a step that is slow in the sweep and fast again was slowed by the machine (a core's
    stall, another process), not by the controller's own work."""
    slow = sorted((r for r in runs if r.trace.av_step_s.max() * 1e3 > RERUN_MS),
                  key=lambda r: -float(r.trace.av_step_s.max()))[:RERUN_MAX]
    if not slow:
        return []
    by_name = {sc.name: sc for sc in resolve_scenarios(scen, db=db)}
    out = []
    for r in slow:
        again = run_scenario(by_name[r.scenario], r.config)
        if not np.array_equal(again.trace.iterations, r.trace.iterations):
            raise RuntimeError(f"{r.scenario} phi {r.config.svo}: the run again took other "
                               "piece QPs")
        out.append((r, again))
    return out


if __name__ == "__main__":
    main()
