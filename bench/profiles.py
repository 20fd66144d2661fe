"""Bench (issue 25): the Stackelberg controller's step time on a profile set that is not only
the commute it was tuned on. Measurement only.

Run: ``.venv/bin/python bench/profiles.py [--quick] [--ngsim DIR] [--seed S]``.

Setup of every run: ``StackelbergController.from_human(HumanModel(), svo=pi/4,
speed_limit=max(PV))`` (the default human, the solver's default backend), HV0 the AV's own
human model (a ``HumanPlanner`` on the controller's human parameters, as
``tests/controllers/test_fingerprint.py``'s ``run_case``), HV1-HV3 IDMs with v_s = max(PV),
one BLAS thread (threadpoolctl), a single run per profile, warm-started from step to step.

The profiles (PV speed at 0.1 s):

- ``commute``: ``pipeline.scenarios.commute_profile()``;
- ``osc-stop-go``: issue 25's oscillating stop-and-go, v(t) = 7.5 (1 - cos(2 pi t / 30)) g(sin(2
  pi t / 60) + 0.5) m/s, g the C1 ramp 3 s^2 - 2 s^3 with s = (x + 0.25) / 0.5 clipped to [0,
  1] (0 below -0.25, 1 above +0.25), over 600 s;
- ``i80:f<follower>-l<leader>``: the leader's speed of the 20 pairs of the ``test/`` split
  of the shared I-80 pairs, in the manifest's order (``pipeline.adapters.ngsim_pairs``: feet
  to SI; the pairs are at 0.1 s already), skipped with a message where the folder is absent;
- ``random:<seed>``: 20 seeded random profiles of ``random_profile`` (200 s each).

Printed, one row per profile: steps; the AV's step time (wall and the plan's thread CPU
time, ms: median, p99, max); piece QPs per step (median, p99); whether it meets issue 25's
target (median <= 1 ms and p99 <= 5 ms, wall); fallbacks (by kind); then, for the wall and
the CPU time each, the worst median, the worst p99 and how many profiles meet the target.
``--quick``: shorter and fewer profiles (a smoke run).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from socialav.controllers import HumanModel, HumanPlanner, IDMParams, StackelbergController
from socialav.controllers.loop import FALLBACK_CODES, simulate
from socialav.pipeline.adapters import ngsim_pairs
from socialav.pipeline.scenarios import commute_profile
from threadpoolctl import threadpool_limits

PHI = np.pi / 4
DT_S = 0.1
ROOT = Path(__file__).resolve().parents[1]
NGSIM = ROOT.parent / "shared" / "data" / "ngsim" / "i80-pairs"
TARGET_MEDIAN_MS, TARGET_P99_MS = 1.0, 5.0


def smooth_gate(x: np.ndarray) -> np.ndarray:
    """The C1 ramp g: 0 for x <= -0.25, 1 for x >= 0.25, 3 s^2 - 2 s^3 between."""
    s = np.clip((np.asarray(x, dtype=float) + 0.25) / 0.5, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def oscillating_stop_go(seconds: float) -> np.ndarray:
    """Issue 25's stop-and-go leader: 7.5 (1 - cos(2 pi t / 30)) g(sin(2 pi t / 60) + 0.5)."""
    t = np.arange(int(round(seconds / DT_S)) + 1) * DT_S
    return (7.5 * (1.0 - np.cos(2.0 * np.pi * t / 30.0))
            * smooth_gate(np.sin(2.0 * np.pi * t / 60.0) + 0.5))


def _ramp(v0: float, v1: float, seconds: float) -> np.ndarray:
    """v0 -> v1 as a raised cosine over ``seconds`` (the samples after t = 0)."""
    n = max(1, int(round(seconds / DT_S)))
    tau = np.arange(1, n + 1) / n
    return v0 + (v1 - v0) * 0.5 * (1.0 - np.cos(np.pi * tau))


