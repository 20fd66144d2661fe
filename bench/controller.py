"""Bench (issue 3): the Stackelberg controller over the commute run, against a nested baseline.

Run: ``.venv/bin/python bench/controller.py [--quick STEPS] [--no-angles]``. Single-threaded BLAS
throughout (threadpoolctl). Prints, at phi = pi/4 over the commute (speed limit = its max):
per-step wall time (median, p95, p99, max), mean piece iterations, fallbacks by kind, max
br_error and the share of steps with br_error <= 1e-5; then a nested baseline (Sadigh et al.
2016: scipy SLSQP on u_AV with the input bounds and the AV's state rows, the human's QP re-solved
by HumanPlanner inside every function evaluation, finite-difference gradients) on 50 states of
the same trace, its median time per step and the bilevel cost ratio ours / nested (both costs
evaluated with an independent best response); then the commute at phi = 0, pi/12, pi/6, pi/4
with fallbacks, exceptions, mean gaps and time headways.
"""

from __future__ import annotations

import argparse
import time
import traceback

import numpy as np
from scipy.optimize import minimize
from socialav.controllers import (
    DEFAULT_HUMAN_WEIGHTS,
    HumanPlanner,
    IDMParams,
    StackelbergController,
)
from socialav.controllers.loop import FALLBACK_CODES, Trace, pv_preview, simulate
from socialav.controllers.metrics import compute_metrics
from socialav.pipeline.scenarios import commute_profile
from threadpoolctl import threadpool_limits

ANGLES = (0.0, np.pi / 12, np.pi / 6, np.pi / 4)
N_BASELINE = 50


def make_controller(phi: float, vmax: float) -> StackelbergController:
    return StackelbergController(weights=DEFAULT_HUMAN_WEIGHTS, svo=phi, tau_h=1.0,
                                 speed_limit=vmax)


def run(pv: np.ndarray, phi: float, keep_plans: bool = False
        ) -> tuple[Trace, StackelbergController]:
    vmax = float(pv.max())
    ctrl = make_controller(phi, vmax)
    tr = simulate(pv, ctrl, HumanPlanner(ctrl.human_params), IDMParams(desired_speed_mps=vmax),
                  keep_plans=keep_plans)
    return tr, ctrl


def fallback_counts(tr: Trace) -> dict[str, int]:
    return {FALLBACK_CODES[i] or "none": int((tr.fallback == i).sum())
            for i in range(len(FALLBACK_CODES))}


def nested_cost(ctrl: StackelbergController, human: HumanPlanner, av_x0: np.ndarray,
                h_x0: np.ndarray, pv: np.ndarray, u: np.ndarray) -> float:
    """Bilevel cost (eq. 7) of AV inputs u with the human's best response re-solved."""
    av_states = ctrl.model.predict(av_x0, u, pv)
    br = human.plan(h_x0, av_states[:, 1])
    return ctrl.bilevel_cost(av_x0, pv, u, br.states[1:, 1])


def nested_plan(ctrl: StackelbergController, human: HumanPlanner, av_x0: np.ndarray,
                h_x0: np.ndarray, pv: np.ndarray) -> tuple[np.ndarray, float]:
    """SLSQP on u_AV from the egoistic plan; returns (u, cost)."""
    rows = ctrl.avqp.rows
    u0, _, _, _ = ctrl.egoistic.solve_inputs(av_x0, pv)
    _, lo, hi = ctrl.avqp.vectors(av_x0, pv)
    g = ctrl.avqp.G
    lo_g, hi_g = lo[rows.states], hi[rows.states]
    cons = [{"type": "ineq", "fun": lambda u: g @ u - lo_g, "jac": lambda u: g},
            {"type": "ineq", "fun": lambda u: hi_g - g @ u, "jac": lambda u: -g}]
    res = minimize(lambda u: nested_cost(ctrl, human, av_x0, h_x0, pv, u), u0, method="SLSQP",
                   bounds=list(zip(lo[rows.inputs], hi[rows.inputs], strict=True)),
                   constraints=cons, options={"maxiter": 100, "ftol": 1e-9})
    u = np.clip(res.x, lo[rows.inputs], hi[rows.inputs])
    return u, nested_cost(ctrl, human, av_x0, h_x0, pv, u)


