"""Bench (issue 10): the learned human against a calibrated IDM on real I-80 pairs, by variant.

Prints one table: variant x (spacing RMSE, speed RMSE, NRMSE, ratio to the IDM, share of
events where the human is better, replay collisions, fit time), on the 20 shared test pairs
(fit and IDM calibrated on the 100 training pairs) and by K-fold cross-validation over all 120
(``--cv``; variants in ``--cv-variants``; folds by driver, which on the shared pairs, one event
per driver, are the event folds). Then the per-driver study on all 120 pairs (each driver fitted
on its event's first half, scored on the second: ``irl.per_driver_report``; ``--per-driver-steps``
and ``--per-driver-evals`` cap its fits, ``--no-per-driver`` skips it), the timings of the
targets (pure fit on 100 pairs, trajectory stage, ``validate`` on 20 pairs), and recovery from
closed-loop ``HumanPlanner`` demonstrations (``--recovery``). ``--closing-speed`` prints how fast
the max-entropy road-bound fit closes a gap far above its desired one, w_rd scaled.

Run: ``.venv/bin/python bench/irl.py [--cv 5] [--cv-variants default,issue5] [--workers 2]
[--refine-evals 40] [--per-driver-steps 300] [--recovery]``. The pairs are read from
``<project root>/../shared/data/ngsim/i80-pairs`` into a fresh DuckDB in a temp dir.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from socialav.controllers.params import HumanWeights
from socialav.irl.demos import EventSamples
from socialav.irl.human_model import (
    HumanFit,
    HumanFitOptions,
    cross_validate,
    fit_human,
    validate_human,
)
from socialav.irl.one_step_fit import OneStepFitOptions
from socialav.irl.per_driver import PerDriverOptions
from socialav.irl.per_driver_report import PerDriverReport, per_driver_study
from socialav.irl.refine import RefineOptions
from socialav.irl.synthetic import closed_loop_demonstrations
from socialav.irl.trajectory_fit import TrajectoryFitOptions
from socialav.irl.validate import ReplayOptions, ValidationReport, calibrate_idm, replay_human
from socialav.pipeline.engine import LocalEngine
from socialav.pipeline.fits import fit_irl, load_chosen_events
from socialav.pipeline.ingest import ingest
from socialav.pipeline.store import Store
from socialav.pipeline.validation import validate_fit

PAIRS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ngsim" / "i80-pairs"


def variants(refine_evals: int, workers: int) -> dict[str, tuple[str, HumanFitOptions]]:
    base = HumanFitOptions()
    refine = RefineOptions(max_evaluations=refine_evals, workers=max(workers, 1))
    return {
        "issue5": ("issue 5: d_s 5 m, tau p5 gap/v", HumanFitOptions(
            ds_estimator="table-i", tau_estimator="percentile")),
        "default": ("d_s p1 gap, tau median line", base),
        "cs-preview": ("+ constant-speed preview", replace(
            base, replay=ReplayOptions(preview="constant-speed"))),
        "ca-preview": ("+ constant-accel preview", replace(
            base, replay=ReplayOptions(preview="constant-accel"))),
        "vl-1.2": ("+ speed limit x 1.2", replace(
            base, replay=ReplayOptions(speed_limit_scale=1.2))),
        "vl-1.5": ("+ speed limit x 1.5", replace(
            base, replay=ReplayOptions(speed_limit_scale=1.5))),
        "vl-2": ("+ speed limit x 2", replace(
            base, replay=ReplayOptions(speed_limit_scale=2.0))),
        "refine-vl1.2": ("+ refine, speed limit x 1.2", replace(
            base, refine=refine, replay=ReplayOptions(speed_limit_scale=1.2))),
        "refine-vl1.5": ("+ refine, speed limit x 1.5", replace(
            base, refine=refine, replay=ReplayOptions(speed_limit_scale=1.5))),
        "drop-active": ("+ drop constraint windows", replace(
            base, constraint_windows="drop-active")),
        "refine": ("+ trajectory stage (refine)", replace(base, refine=refine)),
        "refine-ca": ("+ refine, const-accel preview", replace(
            base, refine=refine, replay=ReplayOptions(preview="constant-accel"))),
        "trajectory": ("--method trajectory", replace(
            base, method="trajectory", trajectory=TrajectoryFitOptions(workers=workers))),
        "trajectory-vl": ("--method trajectory, fit v_L x", replace(
            base, method="trajectory", trajectory=TrajectoryFitOptions(
                workers=workers, fit_speed_limit=True))),
        "road": ("+ road bound, v_d = v_L", replace(
            base, replay=ReplayOptions(speed_bound="road"))),
        "road-issue5": ("+ road bound, d_s 5 m, tau p5", replace(
            base, ds_estimator="table-i", tau_estimator="percentile",
            replay=ReplayOptions(speed_bound="road"))),
        "road-drop-active": ("+ road, drop constraint windows", replace(
            base, constraint_windows="drop-active", replay=ReplayOptions(speed_bound="road"))),
        "trajectory-road": ("--method trajectory, road, v_d", replace(
            base, method="trajectory", replay=ReplayOptions(speed_bound="road"),
            trajectory=TrajectoryFitOptions(workers=workers, fit_desired_speed=True))),
        "trajectory-road-long": ("--method traj., road, v_d, all", replace(
            base, method="trajectory", replay=ReplayOptions(speed_bound="road"),
            trajectory=TrajectoryFitOptions(workers=workers, max_steps=None,
                                            fit_desired_speed=True))),
        "trajectory-road-vl": ("--method trajectory, road", replace(
            base, method="trajectory", replay=ReplayOptions(speed_bound="road"),
            trajectory=TrajectoryFitOptions(workers=workers))),
        "trajectory-road-all": ("traj., road, 48 ev. whole", replace(
            base, method="trajectory", replay=ReplayOptions(speed_bound="road"),
            trajectory=TrajectoryFitOptions(workers=workers, max_steps=None, max_events=48))),
        "trajectory-road-headway": ("traj., road, 48 whole, tau d_s", replace(
            base, method="trajectory", replay=ReplayOptions(speed_bound="road"),
            trajectory=TrajectoryFitOptions(workers=workers, max_steps=None, max_events=48,
                                            max_nfev=5, free_weights=()))),
        "trajectory-road-rd": ("traj., road, 48 whole, w_rd t d", replace(
            base, method="trajectory", replay=ReplayOptions(speed_bound="road"),
            trajectory=TrajectoryFitOptions(workers=workers, max_steps=None, max_events=48,
                                            max_nfev=6, free_weights=("relative_distance",)))),
        "trajectory-road-mixed": ("traj., road, + 1 s x speed", replace(
            base, method="trajectory", replay=ReplayOptions(speed_bound="road"),
            trajectory=TrajectoryFitOptions(workers=workers, speed_weight_s=1.0))),
        "trajectory-mixed": ("--method trajectory, + 1 s x speed", replace(
            base, method="trajectory", trajectory=TrajectoryFitOptions(
                workers=workers, speed_weight_s=1.0))),
        "trajectory-long": ("--method trajectory, 600 steps", replace(
            base, method="trajectory", trajectory=TrajectoryFitOptions(
                workers=workers, max_steps=600, fit_speed_limit=True))),
        "one-step": ("--method one-step", replace(
            base, method="one-step", one_step=OneStepFitOptions(workers=workers))),
    }


HEADER = (f"{'variant':<32}{'set':<9}{'spc m':>7}{'spd m/s':>8}{'NRMSE':>7}{'/IDM':>12}"
          f"{'better':>8}{'coll':>5}{'fit s':>8}")


def row(label: str, where: str, spacing: float, speed: float, nrmse: float, ratio: str,
        better: float, collisions: int, fit_s: float) -> str:
    return (f"{label:<32}{where:<9}{spacing:>7.3f}{speed:>8.3f}{nrmse:>7.3f}{ratio:>12}"
            f"{better:>8.0%}{collisions:>5d}{fit_s:>8.1f}")


def test_row(label: str, rep: ValidationReport, fit_s: float) -> str:
    f = rep.pooled_irl
    return row(label, "test20", f.spacing_rmse_m, f.speed_rmse_mps, f.nrmse, f"{rep.ratio:.3f}",
               rep.share_better, rep.n_collisions, fit_s)


def real_data(args: argparse.Namespace) -> None:
    if not (PAIRS / "manifest.csv").exists():
        print(f"skipped the real-data part: {PAIRS} not found")
        return
    table = variants(args.refine_evals, args.workers)
    chosen = [v for v in args.variants.split(",") if v]
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "i80.duckdb"
        ingest([PAIRS], db=db)
        with Store(db, read_only=True) as store:
            frame = store.list_events()
            events = store.load_events([int(e) for e in frame["event_id"]])
            split = dict(zip(frame["event_id"].astype(int), frame["split"], strict=True))
        stored = load_chosen_events(db)
        drivers = dict(zip(stored.event_ids, stored.drivers, strict=True))
        if args.smoke:  # a quick check of the bench itself: a few short events
            events = [replace(e, **{k: getattr(e, k)[:300] for k in (
                "t_s", "gap_m", "speed_mps", "accel_mps2", "lead_speed_mps",
                "speed_limit_mps")}) for e in events[::10]]
        train = [e for e in events if split[e.event_id] != "test"]
        test = [e for e in events if split[e.event_id] == "test"]
        executor = LocalEngine(args.workers) if args.workers > 1 else None
        t0 = time.perf_counter()
        idm = calibrate_idm(train)
        print(f"I-80 pairs: {len(train)} train / {len(test)} test events; IDM calibrated on the "
              f"train pairs in {time.perf_counter() - t0:.1f} s: "
              + ", ".join(f"{k} {v:.3g}" for k, v in idm.params.__dict__.items()))
        lines = [HEADER]
        idm_line = None
        fits = {}
        for key in chosen:
            label, opts = table[key]
            fit = fit_human(train, opts)
            fits[key] = fit
            rep = validate_human(fit, train, test, idm=idm, executor=executor)
            if idm_line is None:
                g = rep.pooled_idm
                idm_line = row("calibrated IDM", "test20", g.spacing_rmse_m, g.speed_rmse_mps,
                               g.nrmse, "1", 0.0, sum(e["idm"]["min_gap_m"] <= 0
                                                      for e in rep.per_event),
                               idm.calibration_time_s)
                lines.append(idm_line)
            lines.append(test_row(label, rep, fit.fit_time_s))
            w = fit.weights
            print(f"  {key}: w ({w.acceleration:.4g}, {w.desired_speed:.3g}, "
                  f"{w.relative_speed:.4g}, {w.relative_distance:.4g}), tau_H {fit.tau_h_s:.3f}"
                  f" s, d_s {fit.ds_m:.2f} m, fit {fit.fit_time_s:.1f} s"
                  + (f" (IRL {fit.irl.fit_time_s:.1f} s + refine {fit.refined.refine_time_s:.1f}"
                     f" s, {fit.refined.n_evaluations} evaluations, train replay RMSE "
                     f"{fit.refined.start_rmse_m:.3f} -> {fit.refined.final_rmse_m:.3f} m)"
                     if fit.refined else "")
                  + (f" ({fit.options.method}: {fit.stage.n_evaluations} evaluations, "
                     f"objective {fit.stage.start_objective:.3f} -> "
                     f"{fit.stage.final_objective:.3f}, {fit.stage.fit_time_s:.1f} s, v_L x "
                     f"{fit.stage.speed_limit_scale:.3f}"
                     + (f", v_d / v_L {fit.replay.desired_speed_scale:.3f}"
                        if fit.replay.desired_speed_scale is not None else "") + ")"
                     if fit.stage else "")
                  + f"; test {rep.pooled_irl.spacing_rmse_m:.3f} m, ratio {rep.ratio:.3f}",
                  flush=True)
        if args.closing_speed:
            closing_speed(fits["road"] if "road" in fits else fit_human(train, table["road"][1]))
        for key in [v for v in args.cv_variants.split(",") if v] if args.cv else []:
            label, opts = table[key]
            t0 = time.perf_counter()
            cv = cross_validate(events, args.cv, opts, executor=executor,
                                drivers=[drivers[e.event_id] for e in events])
            d = cv.as_dict()
            p = d["pooled"]
            if not any(line.startswith("calibrated IDM") and "cv" in line for line in lines):
                lines.append(row("calibrated IDM", f"cv{args.cv}", p["idm_spacing_rmse_m"],
                                 p["idm_speed_rmse_mps"], float("nan"), "1", 0.0, 0, 0.0))
            lines.append(row(label, f"cv{args.cv}", p["irl_spacing_rmse_m"],
                             p["irl_speed_rmse_mps"], float("nan"),
                             f"{d['ratio_mean']:.2f}+-{d['ratio_std']:.2f}",
                             p["share_events_irl_better"], d["n_collisions"],
                             float(np.mean(cv.fit_times_s))))
            print(f"  cv {key} (folds by {cv.fold_by}, {cv.n_drivers} drivers): "
                  f"{time.perf_counter() - t0:.0f} s, fold ratios "
                  + ", ".join(f"{r:.3f}" for r in cv.ratios) + f"; pooled ratio "
                  f"{p['ratio_pooled']:.3f}", flush=True)
        print("\n" + "\n".join(lines))
        print("(spc/spd: pooled spacing/speed RMSE; /IDM: spacing RMSE ratio, for CV the mean "
              "+- sd over folds; better: share of events with the lower spacing RMSE; coll: "
              "replays whose gap reached 0; fit s: human fit time, CV: mean per fold; "
              "NRMSE not pooled over folds)")
        if not args.no_per_driver:
            per_driver(events, [drivers[e.event_id] for e in events], args, executor)
        timings(db, args)


def closing_speed(fit: HumanFit, lead_mps: float = 10.0, gap_m: float = 50.0) -> None:
    """How fast the fitted human closes a gap far above its desired one (issue 28's limit):
    behind a leader at a constant ``lead_mps``, starting ``gap_m`` back at the leader's speed,
    with w_rd scaled. Under f_rd's |.| the QP's closing speed follows w_rd / w_rs, whatever
    the gap error."""
    n = 600
    event = EventSamples(event_id=0, t_s=np.arange(n) * 0.1, gap_m=np.full(n, gap_m),
                         speed_mps=np.full(n, lead_mps), accel_mps2=np.zeros(n),
                         lead_speed_mps=np.full(n, lead_mps),
                         speed_limit_mps=np.full(n, lead_mps))
    w = fit.weights
    print(f"\nclosing a gap: leader at {lead_mps} m/s, follower {gap_m} m back at its speed, "
          f"desired gap {fit.ds_m + fit.tau_h_s * lead_mps:.1f} m (the max-ent road fit, "
          "w_rd scaled)")
    for factor in (1.0, 2.0, 4.0, 8.0):
        scaled = replace(w, relative_distance=w.relative_distance * factor)
        r = replay_human(event, scaled, fit.tau_h_s, standstill_gap_m=fit.ds_m,
                         options=fit.replay)
        print(f"  w_rd x {factor:g} (w_rd / w_rs {scaled.relative_distance / w.relative_speed:.3f}"
              f"): closing speed at 10 s {r.speed_mps[100] - lead_mps:.2f} m/s; gap "
              f"{r.gap_m[100]:.1f} m at 10 s, {r.gap_m[300]:.1f} m at 30 s")


PER_DRIVER_LABELS = {"pooled": "pooled human", "alone": "per-driver human",
                     "map": "per-driver human, MAP prior", "idm": "per-driver IDM",
                     "pooled_idm": "pooled IDM"}


def per_driver_table(report: PerDriverReport) -> str:
    d = report.as_dict()
    lines = [f"{'model':<30}{'spc m':>8}{'spd m/s':>9}{'/like':>8}{'median':>8}{'better':>8}"
             f"{'coll':>6}{'/pIDM':>7}  like"]
    for name, m in d["models"].items():
        like = "against" in m
        lines.append(f"{PER_DRIVER_LABELS[name]:<30}{m['spacing_rmse_m']:>8.3f}"
                     f"{m['speed_rmse_mps']:>9.3f}"
                     + (f"{m['ratio_spacing_rmse']:>8.3f}{m['median_event_ratio']:>8.3f}"
                        f"{m['share_events_better']:>8.0%}" if like else " " * 24)
                     + f"{m['n_collisions']:>6d}{m['ratio_to_pooled_idm']:>7.3f}  "
                     + (PER_DRIVER_LABELS[m["against"]] if like else ""))
    return "\n".join(lines)


def per_driver(events: list[EventSamples], drivers: list[str], args: argparse.Namespace,
               executor: LocalEngine | None) -> None:
    """Each driver fitted on its event's first half, scored on the second (issue 28)."""
    options = PerDriverOptions(fit_steps=args.per_driver_steps, max_nfev=args.per_driver_evals)
    t0 = time.perf_counter()
    report = per_driver_study(events, drivers, HumanFitOptions(), options, executor=executor)
    d = report.as_dict()
    print(f"\nper-driver study: {d['n_events']} events ({d['n_drivers']} drivers), fitted on "
          f"each first half (at most {options.fit_steps} steps, {options.max_nfev} evaluations"
          f"), scored on each second half; pooled max-ent fit and IDM on all first halves "
          f"({d['pooled_fit_time_s']:.0f} s), drivers {d['drivers_time_s']:.0f} s on "
          f"{args.workers} workers, total {time.perf_counter() - t0:.0f} s; sigma_e "
          f"{d['sigma_e_m']:.3f} m")
    print(per_driver_table(report))
    print("(/like: pooled spacing RMSE ratio to the like model; median: of the per-event "
          "ratios; better: share of events with the lower spacing RMSE than the like model; "
          "/pIDM: spacing RMSE ratio to the pooled IDM)")


def timings(db: Path, args: argparse.Namespace) -> None:
    """The targets' timings through the library the CLI calls."""
    t0 = time.perf_counter()
    rep = fit_irl(db, max_replay_steps=1, events_where="event_id % 10 = 1" if args.smoke
                  else None)
    t_fit = time.perf_counter() - t0
    print(f"\nfit-irl (pure, 100 pairs): human fit {rep.human.fit_time_s:.1f} s "
          f"(whole command with a 1-step validation {t_fit:.1f} s)")
    t0 = time.perf_counter()
    out = validate_fit(db, rep.fit_id, "split = 'test'" if not args.smoke else "event_id < 3",
                       workers=args.workers)
    print(f"validate on the 20 test pairs: {time.perf_counter() - t0:.1f} s "
          f"(replay {out.validation.replay_time_s:.1f} s, IDM calibration "
          f"{out.validation.idm.calibration_time_s:.1f} s), ratio {out.validation.ratio:.3f}")


def recovery(args: argparse.Namespace) -> None:
    true = HumanWeights(acceleration=1.0, desired_speed=0.05, relative_speed=0.5,
                        relative_distance=0.3)
    tau, ds = 1.2, 3.0
    t0 = time.perf_counter()
    events: list[EventSamples] = closed_loop_demonstrations(
        true, tau, ds, args.recovery_events, np.random.default_rng(0))
    print(f"\nrecovery from {len(events)} closed-loop HumanPlanner events (60 s, input noise "
          f"0.15 m/s^2; generated in {time.perf_counter() - t0:.0f} s), truth w "
          f"{tuple(true.as_array())}, tau_H {tau} s, d_s {ds} m")
    truth_ratio = true.as_array() / true.acceleration
    for label, opts in (("pure IRL", HumanFitOptions()),
                        ("IRL + trajectory stage", HumanFitOptions(refine=RefineOptions(
                            max_evaluations=args.refine_evals, workers=args.workers)))):
        fit = fit_human(events, opts)
        w = fit.weights.as_array()
        ratio_err = (w / w[0]) / truth_ratio - 1.0
        print(f"  {label:<24} w/w_a rel err (ds, rs, rd) "
              + ", ".join(f"{x:+.2f}" for x in ratio_err[1:])
              + f"; scale w_a {w[0]:.3g} (truth 1); tau_H {fit.tau_h_s:.3f} "
              f"({fit.tau_h_s / tau - 1:+.1%}); d_s {fit.ds_m:.3f} ({fit.ds_m / ds - 1:+.1%});"
              f" {fit.fit_time_s:.0f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--variants", default="default,vl-1.5,refine,trajectory,"
                                              "trajectory-vl,trajectory-mixed,one-step")
    parser.add_argument("--cv", type=int, default=5)
    parser.add_argument("--cv-variants", default="issue5,default")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--refine-evals", type=int, default=RefineOptions().max_evaluations)
    parser.add_argument("--recovery", action="store_true")
    parser.add_argument("--closing-speed", action="store_true",
                        help="how fast the max-ent road fit closes a far gap, w_rd scaled")
    parser.add_argument("--no-per-driver", action="store_true")
    parser.add_argument("--per-driver-steps", type=int, default=PerDriverOptions().fit_steps)
    parser.add_argument("--per-driver-evals", type=int, default=PerDriverOptions().max_nfev)
    parser.add_argument("--recovery-events", type=int, default=12)
    parser.add_argument("--skip-real", action="store_true")
    parser.add_argument("--smoke", action="store_true", help="a few short events only")
    args = parser.parse_args()
    if not args.skip_real:
        real_data(args)
    if args.recovery:
        recovery(args)


if __name__ == "__main__":
    main()
