"""`socialav sumo --network FILE.sumocfg` (issue 30): a user's own network (a 2-lane road built
here with netconvert, a flow of SUMO's default drivers) with AVs among its vehicles, through
the library call and the CLI; bad configurations exit 2 naming the file."""

from __future__ import annotations

import importlib.util
import json
import subprocess
from pathlib import Path

import pytest
from socialav.pipeline.cli import app
from socialav.pipeline.store import Store
from socialav.pipeline.sumo.sweep import run_sumo_sweep
from typer.testing import CliRunner

HAS_SUMO = (importlib.util.find_spec("libsumo") is not None
            and importlib.util.find_spec("sumo") is not None)
needs_sumo = pytest.mark.skipif(not HAS_SUMO, reason="SUMO is not installed: pip install "
                                "'socialav[sumo]'")


def _user_network(folder: Path, *, vehicles_per_hour: int = 1800) -> Path:
    """A 600 m two-lane road at 25 m/s and a flow on it, as a user would write them."""
    from socialav.pipeline.sumo.network import netconvert_path

    (folder / "road.nod.xml").write_text(
        '<nodes><node id="a" x="0" y="0"/><node id="b" x="600" y="0"/></nodes>')
    (folder / "road.edg.xml").write_text(
        '<edges><edge id="road" from="a" to="b" numLanes="2" speed="25"/></edges>')
    subprocess.run([str(netconvert_path()), "-n", str(folder / "road.nod.xml"), "-e",
                    str(folder / "road.edg.xml"), "-o", str(folder / "road.net.xml"),
                    "--no-warnings", "true"], check=True, capture_output=True)
    (folder / "road.rou.xml").write_text(
        '<routes><route id="r" edges="road"/>'
        f'<flow id="f" route="r" begin="0" end="3600" vehsPerHour="{vehicles_per_hour}" '
        'departLane="best" departSpeed="max"/></routes>')
    cfg = folder / "road.sumocfg"
    cfg.write_text('<configuration><input><net-file value="road.net.xml"/>'
                   '<route-files value="road.rou.xml"/></input>'
                   '<time><begin value="0"/></time></configuration>')
    return cfg


@needs_sumo
def test_user_network_runs_and_stores(tmp_path: Path) -> None:
    cfg = _user_network(tmp_path)
    db = tmp_path / "u.duckdb"
    result = run_sumo_sweep(db, network=str(cfg), av_share="0,0.25",
                            av_controller="follower-stopper,stackelberg", svo="0",
                            steps=600, workers=2, ssm=False, record_dir=tmp_path / "rec")
    runs = {r.av_controller: r for r in result.runs}
    assert set(runs) == {"none", "follower-stopper", "stackelberg"}
    for r in result.runs:
        m = r.metrics
        assert r.scenario == "sumo:road.sumocfg" and r.network_info["speed_limit_mps"] == 25.0
        assert m["collisions"] == 0 and m["vehicles_inserted"] > 15
        assert m["throughput_veh_h"] > 0 and m["sumo_throughput_veh_h"] is None
        assert r.rrd_path is not None and Path(r.rrd_path).stat().st_size > 0
    humans, fs = runs["none"], runs["follower-stopper"]
    assert humans.av_ids == () and humans.human["spec"] == "sumocfg"
    # every fourth inserted vehicle an AV, from a seeded offset
    assert abs(len(fs.av_ids) - 0.25 * fs.metrics["vehicles_inserted"]) <= 1
    assert fs.metrics["av_share_inserted"] == pytest.approx(
        len(fs.av_ids) / fs.metrics["vehicles_inserted"])
    assert runs["stackelberg"].solver["decisions"] > 0
    with Store(db, read_only=True) as store:
        rows = store.query("SELECT scenario, config FROM runs")
        traj = store.sumo_trajectory(fs.run_id)
    assert set(rows["scenario"]) == {"sumo:road.sumocfg"}
    assert json.loads(rows["config"].iloc[0])["network_info"]["sumocfg"] == str(cfg.resolve())
    # positions are odometers: from 0 up to the road's 600 m, never backwards
    assert traj["position_m"].between(0.0, 601.0).all()
    assert (traj.groupby("vehicle")["position_m"].diff().dropna() >= -1e-9).all()


@needs_sumo
def test_user_network_cli(tmp_path: Path) -> None:
    cfg = _user_network(tmp_path, vehicles_per_hour=900)
    res = CliRunner().invoke(app, ["sumo", "--network", str(cfg), "--av-share", "0.25",
                                   "--av-controller", "pi-saturation", "--steps", "400",
                                   "--no-ssm", "--no-record", "--json", "--db",
                                   str(tmp_path / "c.duckdb")])
    assert res.exit_code == 0, res.output
    (run,) = json.loads(res.stdout)["runs"]
    assert run["network"] == str(cfg.resolve()) and run["av_ids"]


@pytest.mark.parametrize("text, needle", [
    ("<configuration><input/></configuration>", "names no net-file"),
    ("<configuration><input><net-file value='missing.net.xml'/></input></configuration>",
     "does not exist"),
    ("<configuration", "not a readable SUMO configuration"),
    ("<routes/>", "not <configuration>"),
])
def test_bad_user_config_exits_2(tmp_path: Path, text: str, needle: str) -> None:
    cfg = tmp_path / "bad.sumocfg"
    cfg.write_text(text)
    db = tmp_path / "bad.duckdb"
    res = CliRunner().invoke(app, ["sumo", "--network", str(cfg), "--db", str(db)])
    assert res.exit_code == 2, res.output
    assert needle in res.stderr and "bad.sumocfg" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and not db.exists()
