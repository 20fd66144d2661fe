"""The SUMO section of ``report``: a sweep of ``socialav sumo`` as one table per network, a row
per (AV share, controller, phi), each figure the mean over the row's seeds with its 95%
confidence interval.

The interval is Student's t over the seeds: mean +- t(0.975, n - 1) s / sqrt(n), s the seeds'
sample standard deviation; with one seed there is none ("n/a"). Collisions, teleports and
fallbacks are summed over the seeds (they are counts that must be zero, or said), the
insertion backlog (the merge's vehicles that could not enter) is the mean. ``sumo.csv`` holds
every figure's mean, interval half-width and n; ``report.md`` shows "mean +- half-width".

The figures (the runs' ``metrics``, ``pipeline.sumo``): ``throughput_veh_h`` (socialav's count;
the merge also has ``sumo_throughput_veh_h``, SUMO's induction loop), ``mean_speed_mps``,
``speed_std_mps`` (pooled over every vehicle and sample after the warm-up), ``min_ttc_s``
(socialav's), ``sumo_min_ttc_s`` (SUMO's SSM device), ``fuel_l_per_100km`` (socialav's
VT-Micro) and ``sumo_fuel_l_per_100km`` (SUMO's emission model).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, cast

import numpy as np
import pandas as pd
from scipy import stats

from .markdown import markdown_table
from .reads import ReportStore
from .section import ReportSection, image, no_data, section
from .time_space import TIME_SPACE_FIGURE, time_space_figure

SUMO = "SUMO: AV share, controllers and traffic"
SUMO_CSV = "sumo.csv"
# (metric, column label, digits) of the Markdown table, in its order.
FIGURES = (("throughput_veh_h", "throughput (veh/h)", 0),
           ("sumo_throughput_veh_h", "SUMO loop (veh/h)", 0),
           ("mean_speed_mps", "mean speed (m/s)", 2),
           ("speed_std_mps", "speed std (m/s)", 2),
           ("min_ttc_s", "min TTC (s)", 2),
           ("sumo_min_ttc_s", "SUMO min TTC (s)", 2),
           ("fuel_l_per_100km", "fuel (L/100 km)", 2),
           ("sumo_fuel_l_per_100km", "SUMO fuel (L/100 km)", 2))
COUNTS = ("collisions", "teleports")


def is_sumo(runs: pd.DataFrame) -> pd.Series:
    """Which of ``runs`` are SUMO runs (scenario ``sumo:...``)."""
    if runs.empty:
        return pd.Series([], dtype=bool)
    return runs["scenario"].astype(str).str.startswith("sumo:")


def interval(values: list[float]) -> tuple[float, float, int]:
    """(mean, 95% half-width, n) of the finite ``values`` (module docstring); NaN where none,
    a NaN half-width with one value."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return math.nan, math.nan, 0
    if x.size == 1:
        return float(x[0]), math.nan, 1
    half = float(stats.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return float(x.mean()), half, int(x.size)


def sumo_table(store: ReportStore, sweep_id: str) -> pd.DataFrame | None:
    """``sumo.csv``: one row per (network, share, controller, phi) of the sweep's SUMO runs
    (module docstring); None without any."""
    runs = store.sumo_runs(sweep_id)
    if runs.empty:
        return None
    configs = [json.loads(c) for c in runs["config"]]
    runs = runs.assign(network=[c.get("network", "ring") for c in configs], cfg=configs)
    rows: list[dict[str, Any]] = []
    keys = ["network", "av_share", "av_controller", "svo"]
    for key, group in runs.groupby(keys, sort=True):
        k = cast(tuple[Any, ...], key)
        network, share, controller, svo = str(k[0]), float(k[1]), str(k[2]), float(k[3])
        metrics = [c["metrics"] for c in group["cfg"]]
        solver = [c.get("solver", {}) for c in group["cfg"]]
        row: dict[str, Any] = {"network": network, "av_share": share,
                               "av_controller": controller, "svo": svo,
                               "seeds": len(group)}
        for name, _, _ in FIGURES:
            mean, half, n = interval([m.get(name) for m in metrics])
            row.update({name: mean, f"{name}_ci95": half, f"{name}_n": n})
        for name in COUNTS:
            row[name] = int(sum(int(m.get(name) or 0) for m in metrics))
        row["insertion_backlog"] = (float(np.mean([m["insertion_backlog"] for m in metrics]))
                                    if all("insertion_backlog" in m for m in metrics)
                                    else math.nan)
        decisions = sum(int(s.get("decisions") or 0) for s in solver)
        fallbacks = sum(int(s.get("fallbacks") or 0) for s in solver)
        row["fallback_pct"] = 100.0 * fallbacks / decisions if decisions else math.nan
        steps = [s.get("median_step_ms") for s in solver if s.get("median_step_ms")]
        row["median_step_ms"] = float(np.median(steps)) if steps else math.nan
        rows.append(row)
    return pd.DataFrame(rows)


def _cell(mean: float, half: float, digits: int) -> str:
    if not math.isfinite(mean):
        return "n/a"
    if not math.isfinite(half):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {half:.{digits}f}"


def sumo_markdown(table: pd.DataFrame) -> list[str]:
    """A Markdown table per network (module docstring)."""
    lines: list[str] = []
    for network, part in table.groupby("network", sort=True):
        shown = pd.DataFrame({
            "AV share": part["av_share"].map(lambda x: f"{x:.3f}"),
            "controller": part["av_controller"],
            "phi": [("-" if c != "stackelberg" else f"{s:.3f}")
                    for c, s in zip(part["av_controller"], part["svo"], strict=True)],
            "seeds": part["seeds"].astype(int),
            **{label: [_cell(m, h, d) for m, h in zip(part[name], part[f"{name}_ci95"],
                                                      strict=True)]
               for name, label, d in FIGURES if part[f"{name}_n"].sum() > 0},
            "collisions": part["collisions"], "teleports": part["teleports"],
            **({"waiting to enter": part["insertion_backlog"].map(lambda x: f"{x:.1f}")}
               if part["insertion_backlog"].notna().any() else {}),
            "fallback %": part["fallback_pct"].map(
                lambda x: "-" if not math.isfinite(x) else f"{x:.2f}"),
        })
        lines += [f"### sumo:{network}", "", markdown_table(shown), ""]
    lines += ["Each figure: the mean over the seeds ± the 95% confidence interval's half-width "
              "(Student's t over the seeds; one seed: no interval). Throughput: socialav's "
              "count of the vehicles past the counting point per hour after the warm-up; SUMO "
              "loop: the merge's induction loop. Min TTC and fuel: socialav's (TTC of every "
              "vehicle, VT-Micro fuel) and SUMO's (SSM device, emission model). Collisions and "
              "teleports: summed over the seeds. Waiting to enter: the merge's vehicles that "
              "SUMO could not insert by the end (mean). Fallback %: the AVs' decisions that "
              "came from the fallback ladder.", ""]
    return lines


def sumo_section(store: ReportStore, sweep_id: str | None, out: Path
                 ) -> ReportSection | None:
    """The SUMO section of a sweep with SUMO runs, with its time-space diagram; None for a
    sweep without any."""
    if sweep_id is None:
        return None
    table = sumo_table(store, sweep_id)
    if table is None:
        return None
    figure, why = time_space_figure(store, sweep_id, out)
    lines = sumo_markdown(table)
    if figure is not None:
        lines += ["Time-space diagram (position along the road x time, speed as colour), "
                  "the first seed of each row:", "", image(figure, "time-space"), ""]
    else:
        lines += [f"No time-space diagram: {why}.", ""]
    built = section(SUMO, out, csvs={SUMO_CSV: table}, lines=lines,
                    figures=[] if figure is None else [figure])
    return built if figure is not None else ReportSection(
        built.title, built.lines, built.files, (f"SUMO time-space diagram: {why}",))


__all__ = ["SUMO", "SUMO_CSV", "TIME_SPACE_FIGURE", "is_sumo", "no_data", "sumo_section",
           "sumo_table"]
