"""Bench (issue 25): plans from a reset controller on random states, and warm starts from an
unrelated state.

Run: ``.venv/bin/python bench/cold_starts.py [--states K] [--pairs K] [--cold-kink-walks K]``.
Single-threaded BLAS.

1. ``--states`` seeded random states near car following (the AV's and HV0's gaps within 6 m of
   their equilibrium, speeds 3-26 m/s, HV0 up to 2 m/s off the AV, a PV preview at constant
   acceleration within +-1.2 m/s^2), each planned by a freshly reset controller at phi = pi/4:
   the plan's bilevel cost (eq. 7, exact best response) against nested SLSQP started from the
   plan (Sadigh et al. 2016: SLSQP on u_AV, the human re-solved in every evaluation, the AV's
   constraints linear in u) and against small smooth feasible perturbations of the plan;
   states improvable by more than 1e-4 relative are counted and listed; the plans' time and
   piece QPs. Twice: with the default settings (the first plan searches from one start) and
   with ``cold_first_plan`` (``starts.cold_starts``, ``--cold-kink-walks`` walks at most).
2. ``--pairs`` seeded pairs of such states: the second planned by a controller warm from the
   first, with the jump check (the default; its cold search takes ``cold_starts``) and
   without it, against a reset controller with the default settings.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from controller import exact_cost, nested, perturbation_check  # bench/controller.py
from socialav.controllers import (
    HumanModel,
    HumanPlanner,
    StackelbergController,
    StackelbergSettings,
)
from threadpoolctl import threadpool_limits

N = 30
PHI = np.pi / 4
V_L = 30.0


def random_state(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    v = rng.uniform(3.0, 26.0)
    a = rng.uniform(-1.2, 1.2)
    t = np.arange(1, N + 1) * 0.1
    av = np.array([5.0 + 1.2 * v + rng.uniform(-6, 6), v, rng.uniform(-0.5, 0.5)])
    hv = np.array([5.0 + v + rng.uniform(-6, 6), v + rng.uniform(-2, 2), 0.0])
    return av, hv, np.clip(v + a * t, 0.0, None)


def fresh(settings: StackelbergSettings | None = None) -> StackelbergController:
    return StackelbergController.from_human(HumanModel(), PHI, V_L, settings=settings)


def reset_plans(n_states: int, settings: StackelbergSettings) -> None:
    print(f"== 1. {n_states} random states, each from a reset controller (phi = pi/4, "
          f"cold_first_plan = {settings.cold_first_plan}, cold_kink_walks = "
          f"{settings.cold_kink_walks})")
    worst: list[str] = []
    ratios, times, plan_ms, plan_cpu, qps = [], [], [], [], []
    evaluated = improved = 0
    best_pert = 0.0
    for seed in range(n_states):
        rng = np.random.default_rng(1000 + seed)
        av, hv, pv = random_state(rng)
        ctrl = fresh(settings)
        plan = ctrl.plan(av, hv, pv)
        plan_ms.append(plan.solve_time_s * 1e3)
        plan_cpu.append(plan.cpu_time_s * 1e3)
        qps.append(plan.iterations)
        human = HumanPlanner(ctrl.human_params, ctrl.model)
        ours = exact_cost(ctrl, human, av, hv, pv, plan.u_av)
        t0 = time.perf_counter()
        polished = nested(ctrl, human, av, hv, pv, plan.u_av)
        times.append(time.perf_counter() - t0)
        rel = (ours - min(polished, ours)) / max(abs(ours), 1.0)
        ratios.append(rel)
        e, i, b = perturbation_check(ctrl, human, av, hv, pv, plan.u_av, ours, rng)
        evaluated, improved, best_pert = evaluated + e, improved + i, max(best_pert, b)
        if rel > 1e-4 or b > 1e-4:
            worst.append(f"seed {1000 + seed}: nested improves by {rel:.2e}, a perturbation "
                         f"by {b:.2e} ({plan.status}, {plan.fallback or 'no fallback'})")
    r = np.array(ratios)
    print(f"nested SLSQP from the plan improves it by: median {np.median(r):.2e}, max "
          f"{r.max():.2e} relative; > 1e-4 on {int((r > 1e-4).sum())} of {r.size} states "
          f"(SLSQP {np.median(times):.1f} s a state)")
    print(f"the reset plans: wall median {np.median(plan_ms):.2f} ms, max {max(plan_ms):.2f} ms; "
          f"CPU (thread) median {np.median(plan_cpu):.2f} ms, max {max(plan_cpu):.2f} ms; "
          f"piece QPs median {np.median(qps):.0f}, max {max(qps)}")
    print(f"small smooth feasible perturbations: {evaluated} evaluated, {improved} improving by "
          f"more than 1e-7, largest improvement {best_pert:.2e}")
    for line in worst:
        print(f"   {line}")


def warm_pairs(n_pairs: int) -> None:
    print(f"== 2. {n_pairs} pairs of unrelated states: the second from a controller warm from "
          f"the first, against a reset controller (relative cost, + = worse than reset)")
    never = StackelbergSettings(stale_gap_m=1e9, stale_speed_mps=1e9)
    rows: dict[str, list[float]] = {"with the jump check": [], "without it": []}
    for seed in range(n_pairs):
        rng = np.random.default_rng(2000 + seed)
        first, second = random_state(rng), random_state(rng)
        base = fresh().plan(*second).cost
        for name, settings in (("with the jump check", None), ("without it", never)):
            ctrl = fresh(settings)
            ctrl.plan(*first)
            rows[name].append((ctrl.plan(*second).cost - base) / max(abs(base), 1.0))
    for name, values in rows.items():
        v = np.array(values)
        print(f"{name:<20} differs from reset on {int((np.abs(v) > 1e-6).sum())} of {v.size}; "
              f"worse on {int((v > 1e-6).sum())} (max {v.max():+.2%}), better on "
              f"{int((v < -1e-6).sum())} (min {v.min():+.2%})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=50)
    ap.add_argument("--pairs", type=int, default=80)
    ap.add_argument("--cold-kink-walks", type=int, default=StackelbergSettings.cold_kink_walks,
                    help="section 1's budget of walks over switch times with cold_first_plan")
    args = ap.parse_args()
    with threadpool_limits(1):
        if args.pairs:
            warm_pairs(args.pairs)
        if args.states:
            reset_plans(args.states, StackelbergSettings(cold_first_plan=False))   # one start
            reset_plans(args.states, StackelbergSettings(cold_first_plan=True,  # the default
                                                         cold_kink_walks=args.cold_kink_walks))


if __name__ == "__main__":
    main()
