"""`socialav sumo --network merge` on real SUMO (issue 30): the highway with an on-ramp through
the library call and the CLI; who is an AV; the two throughput counts (socialav's from the
vehicles' positions, SUMO's from its induction loop) agree; bad merge options exit 2."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest
from socialav.pipeline.cli import app
from socialav.pipeline.store import Store
from socialav.pipeline.sumo.humans import critical_speed, parse_human
from socialav.pipeline.sumo.merge_control import MergeJob
from socialav.pipeline.sumo.merge_network import MergeNetwork, MergeSettings, departures
from socialav.pipeline.sumo.sweep import run_sumo_sweep
from typer.testing import CliRunner

HAS_SUMO = (importlib.util.find_spec("libsumo") is not None
            and importlib.util.find_spec("sumo") is not None)
needs_sumo = pytest.mark.skipif(not HAS_SUMO, reason="SUMO is not installed: pip install "
                                "'socialav[sumo]'")


def _job(share: float, seed: int, steps: int = 3000) -> MergeJob:
    from socialav.controllers.params import HumanModel

    net = MergeNetwork(net_file=Path("x"), additional_file=Path("y"),
                       settings=MergeSettings())
    return MergeJob(run_id="r", network=net, human=parse_human("idm"), av_share=share,
                    av_controller="follower-stopper", svo=0.0, av_model=HumanModel(),
                    command_speed_mps=18.0, seed=seed, steps=steps)


def test_avs_evenly_spaced_among_the_highway_vehicles() -> None:
    for share in (0.1, 0.25, 0.5, 1.0):
        vehicles = _job(share, seed=4).vehicles()
        highway = [v for v, route, _ in vehicles if route == "main"]
        ramp = [v for v, route, _ in vehicles if route == "onramp"]
        assert all(v.startswith("rp") for v in ramp) and ramp
        flags = [v.startswith("av") for v in highway]
        for n in range(1, len(flags) + 1):              # round(s n) of the first n, +-1
            assert abs(sum(flags[:n]) - share * n) <= 1.0
        times = [t for _, _, t in vehicles]
        assert times == sorted(times) and times[-1] < 300.0
    assert not any(v.startswith("av") for v, _, _ in _job(0.0, seed=4).vehicles())
    assert _job(0.25, 7).vehicles() == _job(0.25, 7).vehicles()          # seeded
    assert _job(0.25, 7).vehicles() != _job(0.25, 8).vehicles()


def test_departures_follow_the_demand() -> None:
    import numpy as np

    times = departures(2000.0, 3600.0, np.random.default_rng(0))
    assert abs(times.size - 2000) <= 60 and (np.diff(times) >= 0.8 - 1e-9).all()  # 0.9 s, rounded
    assert departures(0.0, 60.0, np.random.default_rng(0)).size == 0


def test_critical_speed_by_hand() -> None:
    # IDM flow v / ((2 + v) / sqrt(1 - (v / 30)^4) + 5): at 18.36 m/s it is 2451.8 veh/h,
    # more than 1 m/s either side
    v = critical_speed(parse_human("idm"), 30.0)

    def flow(x: float) -> float:
        return x / ((2.0 + x) / math.sqrt(1.0 - (x / 30.0) ** 4) + 5.0)

    assert v == pytest.approx(18.36, abs=0.02)
    assert flow(v) > max(flow(v - 1.0), flow(v + 1.0))
    assert critical_speed(parse_human("krauss"), 30.0) == pytest.approx(30.0, abs=0.02)


@needs_sumo
def test_merge_sweep_stores_runs(tmp_path: Path) -> None:
    db = tmp_path / "m.duckdb"
    result = run_sumo_sweep(db, network="merge", av_share="0,0.25",
                            av_controller="follower-stopper,stackelberg", svo="0", seeds="0",
                            steps=600, workers=2)
    runs = {r.av_controller: r for r in result.runs}
    assert set(runs) == {"none", "follower-stopper", "stackelberg"}
    for r in result.runs:
        m = r.metrics
        assert r.scenario == "sumo:merge" and r.ring_length_m is None
        assert r.network_info["main_line_built_m"] == pytest.approx(1000.0, abs=15.0)
        assert m["collisions"] == 0 and m["teleports"] == 0
        assert m["vehicles_inserted"] > 20 and m["insertion_backlog"] >= 0
        # the two throughput counts are of the same vehicles, one from positions, one from
        # SUMO's induction loop; a vehicle on the loop at the warm-up's edge may differ
        assert m["throughput_veh_h"] > 500
        assert abs(m["throughput_veh_h"] - m["sumo_throughput_veh_h"]) <= 3600 / 30 + 1e-6
        assert m["mean_speed_mps"] > 0 and m["fuel_l_per_100km"] > 0
        assert all(v.startswith("av") for v in r.av_ids)
    assert runs["none"].av_ids == () and runs["none"].warmup_s == 30.0  # half of 60 s
    fs = runs["follower-stopper"]
    assert fs.command_speed_mps == pytest.approx(critical_speed(parse_human("idm"), 30.0))
    assert abs(fs.metrics["av_share_inserted"] - 0.25 * (1 - 300 / 2300)) < 0.12
    assert runs["stackelberg"].solver["median_step_ms"] > 0
    with Store(db, read_only=True) as store:
        rows = store.query("SELECT run_id, scenario, config FROM runs")
        assert len(rows) == 3 and set(rows["scenario"]) == {"sumo:merge"}
        cfg = json.loads(rows["config"].iloc[0])
        assert cfg["network"] == "merge" and cfg["network_info"]["highway_veh_h"] == 2000.0
        n_vehicles = store.query("SELECT count(*) AS n FROM run_metrics")["n"].iloc[0]
        assert n_vehicles == sum(len(r.vehicles) for r in result.runs)


@needs_sumo
def test_merge_cli_json(tmp_path: Path) -> None:
    db = tmp_path / "c.duckdb"
    res = CliRunner().invoke(app, [
        "sumo", "--network", "merge", "--steps", "700", "--av-share", "0.25",
        "--av-controller", "pi-saturation", "--highway-veh-h", "1500", "--ramp-veh-h", "200",
        "--no-ssm", "--json", "--db", str(db)])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    (run,) = doc["runs"]
    assert run["scenario"] == "sumo:merge" and run["network_info"]["ramp_veh_h"] == 200.0
    assert run["av_ids"] and run["metrics"]["sumo_min_ttc_s"] is None


@pytest.mark.parametrize("args, needle", [
    (["--highway-veh-h", "-5"], "--highway-veh-h"),
    (["--ramp-veh-h", "9000"], "--ramp-veh-h"),
    (["--highway-veh-h", "0"], "--highway-veh-h"),
])
def test_bad_merge_options_exit_2(tmp_path: Path, args: list[str], needle: str) -> None:
    db = tmp_path / "bad.duckdb"
    res = CliRunner().invoke(app, ["sumo", "--network", "merge", *args, "--db", str(db)])
    assert res.exit_code == 2, res.output
    assert needle in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not db.exists()


@needs_sumo
def test_adaptive_avs_on_the_merge(tmp_path: Path) -> None:
    """--adapt on the merge: every AV that stayed past the first refit (10 s) learned; an AV
    whose follower changed (a ramp vehicle merging in behind it) started again from its prior:
    a belief equal to the prior after the first, at a later time."""
    result = run_sumo_sweep(tmp_path / "a.duckdb", network="merge", av_share="0.25",
                            av_controller="stackelberg", svo="pi/4", adapt=True,
                            steps=600, workers=1, ssm=False)
    (run,) = result.runs
    assert run.adaptation is not None and run.metrics["collisions"] == 0
    by_av = run.adaptation["by_av"]
    assert set(by_av) == set(run.av_ids)
    learned = [d for d in by_av.values() if d["updates"] >= 1]
    assert learned
    keys = ("acceleration", "desired_speed", "relative_speed", "relative_distance",
            "tau_h_s", "ds_m")
    restarted = 0
    for d in by_av.values():
        t = [b["t_s"] for b in d["beliefs"]]
        assert t == sorted(t) and t[-1] <= 60.0
        prior = d["beliefs"][0]
        restarted += any(all(b[k] == prior[k] for k in keys) for b in d["beliefs"][1:])
    assert restarted >= 1          # seed 0: three AVs got a ramp vehicle in behind them


def test_merge_virtual_leader_by_hand() -> None:
    """A ramp vehicle 40 m before the merge node is, to an AV 50 m before it, a leader 10 m
    ahead (gap 5 m: minus its length); one 60 m before the node is behind the AV; one already
    on downstream is SUMO's to find; an AV farther than MERGE_VIEW_M sees none."""
    from socialav.pipeline.sumo.merge_control import MERGE_VIEW_M, merge_virtual_leader
    from socialav.pipeline.sumo.open_road import OpenRoadTrace, VehicleSeries

    net = MergeNetwork(net_file=Path("x"), additional_file=Path("y"), settings=MergeSettings(),
                       lane_lengths_m={"highway_0": 590.0, "ramp_0": 190.0,
                                       "downstream_0": 400.0, ":merge_0_0": 2.0})
    node = 590.0

    def trace(positions: dict[str, float]) -> OpenRoadTrace:
        out = OpenRoadTrace()
        for vid, p in positions.items():
            out.series[vid] = VehicleSeries(position_m=[p])
        return out

    now = {"av0001": (20.0, 0.0), "rp0002": (12.0, 0.5), "rp0003": (15.0, 0.0),
           "rp0004": (18.0, 0.0)}
    leader = merge_virtual_leader(net)
    got = leader("av0001", trace({"av0001": node - 50, "rp0002": -40.0, "rp0003": -60.0,
                                  "rp0004": node + 2.0 + 10.0}), now)
    assert got == pytest.approx((5.0, 12.0, 0.5))
    assert leader("av0001", trace({"av0001": node - MERGE_VIEW_M - 1, "rp0002": -40.0}),
                  now) is None
    assert leader("av0001", trace({"av0001": node - 50, "rp0003": -60.0}), now) is None
    # overlapping in the mapping: the least gap, so the AV brakes for it
    assert leader("av0001", trace({"av0001": node - 50, "rp0002": -48.0}),
                  now) == pytest.approx((0.1, 12.0, 0.5))
