"""Rerun recordings of a real short closed-loop run: content read back, `rerun rrd verify`."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader
from socialav.controllers.loop import FOLLOWERS
from socialav.pipeline.recording import record_run, recording_filename
from socialav.pipeline.runs import RunConfig, RunResult, run_scenario
from socialav.pipeline.scenarios import Scenario, commute_profile


@pytest.fixture(scope="module")
def result() -> RunResult:
    pv = commute_profile()[:300]
    return run_scenario(Scenario("commute short", pv, float(pv.max())),
                        RunConfig(svo=np.pi / 4), keep_plans=True)


@pytest.fixture(autouse=True)
def strict() -> object:
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(False)


def _read(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """entity path -> {'t': seconds, column name: values}, temporal chunks merged and sorted."""
    parts: dict[str, list[tuple[np.ndarray, dict[str, list[object]]]]] = defaultdict(list)
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        if "sim_time" not in batch.schema.names:
            continue
        t = batch.column("sim_time").cast("int64").to_numpy() / 1e9
        cols = {name: batch.column(name).to_pylist() for name in batch.schema.names
                if name not in ("sim_time", "rerun.controls.RowId")}
        parts[chunk.entity_path].append((t, cols))
    out: dict[str, dict[str, np.ndarray]] = {}
    for entity, chunks in parts.items():
        t = np.concatenate([c[0] for c in chunks])
        order = np.argsort(t, kind="stable")
        merged: dict[str, np.ndarray] = {"t": t[order]}
        for name in chunks[0][1]:
            rows: list[object] = [row for c in chunks for row in c[1][name]]
            if name == "Scalars:scalars":
                merged[name] = np.array([r[0] for r in rows])[order]  # type: ignore[index]
            else:
                merged[name] = np.array(rows, dtype=object)[order]
        out[entity] = merged
    return out


def _rerun_cli() -> str:
    found = shutil.which("rerun")
    local = Path(sys.executable).parent / "rerun"
    if local.exists():
        return str(local)
    if found is None:
        pytest.skip("the rerun CLI is not installed")
    return found


def test_recording_matches_trace_and_verifies(result: RunResult, tmp_path: Path) -> None:
    path = Path(record_run(result, tmp_path))
    assert path.exists() and path.parent == tmp_path
    assert path.name == recording_filename(result)
    assert path.name.startswith("commute-short_svo0.7854_") and result.run_id in path.name
    data = _read(path)
    tr = result.trace
    assert np.allclose(data["/vehicles/PV/speed"]["t"], tr.t_s)
    assert np.allclose(data["/vehicles/PV/speed"]["Scalars:scalars"], tr.pv_speed_mps)
    assert "/vehicles/PV/gap" not in data
    for i, name in enumerate(FOLLOWERS):
        speed = data[f"/vehicles/{name}/speed"]
        gap = data[f"/vehicles/{name}/gap"]
        assert np.allclose(speed["t"], tr.t_s)
        assert np.allclose(speed["Scalars:scalars"], tr.speed_mps[:, i])
        assert np.allclose(gap["Scalars:scalars"], tr.gap_m[:, i])
        assert np.allclose(data[f"/vehicles/{name}/accel"]["Scalars:scalars"],
                           tr.accel_mps2[:, i])
        thw = data[f"/vehicles/{name}/time_headway"]
        moving = tr.speed_mps[:, i] >= 1.0
        assert np.allclose(thw["t"], tr.t_s[moving])
        assert np.allclose(thw["Scalars:scalars"], tr.gap_m[moving, i] / tr.speed_mps[moving, i])
    assert np.allclose(data["/solver/step_ms"]["Scalars:scalars"], tr.av_step_s * 1e3)
    finite = np.isfinite(tr.br_error)
    assert np.allclose(data["/solver/br_error"]["Scalars:scalars"], tr.br_error[finite])
    assert np.allclose(data["/solver/br_error"]["t"], tr.t_s[:-1][finite])
    assert np.array_equal(data["/solver/fallback"]["Scalars:scalars"], tr.fallback)
    # one plan strip per step: the AV's planned speeds and HV0's predicted response
    for entity, states in (("/plan/av_speed", "av_states"), ("/plan/hv0_speed", "human_states")):
        strips = data[entity]["LineStrips2D:strips"]
        assert len(strips) == len(tr.plans) == tr.n_steps
        for k in (0, len(strips) // 2, len(strips) - 1):
            pts = np.array(strips[k][0], dtype=float)
            assert np.allclose(pts[:, 1], getattr(tr.plans[k], states)[:, 1], atol=1e-4)
    boxes = data["/road/vehicles"]["Boxes3D:centers"]
    assert len(boxes) == tr.n_steps + 1 and len(boxes[-1]) == 6

    done = subprocess.run([_rerun_cli(), "rrd", "verify", str(path)], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr


def test_recording_cost_is_small(result: RunResult, tmp_path: Path) -> None:
    record_run(result, tmp_path / "warm")  # first call pays Rerun's one-off start-up
    t0 = time.perf_counter()
    record_run(result, tmp_path)
    cost = time.perf_counter() - t0
    assert cost <= 0.10 * result.wall_s, (cost, result.wall_s)


def test_non_finite_values_and_no_plans(result: RunResult, tmp_path: Path) -> None:
    tr = result.trace
    br = np.full_like(tr.br_error_by, np.nan)
    gap = tr.gap_m.copy()
    gap[5, 1] = np.inf
    bad_trace = replace(tr, br_error_by=br, gap_m=gap, plans=[])
    bad = replace(result, trace=bad_trace, run_id="nonfinite01")
    path = Path(record_run(bad, tmp_path))
    data = _read(path)
    assert "/solver/br_error" not in data
    assert not any(e.startswith("/plan/") for e in data)
    assert len(data["/vehicles/HV0/gap"]["t"]) == tr.n_steps  # the inf sample is left out
    done = subprocess.run([_rerun_cli(), "rrd", "verify", str(path)], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
