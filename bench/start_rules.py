"""Bench (issue 25): the Stackelberg controller's start rules and walk settings, judged on the
same states. Measurement only.

Run: ``.venv/bin/python bench/start_rules.py [--set tune|check] [--steps K]
[--variants NAME,...]``.

The default controller (``StackelbergSettings()``, phi = pi/4, the default human, as
``bench/profiles.py``) drives each profile's closed loop once; its states (the AV's, HV0's,
the PV preview) are recorded. Every variant, the default included, then replays those very
states from a fresh controller (its warm starts its own plans), so each step's plans are
comparable: the per-step cost against the default's on the same state (relative to 1 +
|cost|), and the plan's thread CPU time and piece QPs.

Sets (tune on one, check on the other): ``tune`` is the commute, the oscillating stop-and-go,
the first 6 I-80 test-split leaders and random profiles seeds 0-5; ``check`` is 6 I-80
train-split leaders and random seeds 100-105 (``--steps`` caps each profile, default 1500).

Printed per variant: CPU ms per step (median over all steps, the worst profile's median and
p99), piece QPs per step (mean), and the cost against the default: share of steps worse by
more than 1e-4 and by more than 1e-3 relative, the mean relative difference, the worst, the
share better by more than 1e-4; and the median over the profiles of the profile's p99 over
the default's (``p99/def``; timings are of one run each, so only large ratios are firm); the
p99 and p99.9 of the piece QPs a step over all steps (deterministic, what the slow steps'
time follows).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from socialav.controllers import HumanModel, HumanPlanner, IDMParams, StackelbergController
from socialav.controllers.bilevel import StackelbergSettings
from socialav.controllers.loop import preview, simulate
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parent))
from profiles import NGSIM, PHI, i80_leaders, oscillating_stop_go, random_profile  # noqa: E402
from socialav.pipeline.scenarios import commute_profile  # noqa: E402

BASE = StackelbergSettings()
VARIANTS: dict[str, StackelbergSettings] = {
    "default": BASE,
    "alt2": replace(BASE, alt_max_qps=2),
    "alt1": replace(BASE, alt_max_qps=1),
    "probe16": replace(BASE, probe_steps=16),
    "screen8": replace(BASE, screen_steps=8),
    "alt2-probe16-screen8": replace(BASE, alt_max_qps=2, probe_steps=16, screen_steps=8),
}


def leaders(split: str, limit: int) -> list[tuple[str, np.ndarray]]:
    if not NGSIM.is_dir():
        print(f"I-80 leaders skipped: no folder {NGSIM}", file=sys.stderr)
        return []
    return i80_leaders(NGSIM, limit, split)


def profile_set(name: str, steps: int) -> list[tuple[str, np.ndarray]]:
    if name == "tune":
        out = [("commute", commute_profile()), ("osc-stop-go", oscillating_stop_go(600.0))]
        out += leaders("test", 6)
        seeds = range(0, 6)
    else:
        out = leaders("train", 6)
        seeds = range(100, 106)
    out += [(f"random:{s}", random_profile(np.random.default_rng(s), 200.0)) for s in seeds]
    return [(n, v[:steps + 1]) for n, v in out]


@dataclass(frozen=True)
class Replay:
    cost: np.ndarray
    cpu_ms: np.ndarray
    qps: np.ndarray


def record(pv: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The default controller's closed loop behind ``pv``: per step (AV state, HV0 state,
    the PV preview)."""
    vmax = float(pv.max())
    ctrl = StackelbergController.from_human(HumanModel(), svo=PHI, speed_limit=vmax)
    human = HumanPlanner(ctrl.human_params, ctrl.model)
    with threadpool_limits(1):
        tr = simulate(pv, ctrl, human, IDMParams(desired_speed_mps=vmax))
    n = ctrl.model.horizon
    x = np.stack([tr.gap_m, tr.speed_mps, tr.accel_mps2], axis=-1)
    return [(x[k, 0], x[k, 1], preview(pv, k, n + 1)[:n]) for k in range(tr.n_steps)]


def replay(states: list[tuple[np.ndarray, np.ndarray, np.ndarray]], vmax: float,
           settings: StackelbergSettings) -> Replay:
    ctrl = StackelbergController.from_human(HumanModel(), svo=PHI, speed_limit=vmax,
                                            settings=settings)
    cost, cpu, qps = (np.zeros(len(states)) for _ in range(3))
    with threadpool_limits(1):
        for k, (av, h, pv) in enumerate(states):
            plan = ctrl.plan(av, h, pv)
            cost[k], cpu[k], qps[k] = plan.cost, plan.cpu_time_s * 1e3, plan.iterations
    return Replay(cost, cpu, qps)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", choices=("tune", "check"), default="tune")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    args = ap.parse_args()
    names = args.variants.split(",")
    runs: dict[str, list[tuple[str, Replay]]] = {v: [] for v in names}
    for pname, pv in profile_set(args.set, args.steps):
        states = record(pv)
        for v in names:
            runs[v].append((pname, replay(states, float(pv.max()), VARIANTS[v])))
        print(f"  {pname}: {len(states)} steps", file=sys.stderr, flush=True)
    base = runs["default"]
    print(f"set {args.set}, {len(base)} profiles, {sum(r.cost.size for _, r in base)} steps, "
          f"phi = pi/4, one BLAS thread; cost difference relative to 1 + |default's cost|")
    print(f"{'variant':24s} {'cpu med':>7s} {'worst med':>9s} {'worst p99':>9s} "
          f"{'QPs':>5s}  {'>1e-4':>6s} {'>1e-3':>6s} {'mean rel':>9s} {'worst':>8s} "
          f"{'better>1e-4':>11s} {'p99/def':>7s} {'QP p99':>6s} {'QP p99.9':>8s}")
    for v in names:
        cpu = np.concatenate([r.cpu_ms for _, r in runs[v]])
        meds = [np.median(r.cpu_ms) for _, r in runs[v]]
        p99s = [np.percentile(r.cpu_ms, 99) for _, r in runs[v]]
        rel = np.concatenate([(r.cost - b.cost) / (1.0 + np.abs(b.cost))
                              for (_, r), (_, b) in zip(runs[v], base, strict=True)])
        qps = np.concatenate([r.qps for _, r in runs[v]])
        p99_ratio = np.median([p / np.percentile(b.cpu_ms, 99)
                               for p, (_, b) in zip(p99s, base, strict=True)])
        print(f"{v:24s} {np.median(cpu):7.2f} {max(meds):9.2f} {max(p99s):9.2f} "
              f"{qps.mean():5.2f}  {np.mean(rel > 1e-4):6.1%} {np.mean(rel > 1e-3):6.1%} "
              f"{rel.mean():9.1e} {rel.max():8.1e} {np.mean(rel < -1e-4):11.1%} {p99_ratio:7.2f} "
              f"{np.percentile(qps, 99):6.1f} {np.percentile(qps, 99.9):8.1f}", flush=True)


if __name__ == "__main__":
    main()
