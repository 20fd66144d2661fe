"""Bench (issue 30): the SUMO ring as a check of the whole setup, and its speed. Measurement
only.

Run: ``.venv/bin/python bench/sumo.py [--quick] [--human idm] [--workers 1] [--no-ssm]
[--engage-s T --warmup-s W] [--seeds 0,1,2]``.

The ring of the Sugiyama experiment (22 vehicles, nominal 230 m, built by netconvert), SUMO's
humans (``--human``, default IDM with flow's ring parameters), 6000 steps of 0.1 s (10
minutes; ``--quick``: 3000), the figures after the default warm-up (300 s; 150 s with
``--quick``). ``--engage-s T``: the AVs drive as SUMO's humans until T (the waves form
first, then the controllers take over); ``--warmup-s W`` then sets where the figures start.
Runs, through ``pipeline.sumo.run_sumo_sweep`` (nothing stored): humans only;
one FollowerStopper (U = the humans' uniform equilibrium speed); one PI with saturation; one
Stackelberg AV at phi = 0 and pi/4 (the default believed human). ``--workers 1`` (default)
runs them one after the other on one core.

Printed, one row per run: speed std and mean after the warm-up [m/s], throughput [veh/h],
minimum bumper gap [m], min TTC [s], fuel (VT-Micro and SUMO's) [L/100 km], collisions and
teleports, the run's wall time [s] with libsumo's and the controllers' share; then the std's
change against humans only and the issue's targets (std >= 1 m/s with humans only, a fall of
>= 30% with FollowerStopper or PI, a Stackelberg run <= 20 s on one core), and the load
average (the machine may be shared).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

# Run as a script, this file's folder is sys.path[0] and its name shadows eclipse-sumo's
# ``sumo`` package (SUMO_HOME): drop the folder before socialav imports it.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from socialav.pipeline.sumo.sweep import run_sumo_sweep  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--human", default="idm")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--no-ssm", action="store_true")
    ap.add_argument("--engage-s", type=float, default=0.0)
    ap.add_argument("--warmup-s", type=float, default=None)
    ap.add_argument("--seeds", default="0", help="seeds, comma-separated (each a run of every "
                    "controller; the std change is against the same seed's humans-only run)")
    args = ap.parse_args()
    steps = 3000 if args.quick else 6000
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        result = run_sumo_sweep(
            Path(tmp) / "bench.duckdb", vehicles=22, ring_length_m=230.0, av_share="0,1/22",
            av_controller="follower-stopper,pi-saturation,stackelberg", svo="0,pi/4",
            human=args.human, seeds=args.seeds, steps=steps, workers=args.workers,
            ssm=not args.no_ssm, store=False, engage_s=args.engage_s,
            warmup_s=args.warmup_s)
    total = time.perf_counter() - t0
    first = result.runs[0]
    print(f"ring {first.ring_length_m:.2f} m (nominal {first.nominal_ring_length_m:g}), "
          f"{first.n_vehicles} vehicles, humans {first.human['spec']}, {steps} steps, "
          f"warm-up {first.warmup_s:g} s, FollowerStopper U {first.command_speed_mps:.3f} m/s, "
          f"SSM {'off' if args.no_ssm else 'on'}, workers {args.workers}, AVs engage at "
          f"{args.engage_s:g} s, initial jitter {first.jitter_m:g} m")
    print(f"{'controller':17s} {'svo':>5s} {'seed':>4s} {'std':>6s} {'mean':>6s} {'veh/h':>6s}"
          f" {'gap min':>7s}"
          f" {'minTTC':>7s} {'L/100':>6s} {'sumoL':>6s} {'coll':>4s} {'tele':>4s}"
          f" {'wall s':>7s} {'sumo%':>6s} {'ctrl%':>6s} {'ms/dec':>7s}")
    bases = {r.seed: r.metrics["speed_std_mps"] for r in result.runs if r.av_controller == "none"}
    base = min(bases.values())
    for r in result.runs:
        m = r.metrics
        ttc = "n/a" if m["min_ttc_s"] is None else f"{m['min_ttc_s']:.2f}"
        med = r.solver["median_step_ms"]
        print(f"{r.av_controller:17s} {r.svo:5.3f} {r.seed:4d} {m['speed_std_mps']:6.3f}"
              f" {m['mean_speed_mps']:6.3f} {m['throughput_veh_h']:6.0f} {m['min_gap_m']:7.2f}"
              f" {ttc:>7s} {m['fuel_l_per_100km']:6.2f} {m['sumo_fuel_l_per_100km']:6.2f}"
              f" {m['collisions']:4d} {m['teleports']:4d} {r.wall_s:7.1f}"
              f" {100 * r.sumo_s / r.wall_s:6.1f} {100 * r.controller_s / r.wall_s:6.1f}"
              f" {'n/a' if med is None else f'{med:.3f}':>7s}")
    print("std change against humans only:")
    for r in result.runs:
        if r.av_controller != "none":
            b = bases[r.seed]
            change = (r.metrics["speed_std_mps"] - b) / b if b > 0 else float("nan")
            print(f"  {r.av_controller:17s} svo {r.svo:.3f} seed {r.seed}: {100 * change:+.1f}%")
    damped = all(r.metrics["speed_std_mps"] <= 0.7 * bases[r.seed] for r in result.runs
                 if r.av_controller in ("follower-stopper", "pi-saturation"))
    slowest = max((r.wall_s for r in result.runs if r.av_controller == "stackelberg"),
                  default=float("nan"))
    print(f"targets: humans-only std >= 1 m/s: {'yes' if base >= 1.0 else 'NO'} (least "
          f"{base:.3f}); "
          f"FollowerStopper and PI fall >= 30%: {'yes' if damped else 'NO'}; "
          f"Stackelberg run <= 20 s: {'yes' if slowest <= 20.0 else 'NO'} ({slowest:.1f} s)")
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(f"sweep wall {total:.1f} s; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
          f"on {os.cpu_count()} cores", file=sys.stdout)


if __name__ == "__main__":
    main()