def main_run(pv: np.ndarray) -> None:
    phi = np.pi / 4
    t0 = time.perf_counter()
    tr, ctrl = run(pv, phi, keep_plans=True)
    wall = time.perf_counter() - t0
    ms = tr.av_step_s * 1e3
    br = tr.br_error
    fin = np.isfinite(br)
    print(f"== Stackelberg, phi = pi/4, {tr.n_steps} steps of the commute ({wall:.1f} s wall)")
    print(f"step time ms: median {np.median(ms):.2f}  p95 {np.percentile(ms, 95):.2f}  "
          f"p99 {np.percentile(ms, 99):.2f}  max {ms.max():.2f}")
    print(f"piece iterations: mean {tr.iterations.mean():.2f}  max {tr.iterations.max()}")
    print(f"fallbacks: {fallback_counts(tr)}")
    print(f"br_error: max {np.nanmax(br) if fin.any() else float('nan'):.3g}  "
          f"share <= 1e-5 {np.mean(fin & (br <= 1e-5)):.4f} (NaN steps counted as misses: "
          f"{int((~fin).sum())})")
    # nested baseline on every ~(T/50)-th state of the same trace
    stride = max(tr.n_steps // N_BASELINE, 1)
    ks = np.arange(0, tr.n_steps, stride)[:N_BASELINE]
    human = HumanPlanner(ctrl.human_params, ctrl.model)
    n = ctrl.model.horizon
    times, ratios, full_ratios, diffs = [], [], [], []
    for k in ks:
        av_x0 = np.array([tr.gap_m[k, 0], tr.speed_mps[k, 0], tr.accel_mps2[k, 0]])
        h_x0 = np.array([tr.gap_m[k, 1], tr.speed_mps[k, 1], tr.accel_mps2[k, 1]])
        prev = pv_preview(pv, int(k), n)
        t1 = time.perf_counter()
        _, c_nested = nested_plan(ctrl, human, av_x0, h_x0, prev)
        times.append(time.perf_counter() - t1)
        c_ours = nested_cost(ctrl, human, av_x0, h_x0, prev, tr.plans[int(k)].u_av)
        ratios.append(c_ours / c_nested if c_nested > 0 else 1.0)
        diffs.append((c_ours - c_nested, c_ours, c_nested, int(k)))
        # the same state solved cold with the piece walk run to convergence (up to 50 pieces)
        full = StackelbergController(weights=DEFAULT_HUMAN_WEIGHTS, svo=phi, tau_h=1.0,
                                     speed_limit=ctrl.human_params.speed_limit_mps,
                                     max_piece_iterations=50)
        u_full = full.plan(av_x0, h_x0, prev).u_av
        c_full = nested_cost(ctrl, human, av_x0, h_x0, prev, u_full)
        full_ratios.append(c_ours / c_full if c_full > 0 else 1.0)
    r = np.array(ratios)
    print(f"== nested baseline (SLSQP + HumanPlanner per evaluation) on {ks.size} states "
          f"(every {stride}th step)")
    print(f"nested time per step: median {np.median(times) * 1e3:.1f} ms; ours on the same "
          f"steps: median {np.median(ms[ks]):.2f} ms")
    print(f"bilevel cost ours / nested: median {np.median(r):.4f}  min {r.min():.4f}  "
          f"max {r.max():.4f}  ours lower on {int((r < 1 - 1e-6).sum())}, higher on "
          f"{int((r > 1 + 1e-6).sum())}")
    worst = max(diffs)
    print(f"largest absolute excess ours - nested: {worst[0]:.4g} (ours {worst[1]:.6g}, nested "
          f"{worst[2]:.6g}, step {worst[3]}); worst ratio at step "
          f"{diffs[int(np.argmax(r))][3]} (ours {diffs[int(np.argmax(r))][1]:.4g}, nested "
          f"{diffs[int(np.argmax(r))][2]:.4g})")
    fr = np.array(full_ratios)
    print(f"bilevel cost ours (in the loop, one piece QP per step) / full walk (cold, up to 50 "
          f"pieces): median {np.median(fr):.6f}  max {fr.max():.6f}")


def angles_run(pv: np.ndarray) -> None:
    print(f"== commute at four angles ({pv.shape[0] - 1} steps each)")
    for phi in ANGLES:
        try:
            t0 = time.perf_counter()
            tr, _ = run(pv, phi)
            wall = time.perf_counter() - t0
        except Exception:  # noqa: BLE001 - the bench reports, it does not stop
            print(f"phi = {phi:.4f}: EXCEPTION\n{traceback.format_exc()}")
            continue
        m = compute_metrics(tr)
        br = tr.br_error
        ms = tr.av_step_s * 1e3
        gaps = " ".join(f"{k} {v.mean_gap_m:.2f}" for k, v in m.vehicles.items())
        heads = " ".join(f"{k} {v.mean_time_headway_s:.3f}" for k, v in m.vehicles.items())
        print(f"phi = {phi:.4f} ({wall:.0f} s): exceptions 0; fallbacks {fallback_counts(tr)}; "
              f"median {np.median(ms):.2f} ms, max {ms.max():.1f} ms; br<=1e-5 share "
              f"{np.mean(np.isfinite(br) & (br <= 1e-5)):.4f}")
        print(f"   mean gap m: {gaps}; traffic {m.traffic_mean_gap_m:.2f}")
        print(f"   mean time headway s: {heads}; traffic {m.traffic_mean_time_headway_s:.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", type=int, default=0, help="limit the commute to STEPS steps")
    ap.add_argument("--no-angles", action="store_true", help="skip the four-angle runs")
    args = ap.parse_args()
    pv = commute_profile()
    if args.quick:
        pv = pv[:args.quick + 1]
    with threadpool_limits(1):
        main_run(pv)
        if not args.no_angles:
            angles_run(pv)


if __name__ == "__main__":
    main()
