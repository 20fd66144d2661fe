"""Generate the bundled datasets (``python -m socialav.pipeline.make_datasets [--out datasets]``).

1. ``ngsim_synthetic_raw.txt.gz``: an NGSIM-format raw file (18 whitespace columns, feet) of
   simulated platoons of IDM vehicles with varied parameters behind a varied leader speed
   profile, in several lanes, recorded only while inside a 1,650 ft study section (as the
   I-80 cameras), with Gaussian noise on the recorded positions; v_Vel and v_Acc are finite
   differences of the noisy positions, as in NGSIM. ``ngsim_synthetic_truth.json`` holds the
   car-following events computed from the noise-free simulation with the ingest's rules.
2. ``sim_demos.csv``: simulator demonstrations (``sim-demos`` format) of several drivers
   modelled by ``controllers.human.HumanPlanner`` (eq. 19) with per-driver weights, each run
   behind its own leader speed profile, with Gaussian noise on the applied input.

Everything is seeded; running the command again reproduces the files byte for byte.
"""

from __future__ import annotations

import argparse
import gzip
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from socialav.controllers.human import HumanPlanner
from socialav.controllers.model import LongitudinalModel
from socialav.controllers.params import DT_S, HumanParams, HumanWeights

from .adapters.base import FEET_TO_M

SEED = 20240413
SECTION_FT = 1650.0
POSITION_NOISE_M = 0.15
MIN_EVENT_S = 30.0


@dataclass(frozen=True)
class Platoon:
    """A simulated raw data set: NGSIM rows (feet) and the noise-free ground truth."""

    rows: pd.DataFrame
    truth: dict[str, Any]


def leader_profile(rng: np.random.Generator, n_steps: int, mean_mps: float) -> np.ndarray:
    """A varied congested-traffic speed profile: two random sinusoids and one slowdown."""
    t = np.arange(n_steps) * DT_S
    v = np.full(n_steps, mean_mps)
    for _ in range(2):
        v += rng.uniform(1.0, 3.0) * np.sin(2 * np.pi * t / rng.uniform(25, 70) + rng.uniform(0, 6))
    centre, width, depth = rng.uniform(0.3, 0.7) * t[-1], rng.uniform(8, 20), rng.uniform(2, 5)
    v -= depth * np.exp(-0.5 * ((t - centre) / width) ** 2)
    return np.maximum(v, 0.5)


def _idm(gap: np.ndarray, v: np.ndarray, v_lead: np.ndarray, p: dict[str, np.ndarray]
         ) -> np.ndarray:
    """IDM acceleration (eq. 21) with per-vehicle parameter arrays."""
    brake = v * (v - v_lead) / (2 * np.sqrt(p["a"] * p["b"]))
    s_star = p["s0"] + np.maximum(0.0, v * p["T"] + brake)
    return p["a"] * (1 - (v / p["v0"]) ** 4 - (s_star / np.maximum(gap, 0.1)) ** 2)