def random_profile(rng: np.random.Generator, seconds: float, *, max_speed_mps: float = 25.0,
                   max_accel_mps2: float = 3.0) -> np.ndarray:
    """A random, smooth PV speed profile with standstills: speed changes are raised cosines
    (a continuous acceleration that starts and ends at 0) with a peak |a| drawn in [0.4,
    max_accel_mps2] and at least 2 s long; between them the PV holds its speed, either flat or
    with whole periods of a raised-cosine ripple (amplitude up to 1.5 m/s, period 6-30 s);
    about a quarter of the targets (and one of the first three, always) are standstills of
    2-20 s. Speeds stay in [0, max_speed_mps].
    """
    n_total = int(round(seconds / DT_S)) + 1
    v = float(rng.uniform(0.0, max_speed_mps))
    parts: list[np.ndarray] = [np.array([v])]
    n = 1
    forced_stop = int(rng.integers(0, 3))      # every profile stands still at least once
    segment = 0
    while n < n_total:
        stop = segment == forced_stop or rng.random() < 0.25
        segment += 1
        target = 0.0 if stop else float(rng.uniform(2.0, max_speed_mps))
        peak = float(rng.uniform(0.4, max_accel_mps2))
        duration = max(2.0, np.pi * abs(target - v) / (2.0 * peak))
        parts.append(_ramp(v, target, duration))
        v = target
        if stop:
            hold = np.zeros(int(round(rng.uniform(2.0, 20.0) / DT_S)))
        else:
            amp = float(rng.uniform(0.0, min(1.5, max_speed_mps - v)))
            period = float(rng.uniform(6.0, 30.0))
            reps = int(rng.integers(1, 4)) if rng.random() < 0.5 else 0
            flat = np.full(int(round(rng.uniform(2.0, 25.0) / DT_S)), v)
            tt = np.arange(1, int(round(reps * period / DT_S)) + 1) * DT_S
            ripple = v + amp * 0.5 * (1.0 - np.cos(2.0 * np.pi * tt / period))
            hold = np.concatenate([flat, ripple])
        parts.append(hold)
        n += parts[-2].size + hold.size
    profile = np.concatenate(parts)[:n_total]
    accel = np.abs(np.diff(profile)) / DT_S
    if profile.min() < 0.0 or profile.max() > max_speed_mps + 1e-9 or accel.max() > (
            max_accel_mps2 + 1e-9):
        raise ValueError("random_profile broke its own bounds (a bug in the generator)")
    return profile


def i80_leaders(folder: Path, limit: int, split: str = "test") -> list[tuple[str, np.ndarray]]:
    """The leader speeds (m/s at 0.1 s) of the first ``limit`` pairs of ``split`` in the
    manifest's order, named ``i80:f<follower>-l<leader>``."""
    out = ngsim_pairs.load(folder)
    test = out.events[out.events["split"] == split].head(limit)
    leaders = []
    for event, follower, leader in test[["event", "follower_id", "leader_id"]].itertuples(
            index=False):
        rows = out.samples[out.samples["event"] == event].sort_values("k")
        leaders.append((f"i80:f{follower}-l{leader}",
                        rows["lead_speed_mps"].to_numpy(dtype=float)))
    return leaders


@dataclass(frozen=True)
class Row:
    """One profile's figures."""

    name: str
    steps: int
    wall_ms: tuple[float, float, float]    # median, p99, max
    cpu_ms: tuple[float, float, float]
    qps: tuple[float, float]               # piece QPs per step: median, p99
    fallbacks: dict[str, int]
    run_s: float

    @property
    def meets(self) -> bool:
        """Issue 25's target on the wall time."""
        return self.wall_ms[0] <= TARGET_MEDIAN_MS and self.wall_ms[1] <= TARGET_P99_MS

    @property
    def meets_cpu(self) -> bool:
        """The same target on the plan's thread CPU time (without the waits for a CPU)."""
        return self.cpu_ms[0] <= TARGET_MEDIAN_MS and self.cpu_ms[1] <= TARGET_P99_MS


def _stats(values: np.ndarray) -> tuple[float, float, float]:
    ok = values[np.isfinite(values)]
    if not ok.size:
        return (float("nan"),) * 3
    return float(np.median(ok)), float(np.percentile(ok, 99)), float(ok.max())


