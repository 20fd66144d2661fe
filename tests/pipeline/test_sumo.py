"""`socialav sumo` on real SUMO (issue 30): a small ring through the library call and the CLI,
the stored runs and the JSON; the AVs' placement; bad input exits 2 and stores nothing."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
from socialav.pipeline.cli import app
from socialav.pipeline.errors import InputError
from socialav.pipeline.store import Store
from socialav.pipeline.sumo.control import LeaderPreview
from socialav.pipeline.sumo.humans import parse_human, uniform_equilibrium_speed
from socialav.pipeline.sumo.sweep import av_slots, n_avs, parse_share_list, run_sumo_sweep
from typer.testing import CliRunner

HAS_SUMO = (importlib.util.find_spec("libsumo") is not None
            and importlib.util.find_spec("sumo") is not None)
needs_sumo = pytest.mark.skipif(not HAS_SUMO, reason="SUMO is not installed: pip install "
                                "'socialav[sumo]'")

# 8 vehicles on a nominal 90 m ring: 30 s (300 steps), the figures over the last 15 s.
SMALL = {"vehicles": 8, "ring_length_m": 90.0, "steps": 300}


def test_av_placement_and_shares() -> None:
    assert [n_avs(s, 22) for s in (0, 1 / 22, 0.05, 0.1, 0.25, 0.5, 1)] == [0, 1, 1, 2, 6,
                                                                            11, 22]
    slots = av_slots(6, 22, seed=3)
    assert len(slots) == 6 and len(set(slots)) == 6
    steps = sorted((b - a) % 22 for a, b in zip(slots, slots[1:] + slots[:1], strict=True))
    assert steps[0] >= 3 and steps[-1] <= 4             # evenly spaced: 22 / 6 = 3.67
    assert av_slots(6, 22, seed=3) == slots              # seeded
    assert av_slots(22, 22, seed=1) == tuple(range(22))
    assert parse_share_list("0,1/22,0.5") == pytest.approx([0.0, 1 / 22, 0.5])
    for bad in ("1.5", "-0.1", "x", "0.5,0.5"):
        with pytest.raises(InputError):
            parse_share_list(bad)


def test_leader_preview_by_hand() -> None:
    held = LeaderPreview(horizon=30, kind="speed", speed_limit_mps=30.0)
    assert held(5.0, 1.0) == pytest.approx(np.full(31, 5.0))
    ramp = LeaderPreview(horizon=30, kind="accel", speed_limit_mps=6.0)
    v = ramp(5.0, 1.0)                                    # 5 + 1 m/s^2 x 0.1 s j, capped at 6
    assert v[:3] == pytest.approx([5.0, 5.1, 5.2]) and v[10] == pytest.approx(6.0)
    assert v.max() == 6.0 and ramp(1.0, -2.0)[-1] == 0.0  # never below standstill


def test_uniform_equilibrium_speed_by_hand() -> None:
    idm = parse_human("idm")
    # IDM at v << v0: gap = s0 + v T, so 5.45 m gives about 3.45 m/s (s0 2 m, T 1 s)
    v = uniform_equilibrium_speed(idm, 5.45, 30.0)
    assert v == pytest.approx(3.45, abs=0.01)
    assert 2.0 + v * 1.0 == pytest.approx(5.45 * math.sqrt(1 - (v / 30.0) ** 4), abs=1e-6)
    krauss = parse_human("krauss")                      # (gap - minGap) / tau
    assert uniform_equilibrium_speed(krauss, 6.5, 30.0) == pytest.approx(4.0)


@needs_sumo
def test_ring_sweep_stores_runs(tmp_path: Path) -> None:
    db = tmp_path / "s.duckdb"
    result = run_sumo_sweep(db, av_share="0,1/8", av_controller="follower-stopper,stackelberg",
                            svo="0", seeds="0", workers=2, jitter_m=0.0,
                            **SMALL)  # type: ignore[arg-type]
    runs = {r.av_controller: r for r in result.runs}
    assert set(runs) == {"none", "follower-stopper", "stackelberg"}
    humans = runs["none"]
    assert humans.av_ids == () and humans.warmup_s == 15.0
    assert abs(humans.ring_length_m - 90.0) < 0.5        # as netconvert built it
    for r in result.runs:
        m = r.metrics
        assert m["collisions"] == 0 and m["teleports"] == 0
        assert set(r.vehicles) == {f"{'av' if f'av{i:02d}' in r.av_ids else 'hv'}{i:02d}"
                                   for i in range(8)}
        # the ring at uniform spacing settles at the humans' equilibrium speed (IDM, computed)
        # and the throughput is that flow, to one crossing in the 15 s window
        assert m["mean_speed_mps"] > 0
        flow = m["mean_speed_mps"] * 8 / r.ring_length_m * 3600
        assert abs(m["throughput_veh_h"] - flow) <= 3600 / 15 + 1e-6
        assert m["min_gap_m"] > 0 and m["sumo_fuel_l_per_100km"] > 0
    u = uniform_equilibrium_speed(parse_human("idm"), humans.ring_length_m / 8 - 5.0, 30.0)
    assert humans.command_speed_mps == pytest.approx(u)
    assert humans.metrics["mean_speed_mps"] == pytest.approx(u, abs=0.05)
    assert humans.metrics["speed_std_mps"] < 0.05
    assert len(runs["follower-stopper"].av_ids) == 1
    assert runs["stackelberg"].solver["median_step_ms"] > 0
    with Store(db, read_only=True) as store:
        rows = store.query("SELECT run_id, scenario, av_controller, config, sweep_id FROM runs")
        assert len(rows) == 3 and set(rows["scenario"]) == {"sumo:ring"}
        assert set(rows["sweep_id"]) == {result.sweep_id}
        cfg = json.loads(rows.loc[rows["av_controller"] == "follower-stopper",
                                  "config"].iloc[0])
        assert cfg["av_share"] == pytest.approx(1 / 8) and len(cfg["av_ids"]) == 1
        assert cfg["n_vehicles"] == 8 and cfg["human"]["name"] == "idm"
        assert cfg["metrics"]["speed_std_mps"] == pytest.approx(
            runs["follower-stopper"].metrics["speed_std_mps"])
        metrics = store.query("SELECT run_id, vehicle, min_ttc_s FROM run_metrics")
        assert len(metrics) == 3 * 8
        assert len(store.listing("runs")) == 3


@needs_sumo
def test_cli_json_and_export(tmp_path: Path) -> None:
    db = tmp_path / "c.duckdb"
    runner = CliRunner()
    res = runner.invoke(app, ["sumo", "--network", "ring", "--vehicles", "8", "--ring-length-m",
                              "90", "--steps", "300", "--av-share", "1/8", "--av-controller",
                              "pi-saturation", "--seeds", "0,1", "--workers", "2", "--no-ssm",
                              "--json", "--db", str(db)])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert len(doc["runs"]) == 2 and [r["seed"] for r in doc["runs"]] == [0, 1]
    pinned = {"scenario", "network", "ring_length_m", "av_share", "av_ids", "av_controller",
              "svo", "seed", "human", "n_vehicles", "steps", "warmup_s", "metrics", "vehicles",
              "solver", "rrd"}
    for run in doc["runs"]:
        assert pinned <= set(run)
        assert run["scenario"] == "sumo:ring" and run["av_controller"] == "pi-saturation"
        assert {"mean_speed_mps", "speed_std_mps", "throughput_veh_h", "min_ttc_s",
                "fuel_l_per_100km", "collisions", "teleports", "sumo_min_ttc_s",
                "sumo_fuel_l_per_100km"} <= set(run["metrics"])
        assert run["metrics"]["sumo_min_ttc_s"] is None          # --no-ssm
        assert len(run["vehicles"]) == 8
        assert {"min_ttc_s", "rms_jerk_mps3", "fuel_l_per_100km"} <= set(
            next(iter(run["vehicles"].values())))
    listed = runner.invoke(app, ["list", "runs", "--db", str(db)])
    assert listed.exit_code == 0 and listed.stdout.count("sumo:ring") == 2
    out = tmp_path / "runs.csv"
    exported = runner.invoke(app, ["export", "--table", "runs", "--out", str(out), "--db",
                                   str(db)])
    assert exported.exit_code == 0, exported.output
    assert out.read_text().count("sumo:ring") == 2


@pytest.mark.parametrize("args, needle", [
    (["--human", "foo"], "--human"),
    (["--human", "idm:tua=1"], "--human"),
    (["--av-share", "1.5"], "--av-share"),
    (["--network", "nowhere.sumocfg"], "nowhere.sumocfg"),
    (["--network", "grid"], "--network"),
    (["--preview", "plan"], "--preview"),
    (["--seeds", "x"], "--seeds"),
])
def test_bad_input_exits_2_and_stores_nothing(tmp_path: Path, args: list[str],
                                              needle: str) -> None:
    db = tmp_path / "bad.duckdb"
    res = CliRunner().invoke(app, ["sumo", *args, "--db", str(db)])
    assert res.exit_code == 2, res.output
    assert needle in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not db.exists()


@needs_sumo
@pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                    reason="Ray is not installed: pip install 'socialav[ray]'")
def test_ray_engine_runs_what_the_local_pool_runs(tmp_path: Path) -> None:
    """The same matrix as Ray tasks and in the local pool: the same figures (SUMO, the IDM
    humans and FollowerStopper are deterministic at a seed), stored under engine ray."""
    args = dict(av_share="1/8", av_controller="follower-stopper", svo="0", seeds="0,1",
                workers=2, ssm=False, **SMALL)
    ray_run = run_sumo_sweep(tmp_path / "ray.duckdb", engine="ray",
                             **args)  # type: ignore[arg-type]
    local = run_sumo_sweep(tmp_path / "local.duckdb", **args)  # type: ignore[arg-type]
    assert [r.seed for r in ray_run.runs] == [0, 1]
    for a, b in zip(ray_run.runs, local.runs, strict=True):
        assert a.metrics == b.metrics and a.av_ids == b.av_ids
    with Store(tmp_path / "ray.duckdb", read_only=True) as store:
        assert store.query("SELECT engine FROM sweeps")["engine"].tolist() == ["ray"]


@needs_sumo
def test_adaptive_av_learns_the_sumo_human_behind_it(tmp_path: Path) -> None:
    """--adapt on the ring: the Stackelberg AV's belief about the IDM human behind it moves
    off its prior (the default human) over the run, and every update is stored."""
    db = tmp_path / "a.duckdb"
    result = run_sumo_sweep(db, av_share="1/8", av_controller="stackelberg", svo="pi/4",
                            adapt=True, workers=1, ssm=False, vehicles=8, ring_length_m=90.0,
                            steps=400)
    (run,) = result.runs
    assert run.adaptation is not None
    (av,) = run.av_ids
    doc = run.adaptation["by_av"][av]
    assert doc["updates"] >= 3 and len(doc["beliefs"]) == doc["updates"] + 1
    times = [b["t_s"] for b in doc["beliefs"]]
    assert times[0] == 0.0 and times == sorted(times) and times[-1] <= 40.0
    prior, last = doc["beliefs"][0], doc["beliefs"][-1]
    assert last != prior                                   # it learned something
    assert run.metrics["collisions"] == 0
    with Store(db, read_only=True) as store:
        stored = store.query("SELECT adaptation FROM runs")["adaptation"].iloc[0]
    assert json.loads(stored)["by_av"][av]["updates"] == doc["updates"]