def simulate_platoons(
    rng: np.random.Generator, *, n_lanes: int = 4, vehicles_per_lane: int = 9,
    duration_s: float = 240.0, mean_speed_mps: float = 9.0,
) -> Platoon:
    """Platoons in ``n_lanes`` lanes, vehicle 0 of each lane on ``leader_profile``."""
    n_steps = int(round(duration_s / DT_S)) + 1
    # Lane speeds from congested to free-flowing: in the fastest lane a vehicle crosses the
    # section in under 30 s, so its car-following runs are too short to be events.
    factors = np.linspace(0.75, 2.0, n_lanes) * rng.uniform(0.95, 1.05, n_lanes)
    lv = np.stack([leader_profile(rng, n_steps, mean_speed_mps * f) for f in factors])
    shape = (n_lanes, vehicles_per_lane)
    vclass = np.full(shape, 2)
    trucks = rng.random(shape) < 0.12
    trucks[:, 0] = False
    vclass[trucks] = 3
    length_m = np.where(trucks, rng.uniform(10.5, 13.5, shape), rng.uniform(4.2, 5.2, shape))
    p = {
        "a": rng.uniform(0.8, 1.8, shape), "b": rng.uniform(1.5, 2.5, shape),
        "s0": rng.uniform(1.5, 3.0, shape), "T": rng.uniform(0.9, 1.8, shape),
        "v0": np.full(shape, 1.3 * lv.max()),
    }
    x = np.zeros((n_steps, *shape))
    v = np.zeros((n_steps, *shape))
    v[0] = lv[:, :1]
    # Start upstream of the section at roughly equilibrium spacing, entering at varied times.
    spacing = p["s0"] + v[0] * p["T"] + length_m + rng.uniform(0, 8, shape)
    x[0, :, 0] = -rng.uniform(0, 60, n_lanes)
    for j in range(1, vehicles_per_lane):
        x[0, :, j] = x[0, :, j - 1] - spacing[:, j - 1] - rng.uniform(0, 4, n_lanes)
    for k in range(n_steps - 1):
        gap = x[k, :, :-1] - length_m[:, :-1] - x[k, :, 1:]
        acc = np.zeros(shape)
        acc[:, 1:] = _idm(gap, v[k, :, 1:], v[k, :, :-1], {n: a[:, 1:] for n, a in p.items()})
        acc[:, 0] = (lv[:, k + 1] - lv[:, k]) / DT_S
        v_new = np.maximum(v[k] + acc * DT_S, 0.0)
        x[k + 1] = x[k] + 0.5 * (v[k] + v_new) * DT_S
        v[k + 1] = v_new
    section_m = SECTION_FT * FEET_TO_M
    recorded = (x >= 0) & (x <= section_m)
    noisy = x + rng.normal(0.0, POSITION_NOISE_M, x.shape)

    ids = 1 + np.arange(n_lanes * vehicles_per_lane).reshape(shape)
    rows: list[pd.DataFrame] = []
    events: list[dict[str, Any]] = []
    frame0 = 10
    for lane in range(n_lanes):
        for j in range(vehicles_per_lane):
            mask = recorded[:, lane, j]
            if not mask.any():
                continue
            ks = np.flatnonzero(mask)
            pos_ft = noisy[ks, lane, j] / FEET_TO_M
            vel_ft = np.gradient(pos_ft, DT_S)
            acc_ft = np.gradient(vel_ft, DT_S)
            lead_rec = recorded[ks, lane, j - 1] if j > 0 else np.zeros(len(ks), dtype=bool)
            prec = np.where(lead_rec, ids[lane, j - 1] if j > 0 else 0, 0)
            spacing_ft = np.where(
                lead_rec, (x[ks, lane, max(j - 1, 0)] - x[ks, lane, j]) / FEET_TO_M, 0.0
            )
            speed = np.maximum(v[ks, lane, j], 1e-3)
            rows.append(pd.DataFrame({
                "Vehicle_ID": ids[lane, j], "Frame_ID": frame0 + ks, "Total_Frames": len(ks),
                "Global_Time": 1113433200000 + (frame0 + ks) * 100,
                "Local_X": 6.0 + 12.0 * lane + rng.normal(0, 0.5, len(ks)),
                "Local_Y": pos_ft, "Global_X": 6042000.0 + pos_ft * 0.1,
                "Global_Y": 2133000.0 + pos_ft, "v_Length": length_m[lane, j] / FEET_TO_M,
                "v_Width": 6.0, "v_Class": vclass[lane, j], "v_Vel": vel_ft, "v_Acc": acc_ft,
                "Lane_ID": lane + 1, "Preceding": prec, "Following": 0,
                "Space_Headway": spacing_ft,
                "Time_Headway": np.where(lead_rec, spacing_ft * FEET_TO_M / speed, 9999.99),
            }))
            if j == 0 or vclass[lane, j] != 2:
                continue
            both = mask & recorded[:, lane, j - 1]
            starts = np.flatnonzero(np.diff(np.r_[0, both.astype(int)]) == 1)
            ends = np.flatnonzero(np.diff(np.r_[both.astype(int), 0]) == -1)
            for s, e in zip(starts, ends, strict=True):
                if (e - s) * DT_S < MIN_EVENT_S - 1e-9:
                    continue
                gap = x[s:e + 1, lane, j - 1] - length_m[lane, j - 1] - x[s:e + 1, lane, j]
                events.append({
                    "follower_id": int(ids[lane, j]), "leader_id": int(ids[lane, j - 1]),
                    "lane": lane + 1, "t_start_s": round((frame0 + s) * DT_S, 6),
                    "duration_s": round((e - s) * DT_S, 6), "n_samples": int(e - s + 1),
                    "mean_gap_m": float(gap.mean()),
                    "mean_speed_mps": float(v[s:e + 1, lane, j].mean()),
                })
    frame = pd.concat(rows, ignore_index=True)
    # NGSIM files list rows by vehicle then frame; Following is the vehicle whose leader we are.
    follow = frame.loc[frame["Preceding"] > 0, ["Preceding", "Frame_ID", "Vehicle_ID"]]
    follow = follow.rename(columns={"Preceding": "Vehicle_ID", "Vehicle_ID": "Following"})
    frame = frame.drop(columns="Following").merge(follow, on=["Vehicle_ID", "Frame_ID"],
                                                  how="left")
    frame["Following"] = frame["Following"].fillna(0).astype(np.int64)
    frame = frame[list(_COLUMNS)]
    truth = {
        "generator": "socialav.pipeline.make_datasets.simulate_platoons",
        "min_event_s": MIN_EVENT_S, "position_noise_m": POSITION_NOISE_M,
        "n_rows": len(frame), "n_events": len(events), "events": events,
    }
    return Platoon(rows=frame, truth=truth)


