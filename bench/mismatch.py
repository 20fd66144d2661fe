"""Model mismatch and online IRL (issue 11): how much of the prosocial AV's benefit survives
when the human behind it is not the AV's model, with and without ``--adapt``.

For each true follower HV0 (``--hv0`` SPECs), the commute (first ``--steps`` steps) is run at
phi = 0 and phi = pi/4 three ways: the AV knows HV0 (belief = the truth; not for an IDM), the AV
plans with the belief ``--belief`` (no adaptation), and the same belief with online IRL. The
HV0 gap cut is 100 (gap(pi/4) - gap(0)) / gap(0); "kept" is the cut as a share of the known
case's. Prediction error: |u_H[0] predicted - applied| at pi/4 (median). Belief quality at the
end of the adaptive pi/4 run: cosine of the weights with the truth, tau_H and d_s.

    python bench/mismatch.py [--steps 3000] [--db DB --belief fit:ID]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from socialav.irl.online import cosine
from socialav.pipeline.evaluate import run_sweep
from socialav.pipeline.models import parse_model_spec
from socialav.pipeline.runs import RunResult
from socialav.pipeline.scenarios import commute_profile, scenario_from_profile

FOLLOWERS = ("default", "weights:4,0.01,1.5,0.8,1.4,6", "weights:0.5,0.2,2,1,0.8,4", "idm")


def _cut(runs: tuple[RunResult, ...], name: str, what: str) -> float:
    ego, pro = (r.metrics.vehicles[name] for r in runs)
    a, b = (getattr(ego, what), getattr(pro, what))
    return 100.0 * (b - a) / a


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--db", type=Path, default=Path("unused.duckdb"))
    ap.add_argument("--belief", default="default", help="the AV's belief SPEC")
    ap.add_argument("--hv0", action="append", default=None,
                    help="a true follower (SPEC or idm); repeat for several")
    args = ap.parse_args()
    pv = commute_profile()
    scenario = scenario_from_profile("commute", pv[:args.steps + 1], float(pv.max()))
    followers = args.hv0 or list(FOLLOWERS[1:])
    belief = parse_model_spec(args.belief, args.db)
    print(f"commute, first {args.steps} steps ({args.steps / 10:.0f} s); AV belief "
          f"{belief.spec}; HV0 gap / time-headway cut = prosocial vs egoistic")
    print(f"{'true HV0':34s} {'AV plans with':14s} {'gap cut %':>9s} {'THW cut %':>9s} "
          f"{'kept %':>7s} {'pred err':>9s} {'min gap HV0':>11s} {'median ms':>9s} "
          f"{'belief cos/tau/ds':>20s}")
    for hv0 in followers:
        rows: list[tuple[str, tuple[RunResult, ...]]] = []
        if hv0 != "idm":
            rows.append(("truth", run_sweep(args.db, scenarios=[scenario], svo=[0, math.pi / 4],
                                            av_model=hv0, hv0="same", record=False,
                                            store=False, workers=2).runs))
        for adapt in (False, True):
            rows.append(("belief+adapt" if adapt else "belief",
                         run_sweep(args.db, scenarios=[scenario], svo=[0, math.pi / 4],
                                   av_model=args.belief, hv0=hv0, adapt=adapt, record=False,
                                   store=False, workers=2).runs))
        known = _cut(rows[0][1], "HV0", "mean_gap_m") if hv0 != "idm" else float("nan")
        for label, runs in rows:
            gap = _cut(runs, "HV0", "mean_gap_m")
            thw = _cut(runs, "HV0", "mean_time_headway_s")
            pred = float(np.nanmedian(runs[1].trace.prediction_error))
            min_gap = min(r.metrics.vehicles["HV0"].min_gap_m for r in runs)
            ms = float(np.median(runs[1].trace.av_step_s)) * 1e3
            quality = ""
            if label == "belief+adapt" and hv0 != "idm":
                true = parse_model_spec(hv0, args.db).model
                last = runs[1].beliefs[-1]
                quality = (f"{cosine(last.weights, true.weights):.3f}/{last.tau_h_s:.2f}/"
                           f"{last.ds_m:.1f}")
            kept = 100.0 * gap / known if math.isfinite(known) and known else float("nan")
            print(f"{hv0:34s} {label:14s} {gap:9.1f} {thw:9.1f} {kept:7.0f} {pred:9.2e} "
                  f"{min_gap:11.2f} {ms:9.2f} {quality:>20s}")


if __name__ == "__main__":
    main()