def run_profile(name: str, pv: np.ndarray) -> Row:
    """One closed loop behind ``pv`` (the module docstring's setup)."""
    vmax = float(pv.max())
    ctrl = StackelbergController.from_human(HumanModel(), svo=PHI, speed_limit=vmax)
    human = HumanPlanner(ctrl.human_params, ctrl.model)
    start = time.perf_counter()
    with threadpool_limits(1):
        tr = simulate(pv, ctrl, human, IDMParams(desired_speed_mps=vmax))
    run_s = time.perf_counter() - start
    counts = np.bincount(tr.fallback, minlength=len(FALLBACK_CODES))
    its = tr.iterations.astype(float)
    return Row(name=name, steps=tr.n_steps, wall_ms=_stats(tr.av_step_s * 1e3),
               cpu_ms=_stats(tr.av_step_cpu_s * 1e3),
               qps=(float(np.median(its)), float(np.percentile(its, 99))),
               fallbacks={FALLBACK_CODES[i]: int(c) for i, c in enumerate(counts) if i and c},
               run_s=run_s)


def _row_text(r: Row) -> str:
    fb = ", ".join(f"{k} {n}" for k, n in r.fallbacks.items()) or "0"
    w, c = r.wall_ms, r.cpu_ms
    return (f"{r.name:22s} {r.steps:6d}  {w[0]:6.2f} {w[1]:6.2f} {w[2]:7.1f}   "
            f"{c[0]:6.2f} {c[1]:6.2f} {c[2]:7.1f}   {r.qps[0]:4.0f} {r.qps[1]:5.0f}   "
            f"{'yes' if r.meets else 'no ':3s}  {fb}")


def profiles(quick: bool, ngsim: Path, seed: int) -> list[tuple[str, np.ndarray]]:
    """The profile set (``--quick``: the first 600 steps of the commute and the stop-and-go,
    3 I-80 leaders cut to 300 steps, 3 random profiles of 60 s)."""
    commute = commute_profile()
    out: list[tuple[str, np.ndarray]] = [
        ("commute", commute[:601] if quick else commute),
        ("osc-stop-go", oscillating_stop_go(60.0 if quick else 600.0)),
    ]
    if ngsim.is_dir():
        leaders = i80_leaders(ngsim, 3 if quick else 20)
        out += [(n, v[:301] if quick else v) for n, v in leaders]
    else:
        print(f"I-80 leaders skipped: no folder {ngsim}", file=sys.stderr)
    for k in range(3 if quick else 20):
        s = seed + k
        out.append((f"random:{s}", random_profile(np.random.default_rng(s),
                                                  60.0 if quick else 200.0)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer and shorter profiles")
    ap.add_argument("--ngsim", type=Path, default=NGSIM, help="the I-80 pairs folder")
    ap.add_argument("--seed", type=int, default=2025, help="first seed of the random profiles")
    args = ap.parse_args(argv)
    todo = profiles(args.quick, args.ngsim, args.seed)
    print(f"phi = pi/4, default human (HumanModel()), HV0 = the AV's model, one BLAS thread, "
          f"{len(todo)} profiles, one run each")
    print(f"{'profile':22s} {'steps':>6s}  {'wall ms: med':>12s} {'p99':>6s} {'max':>7s}   "
          f"{'CPU: med':>6s} {'p99':>6s} {'max':>7s}   {'QPs: med':>4s} {'p99':>5s}   "
          f"meets  fallbacks")
    rows = []
    for name, pv in todo:
        accel = np.abs(np.diff(pv)).max() / DT_S
        row = run_profile(name, pv)
        rows.append(row)
        print(_row_text(row) + f"   (|a_PV| <= {accel:.2f}, run {row.run_s:.0f} s)", flush=True)
    n_fb = sum(sum(r.fallbacks.values()) for r in rows)
    for label, pick in (("wall", lambda r: r.wall_ms), ("CPU", lambda r: r.cpu_ms)):
        worst_med = max(rows, key=lambda r: pick(r)[0])
        worst_p99 = max(rows, key=lambda r: pick(r)[1])
        meets = sum(r.meets if label == "wall" else r.meets_cpu for r in rows)
        print(f"{label:4s}: worst median {pick(worst_med)[0]:.2f} ms ({worst_med.name}); worst "
              f"p99 {pick(worst_p99)[1]:.2f} ms ({worst_p99.name}); {meets} of {len(rows)} "
              f"profiles meet median <= {TARGET_MEDIAN_MS:g} ms and p99 <= {TARGET_P99_MS:g} ms")
    print(f"fallbacks {n_fb} of {sum(r.steps for r in rows)} steps")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
