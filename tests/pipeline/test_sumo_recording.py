"""`socialav sumo --record DIR` (issue 30): a real ring run's recording read back: every vehicle
at every step on the ring's circle, the AV ringed, its plans, the mean speed against the
stored trajectory; the path in the stored run and the JSON; a failed sweep's recordings go."""

from __future__ import annotations

import importlib.util
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader
from socialav.pipeline.cli import app
from socialav.pipeline.store import Store
from socialav.pipeline.sumo.sweep import _remove_recordings, run_sumo_sweep
from typer.testing import CliRunner

HAS_SUMO = (importlib.util.find_spec("libsumo") is not None
            and importlib.util.find_spec("sumo") is not None)
needs_sumo = pytest.mark.skipif(not HAS_SUMO, reason="SUMO is not installed: pip install "
                                "'socialav[sumo]'")


def _read(path: Path) -> dict[str, list[tuple[float, dict[str, object]]]]:
    """entity -> [(sim_time s, {column: value})] of every temporal row, sorted by time."""
    out: dict[str, list[tuple[float, dict[str, object]]]] = defaultdict(list)
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        if "sim_time" not in batch.schema.names:
            continue
        t = batch.column("sim_time").cast("int64").to_numpy() / 1e9
        cols = {n: batch.column(n).to_pylist() for n in batch.schema.names
                if n not in ("sim_time", "rerun.controls.RowId")}
        for i, ti in enumerate(t):
            out[chunk.entity_path].append((float(ti), {n: v[i] for n, v in cols.items()}))
    return {e: sorted(rows, key=lambda r: r[0]) for e, rows in out.items()}


def _column(row: dict[str, object], suffix: str) -> object:
    return next(v for k, v in row.items() if k.endswith(suffix))


@needs_sumo
def test_ring_recording_read_back(tmp_path: Path) -> None:
    db, rec = tmp_path / "r.duckdb", tmp_path / "rec"
    result = run_sumo_sweep(db, vehicles=8, ring_length_m=90.0, steps=300, av_share="1/8",
                            av_controller="stackelberg", svo="pi/4", workers=1, ssm=False,
                            record_dir=rec)
    (run,) = result.runs
    path = Path(str(run.rrd_path))
    assert path.parent == rec.resolve() and path.name.startswith("sumo-ring_stackelberg_")
    assert run.to_dict()["rrd"] == str(path)
    got = _read(path)
    vehicles, avs = got["/road/vehicles"], got["/road/avs"]
    assert len(vehicles) == 301 and len(avs) == 301                   # steps 0..300
    radius = run.ring_length_m / (2 * math.pi)                       # type: ignore[operator]
    for _, row in vehicles[::25]:
        xy = np.array(_column(row, "positions"))
        assert xy.shape == (8, 2)
        assert np.abs(np.hypot(xy[:, 0], xy[:, 1]) - radius) .max() < 1e-3
    # the AV's ring sits on one of the vehicles at every step
    for (_, v_row), (_, a_row) in zip(vehicles[::30], avs[::30], strict=True):
        xy, av = np.array(_column(v_row, "positions")), np.array(_column(a_row, "positions"))
        assert av.shape == (1, 2) and np.min(np.hypot(*(xy - av).T)) < 1e-4
    assert len(got["/road/plans"]) >= 290                            # one plan a step
    with Store(db, read_only=True) as store:
        stored = store.query("SELECT rrd_path FROM runs")["rrd_path"].tolist()
        traj = store.sumo_trajectory(run.run_id)
    assert stored == [str(path)]
    mean_rec = {round(t, 1): float(np.asarray(_column(r, "scalars")).ravel()[0])
                for t, r in got["/traffic/mean_speed_mps"]}
    by_t = traj.groupby("t_s")["speed_mps"].mean()
    for t_s, v in by_t.items():                                      # every second
        assert mean_rec[round(float(t_s), 1)] == pytest.approx(v, abs=1e-4)


@needs_sumo
def test_cli_records_by_default_next_to_the_db(tmp_path: Path) -> None:
    db = tmp_path / "c.duckdb"
    res = CliRunner().invoke(app, ["sumo", "--vehicles", "6", "--ring-length-m", "70",
                                   "--steps", "100", "--av-share", "1/6", "--av-controller",
                                   "follower-stopper", "--no-ssm", "--json", "--db", str(db)])
    assert res.exit_code == 0, res.output
    (run,) = json.loads(res.stdout)["runs"]
    assert Path(run["rrd"]).parent == (tmp_path / "recordings").resolve()
    assert Path(run["rrd"]).stat().st_size > 0
    assert "/road/plans" not in _read(Path(run["rrd"]))              # a baseline plans nothing


def test_a_failed_sweeps_recordings_are_removed(tmp_path: Path) -> None:
    keep = tmp_path / "sumo-ring_x_share0.100_svo0.0000_seed0_run-keep.rrd"
    gone = tmp_path / "sumo-ring_x_share0.100_svo0.0000_seed0_run-gone.rrd"
    for p in (keep, gone):
        p.write_bytes(b"x")
    _remove_recordings(str(tmp_path), ["run-gone"])
    assert keep.exists() and not gone.exists()
