"""`socialav report` on a SUMO sweep (issue 30): the SUMO table (means over seeds with Student-t
intervals, checked by hand from the stored runs), the stored trajectories and the time-space
diagram; the paper's sections say they have no data."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from socialav.pipeline.report.sumo import interval
from socialav.pipeline.report.writer import write_report
from socialav.pipeline.store import Store
from socialav.pipeline.sumo.sweep import run_sumo_sweep

HAS_SUMO = (importlib.util.find_spec("libsumo") is not None
            and importlib.util.find_spec("sumo") is not None)
needs_sumo = pytest.mark.skipif(not HAS_SUMO, reason="SUMO is not installed: pip install "
                                "'socialav[sumo]'")


def test_interval_by_hand() -> None:
    # n = 3: t(0.975, 2) = 4.302653; s of (1, 2, 6) = sqrt(7)
    mean, half, n = interval([1.0, 2.0, 6.0, None, math.nan])  # type: ignore[list-item]
    assert (mean, n) == (3.0, 3)
    assert half == pytest.approx(4.302653 * math.sqrt(7.0) / math.sqrt(3.0), rel=1e-6)
    assert interval([5.0])[:2] == (5.0, pytest.approx(math.nan, nan_ok=True))
    assert interval([])[2] == 0


@needs_sumo
def test_report_of_a_ring_sweep(tmp_path: Path) -> None:
    db = tmp_path / "r.duckdb"
    sweep = run_sumo_sweep(db, vehicles=8, ring_length_m=90.0, steps=300, av_share="0,1/8",
                           av_controller="follower-stopper", svo="0", seeds="0,1,2",
                           workers=2, ssm=False)
    out = tmp_path / "report"
    outputs = write_report(db, out)
    table = pd.read_csv(out / "sumo.csv")
    assert len(table) == 2 and set(table["av_controller"]) == {"none", "follower-stopper"}
    assert (table["seeds"] == 3).all() and (table["collisions"] == 0).all()
    fs = [r for r in sweep.runs if r.av_controller == "follower-stopper"]
    v = np.array([r.metrics["mean_speed_mps"] for r in fs])
    row = table[table["av_controller"] == "follower-stopper"].iloc[0]
    assert row["mean_speed_mps"] == pytest.approx(v.mean())
    assert row["mean_speed_mps_ci95"] == pytest.approx(4.302653 * v.std(ddof=1) / math.sqrt(3),
                                                       rel=1e-6)
    md = (out / "report.md").read_text()
    assert "## SUMO: AV share, controllers and traffic" in md and "### sumo:ring" in md
    assert "6 run(s) used of 6 stored" in md
    assert "No data: no commute run" in md
    figure = out / "fig_sumo_time_space.png"
    assert figure in outputs.files and figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with Store(db, read_only=True) as store:
        run_id = fs[0].run_id
        steps = store.sumo_trajectory(run_id)
        cfg = json.loads(store.query("SELECT config FROM runs WHERE run_id = ?",
                                     [run_id])["config"].iloc[0])
    # one sample a second of each of the 8 vehicles over the 30 s run, on the ring
    assert len(steps) == 8 * 31 and steps["vehicle"].nunique() == 8
    assert steps["position_m"].between(0.0, cfg["ring_length_m"]).all()
    assert steps["t_s"].max() == pytest.approx(30.0)