_COLUMNS = (
    "Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y", "Global_X",
    "Global_Y", "v_Length", "v_Width", "v_Class", "v_Vel", "v_Acc", "Lane_ID", "Preceding",
    "Following", "Space_Headway", "Time_Headway",
)


def raw_text(frame: pd.DataFrame) -> bytes:
    """The 18-column whitespace layout of the original NGSIM ``.txt`` files."""
    text = frame.to_csv(sep=" ", header=False, index=False, float_format="%.3f")
    return text.replace(" ", "   ").encode()


def write_gzip(path: Path, data: bytes) -> None:
    with open(path, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as handle:
        handle.write(data)


# Simulated drivers for the demonstrations: (weights, tau_h_s), documented in datasets/README.
DRIVERS: dict[str, tuple[HumanWeights, float]] = {
    "D1": (HumanWeights(acceleration=1.0, desired_speed=0.05, relative_speed=0.5,
                        relative_distance=0.3), 1.0),
    "D2": (HumanWeights(acceleration=2.0, desired_speed=0.02, relative_speed=0.3,
                        relative_distance=0.2), 1.4),
    "D3": (HumanWeights(acceleration=0.6, desired_speed=0.10, relative_speed=0.8,
                        relative_distance=0.5), 0.8),
    "D4": (HumanWeights(acceleration=1.5, desired_speed=0.05, relative_speed=0.2,
                        relative_distance=0.6), 1.2),
}
INPUT_NOISE_MPS2 = 0.15
RUNS_PER_DRIVER = 3
RUN_DURATION_S = 90.0


def simulate_demos(rng: np.random.Generator) -> pd.DataFrame:
    """HumanPlanner drivers behind varied leaders; the human predicts the leader holds its
    current speed over the horizon and applies its first planned input plus noise."""
    model = LongitudinalModel()
    n = model.horizon
    n_steps = int(round(RUN_DURATION_S / DT_S))
    parts: list[pd.DataFrame] = []
    for driver, (weights, tau_h) in DRIVERS.items():
        for run in range(1, RUNS_PER_DRIVER + 1):
            lead = leader_profile(rng, n_steps + 1, rng.uniform(12.0, 22.0))
            limit = float(lead.max())
            planner = HumanPlanner(HumanParams(weights=weights, tau_h_s=tau_h,
                                               speed_limit_mps=limit))
            x = np.array([5.0 + tau_h * lead[0] + rng.uniform(0, 5), lead[0], 0.0])
            rec = np.zeros((n_steps, 3))
            for k in range(n_steps):
                rec[k] = x
                plan = planner.plan(x, np.full(n + 1, lead[k]))
                u = float(plan.u[0]) if plan.status == "solved" else -3.0
                u += rng.normal(0.0, INPUT_NOISE_MPS2)
                x = model.step(x, float(np.clip(u, -4.0, 4.0)), float(lead[k]))
                x[1] = max(x[1], 0.0)
            parts.append(pd.DataFrame({
                "driver_id": driver, "run_id": f"r{run}",
                "t_s": np.round(np.arange(n_steps) * DT_S, 6), "gap_m": rec[:, 0],
                "speed_mps": rec[:, 1], "accel_mps2": rec[:, 2],
                "lead_speed_mps": lead[:n_steps], "speed_limit_mps": limit,
            }))
    return pd.concat(parts, ignore_index=True)


def make_all(out: Path, seed: int = SEED) -> dict[str, Path]:
    """Write every bundled dataset into ``out``; returns the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    platoon = simulate_platoons(rng)
    raw = out / "ngsim_synthetic_raw.txt.gz"
    write_gzip(raw, raw_text(platoon.rows))
    truth = out / "ngsim_synthetic_truth.json"
    truth.write_text(json.dumps(platoon.truth, indent=1) + "\n")
    demos = out / "sim_demos.csv"
    simulate_demos(rng).to_csv(demos, index=False, float_format="%.6f")
    return {"raw": raw, "truth": truth, "demos": demos}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--out", type=Path, default=Path("datasets"))
    parser.add_argument("--seed", type=int, default=SEED)
    args = parser.parse_args(argv)
    make_all(args.out, args.seed)


if __name__ == "__main__":
    main()
