"""``fig_sumo_time_space.png``: the time-space diagram of a SUMO sweep, one panel per (network, AV
share, controller, phi) of the SUMO table, each the row's first seed: every vehicle's position
along the road (metres; the ring's from the start of its first edge, wrapping at its length; the
merge's along the main line, the ramp's vehicles below zero until they merge) against time,
coloured by speed on one shared scale; the AVs' samples with a black halo (their speed colour
kept, so a sweep of only AVs still shows its waves). Dots, once a second (the stored
``run_steps``), so a wave shows as a band of low speed moving against the traffic.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd

from .controllers import phi_text
from .reads import ReportStore

TIME_SPACE_FIGURE = "fig_sumo_time_space.png"
MAX_PANELS = 12


def _first_seeds(store: ReportStore, sweep_id: str) -> pd.DataFrame:
    runs = store.sumo_runs(sweep_id)
    if runs.empty:
        return runs
    runs = runs.assign(network=[json.loads(c).get("network", "ring") for c in runs["config"]])
    runs = runs.sort_values(["network", "av_share", "av_controller", "svo", "seed"])
    return runs.groupby(["network", "av_share", "av_controller", "svo"], sort=False).head(1)


def time_space_figure(store: ReportStore, sweep_id: str, out_dir: Path
                      ) -> tuple[Path | None, str]:
    """Draw ``TIME_SPACE_FIGURE`` into ``out_dir`` (module docstring); (None, why) when no
    run of the sweep stored a trajectory."""
    runs = _first_seeds(store, sweep_id)
    panels = []
    for _, r in runs.iterrows():
        steps = store.sumo_trajectory(str(r["run_id"]))
        if len(steps):
            panels.append((r, steps))
    if not panels:
        return None, "no run of this sweep stored a trajectory (runs stored before schema 4)"
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = panels[:MAX_PANELS]
    n = len(shown)
    ncols = 1 if n == 1 else 2 if n <= 4 else 3
    nrows = math.ceil(n / ncols)
    v_max = max(float(s["speed_mps"].max()) for _, s in shown)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.4 * ncols + 1.0, 3.2 * nrows + 0.8),
                             squeeze=False, sharex=True, layout="constrained")
    points = None
    for ax, (r, steps) in zip(axes.flat, shown, strict=False):
        avs = steps[steps["vehicle"].astype(str).str.startswith("av")]
        if len(avs):       # a black halo under each AV sample, its speed colour kept on top
            ax.scatter(avs["t_s"], avs["position_m"], color="black", s=6.0, linewidths=0,
                       rasterized=True, label="AV")
        points = ax.scatter(steps["t_s"], steps["position_m"], c=steps["speed_mps"], s=1.5,
                            cmap="viridis", vmin=0.0, vmax=max(v_max, 1.0), linewidths=0,
                            rasterized=True)
        controller = str(r["av_controller"])
        phi = phi_text(controller, float(r["svo"]))
        ax.set_title(f"sumo:{r['network']}, AV share {float(r['av_share']):.3f}: {controller}"
                     + ("" if phi == "-" else f", phi = {phi}") + f" (seed {int(r['seed'])})",
                     fontsize=9)
        ax.set_ylabel("position (m)")
        ax.grid(alpha=0.3)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    if points is not None:
        fig.colorbar(points, ax=axes.ravel().tolist(), label="speed (m/s)", shrink=0.8)
    more = "" if len(panels) <= MAX_PANELS else f" (first {MAX_PANELS} of {len(panels)} rows)"
    fig.suptitle(f"Time-space diagram, AVs haloed in black{more}", fontsize=11)
    path = out_dir / TIME_SPACE_FIGURE
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path, ""
