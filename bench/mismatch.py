"""Model mismatch and online IRL (issue 11): how much of the prosocial AV's benefit survives
when the human behind it is not the AV's model, with and without ``--adapt``.

The study of ``pipeline/mismatch.py`` (what ``socialav mismatch`` runs), not stored: for each
true follower HV0 (``--hv0`` SPECs), the commute (first ``--steps`` steps) at phi = 0 and pi/4
three ways: the AV knows HV0 (not for an IDM), the AV plans with ``--belief``, and the same
belief with online IRL. Prints the report's table plus the AV's median step time per row (at
pi/4, the refits included) and the mean over the run.

    python bench/mismatch.py [--steps 2000] [--db DB --belief fit:ID] [--hv0 SPEC ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from socialav.pipeline.mismatch import commute_head, mismatch_markdown, mismatch_study

FOLLOWERS = ("weights:4,0.01,1.5,0.8,1.4,6", "weights:0.5,0.2,2,1,0.8,4", "idm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--db", type=Path, default=Path("unused.duckdb"))
    ap.add_argument("--belief", default="default", help="the AV's belief SPEC")
    ap.add_argument("--hv0", action="append", default=None,
                    help="a true follower (SPEC or idm); repeat for several")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    study = mismatch_study(args.db, args.hv0 or list(FOLLOWERS), belief=args.belief,
                           scenario=commute_head(args.steps), workers=args.workers, store=False)
    print("\n".join(mismatch_markdown(study)))
    print(f"{'true HV0':34s} {'AV plans with':14s} {'median step ms':>14s}")
    for r in study.rows:
        print(f"{r.follower:34s} {r.av_plans_with:14s} {r.median_step_ms:14.2f}")
    for follower, run in study.adaptive_runs:
        fits = [b.fit_time_s for b in run.beliefs[1:]]
        print(f"adaptive pi/4 run, HV0 {follower}: {len(fits)} refits, median refit "
              f"{np.median(fits) if fits else float('nan'):.2f} s; AV step median "
              f"{np.median(run.trace.av_step_s) * 1e3:.2f} ms, mean "
              f"{np.mean(run.trace.av_step_s) * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
