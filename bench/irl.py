"""Bench (issue 5): max-entropy IRL fit time on the 120 shared I-80 pairs, the held-out table
(IRL human vs calibrated IDM), and weight recovery vs number of synthetic windows.

Run: ``.venv/bin/python bench/irl.py [--seeds 3] [--max-replay-steps N]``. The pairs are read
from ``<project root>/../shared/data/ngsim/i80-pairs`` through the ingest library into a fresh
DuckDB in a temp dir. Recovery: windows drawn from the model's own Laplace Gaussian
(irl.synthetic) with known weights, fitted with the default options.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from socialav.controllers.params import HumanWeights
from socialav.irl.demos import windows_from_events
from socialav.irl.fit import estimate_tau_h, fit_weights
from socialav.irl.synthetic import sample_demonstrations
from socialav.pipeline.fits import fit_irl
from socialav.pipeline.ingest import ingest
from socialav.pipeline.store import Store

PAIRS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ngsim" / "i80-pairs"
TRUE = HumanWeights(acceleration=10.0, desired_speed=0.5, relative_speed=5.0,
                    relative_distance=3.0)


def real_data(max_replay_steps: int | None) -> None:
    if not (PAIRS / "manifest.csv").exists():
        print(f"skipped the real-data part: {PAIRS} not found")
        return
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "i80.duckdb"
        t0 = time.perf_counter()
        ingest([PAIRS], db=db)
        t_ingest = time.perf_counter() - t0
        with Store(db, read_only=True) as store:
            events = store.load_events()
        t0 = time.perf_counter()
        windows = windows_from_events(events)
        tau = estimate_tau_h(events)
        fit = fit_weights(windows, tau)
        t_all = time.perf_counter() - t0
        print(f"I-80 pairs: {len(events)} events, ingest {t_ingest:.2f} s")
        print(f"pooled fit on all {len(events)} pairs: {windows.n_windows} windows, "
              f"tau_H {tau:.3f} s, fit {fit.fit_time_s:.2f} s (windows + tau + fit "
              f"{t_all:.2f} s), {fit.n_iterations} iterations, converged {fit.converged}")
        print("  weights: " + ", ".join(f"{k} {v:.4g}" for k, v in fit.weights.as_dict().items())
              + f"; at bound: {', '.join(fit.at_bound) or 'none'}")
        print(f"  log-likelihood {fit.log_likelihood:.1f} ({fit.mean_log_likelihood:.3f} "
              "per window)")
        t0 = time.perf_counter()
        rep = fit_irl(db, max_replay_steps=max_replay_steps)
        t_cmd = time.perf_counter() - t0
        d = rep.to_dict()
        v = d["validation"]
        print(f"\nfit-irl (train {d['n_train_events']} / held-out {d['n_test_events']}, "
              f"{d['split_rule']}): total {t_cmd:.1f} s, fit {d['optimizer']['fit_time_s']:.2f} s,"
              f" replay {v['replay_time_s']:.1f} s, IDM calibration "
              f"{v['idm_calibration_time_s']:.1f} s")
        print("  weights: " + ", ".join(f"{k} {x:.4g}" for k, x in d["weights"].items())
              + f"; tau_H {d['tau_h_s']:.3f} s; train log-lik per window "
              f"{d['mean_log_likelihood']:.3f}; held-out {v['heldout_mean_log_likelihood']:.3f}"
              f" ({v['heldout_n_windows']} windows)")
        p = v["idm_params"]
        print(f"  calibrated IDM: a {p['max_accel_mps2']:.3f}, b {p['comfort_decel_mps2']:.3f}, "
              f"s0 {p['standstill_gap_m']:.3f} m, T {p['time_headway_s']:.3f} s, "
              f"v0 {p['desired_speed_mps']:.2f} m/s (train spacing RMSE "
              f"{v['idm_train']['spacing_rmse_m']:.3f} m)")
        print(f"  replay fallbacks {v['n_fallbacks']}, soft-gap steps {v['n_soft_steps']}")
        print(f"\n  {'held-out (pooled, ' + str(v['irl']['n_samples']) + ' samples)':<34}"
              f"{'IRL human':>10}{'IDM':>10}")
        for label, key in (("spacing RMSE [m]", "spacing_rmse_m"),
                           ("speed RMSE [m/s]", "speed_rmse_mps"), ("spacing NRMSE [-]", "nrmse")):
            print(f"  {label:<34}{v['irl'][key]:>10.3f}{v['idm'][key]:>10.3f}")
        irl_wins = sum(e["irl"]["spacing_rmse_m"] < e["idm"]["spacing_rmse_m"]
                       for e in v["per_event"])
        print(f"  per event: IRL has the lower spacing RMSE on {irl_wins} of {v['n_events']}")
        med = {m: float(np.median([e[m]["nrmse"] for e in v["per_event"]]))
               for m in ("irl", "idm")}
        print(f"  median per-event NRMSE: IRL {med['irl']:.3f}, IDM {med['idm']:.3f}")


def recovery(seeds: int) -> None:
    print(f"\nrecovery of {TRUE.as_dict()} (tau_H 1.0 s), {seeds} seeds each")
    print(f"  {'windows':>8}{'max rel err':>13}{'mean rel err':>14}{'fit s':>8}   per weight "
          "(mean abs rel err)")
    for n in (50, 100, 200, 400):
        errs, times = [], []
        for seed in range(seeds):
            windows = sample_demonstrations(TRUE, 1.0, n, np.random.default_rng(100 + seed))
            res = fit_weights(windows, 1.0)
            errs.append(np.abs(res.weights.as_array() / TRUE.as_array() - 1.0))
            times.append(res.fit_time_s)
        e = np.array(errs)
        per = ", ".join(f"{k} {x:.3f}" for k, x in zip(TRUE.as_dict(), e.mean(axis=0),
                                                       strict=True))
        print(f"  {n:>8}{e.max():>13.3f}{e.mean():>14.3f}{np.mean(times):>8.2f}   {per}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--max-replay-steps", type=int, default=None)
    args = parser.parse_args()
    real_data(args.max_replay_steps)
    recovery(args.seeds)


if __name__ == "__main__":
    main()
