"""`socialav report` on a small real database: short closed-loop runs at phi = 0 and pi/4."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import typer
from socialav.pipeline import cmd_report
from socialav.pipeline.report import latest_runs, paired_stats, write_report
from socialav.pipeline.runs import RunConfig, RunResult, run_matrix, store_runs
from socialav.pipeline.scenarios import Scenario, commute_profile
from socialav.pipeline.store import Store
from typer.testing import CliRunner


def _scenarios() -> list[Scenario]:
    pv = commute_profile()
    commute = pv[1500:1800]          # urban part: speeds change, HV0 reacts
    t = np.arange(250) * 0.1
    leaders = [12.0 + 2.0 * np.sin(0.25 * t), 9.0 + 3.0 * np.sin(0.4 * t + 1.0)]
    return [Scenario("commute", commute, float(commute.max()))] + [
        Scenario(f"ngsim:{i + 1}", v, float(v.max())) for i, v in enumerate(leaders)]


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[RunResult]]:
    path = tmp_path_factory.mktemp("report") / "socialav.duckdb"
    results = run_matrix(_scenarios(), [RunConfig(svo=0.0), RunConfig(svo=math.pi / 4)])
    with Store(path) as st:
        store_runs(st, results)
    # a newer copy of the commute egoistic run: the report must use it, not the first one
    newer = replace(results[0], run_id="newer0000001")
    with Store(path) as st:
        store_runs(st, [newer])
    return path, [*results, newer]


def test_report_tables_and_figures(db: tuple[Path, list[RunResult]], tmp_path: Path) -> None:
    path, results = db
    out = write_report(path, tmp_path / "rep", rng=np.random.default_rng(1), n_boot=500)
    assert out.missing == ()
    names = {p.name for p in out.files}
    assert {"table2.csv", "fig3_speed.png", "fig4_gap.png", "fig5.csv", "fig5_traffic.png",
            "table3.csv", "table3_events.csv", "report.md"} <= names
    for p in out.files:
        assert p.exists() and p.stat().st_size > 0

    by_key = {(r.scenario, round(r.config.svo, 6)): r for r in results}
    ego, pro = by_key[("commute", 0.0)], by_key[("commute", round(math.pi / 4, 6))]
    assert ego.run_id == "newer0000001"
    t2 = pd.read_csv(tmp_path / "rep" / "table2.csv")
    av_gap = t2[(t2["pair"] == "AV-PV") & (t2["quantity"] == "mean gap")].iloc[0]
    assert av_gap["egoistic"] == pytest.approx(ego.metrics.vehicles["AV"].mean_gap_m)
    assert av_gap["prosocial"] == pytest.approx(pro.metrics.vehicles["AV"].mean_gap_m)
    hv_thw = t2[(t2["pair"] == "HV0-AV") & (t2["quantity"] == "mean time headway")].iloc[0]
    e, p = (ego.metrics.vehicles["HV0"].mean_time_headway_s,
            pro.metrics.vehicles["HV0"].mean_time_headway_s)
    assert hv_thw["difference_pct"] == pytest.approx(100 * (p - e) / e)

    f5 = pd.read_csv(tmp_path / "rep" / "fig5.csv")
    commute = f5[f5["scenario"] == "commute"].sort_values("svo")
    assert len(commute) == 2
    assert commute["traffic_mean_gap_m"].iloc[1] == pytest.approx(pro.metrics.traffic_mean_gap_m)
    ng = f5[f5["scenario"].str.startswith("ngsim")]
    assert list(ng["n_scenarios"]) == [2, 2]

    t3 = pd.read_csv(tmp_path / "rep" / "table3.csv")
    gap = t3[t3["quantity"] == "traffic mean gap"].iloc[0]
    assert gap["n"] == 2
    ego_ng = np.mean([by_key[(f"ngsim:{i}", 0.0)].metrics.traffic_mean_gap_m for i in (1, 2)])
    pro_ng = np.mean([by_key[(f"ngsim:{i}", round(math.pi / 4, 6))].metrics.traffic_mean_gap_m
                      for i in (1, 2)])
    assert gap["difference_pct"] == pytest.approx(100 * (pro_ng - ego_ng) / ego_ng)
    assert 0 < gap["wilcoxon_p"] <= 1
    assert gap["ci95_low_pct"] <= gap["difference_pct"] + 1e-9
    assert gap["difference_pct"] <= gap["ci95_high_pct"] + 1e-9
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "Table II" in md and "Table III" in md and "No data" not in md

    with Store(path, read_only=True) as st:
        assert len(latest_runs(st)) == 6


def test_report_is_reproducible(db: tuple[Path, list[RunResult]], tmp_path: Path) -> None:
    path, _ = db
    a = write_report(path, tmp_path / "a", rng=np.random.default_rng(7), n_boot=300)
    b = write_report(path, tmp_path / "b", rng=np.random.default_rng(7), n_boot=300)
    assert (a.out_dir / "table3.csv").read_text() == (b.out_dir / "table3.csv").read_text()


def test_missing_data_is_reported_not_raised(tmp_path: Path) -> None:
    path = tmp_path / "empty.duckdb"
    Store(path).close()
    out = write_report(path, tmp_path / "rep")
    assert len(out.missing) == 4
    md = out.markdown.read_text()
    assert md.count("No data") == 4
    assert not (tmp_path / "rep" / "table3.csv").exists()


def test_paired_stats_known_values() -> None:
    ego = np.array([10.0, 20.0, 30.0, 40.0, 50.0, 60.0])
    pro = ego * 1.1
    s = paired_stats(ego, pro, np.random.default_rng(0), n_boot=200)
    assert s["difference_pct"] == pytest.approx(10.0)
    assert s["ci95_low_pct"] == pytest.approx(10.0) and s["ci95_high_pct"] == pytest.approx(10.0)
    assert s["wilcoxon_p"] == pytest.approx(2 / 2**6)  # exact two-sided, all 6 positive
    nan = paired_stats(np.array([np.nan]), np.array([1.0]), np.random.default_rng(0))
    assert nan["n"] == 0 and math.isnan(nan["difference_pct"])


def test_cli(db: tuple[Path, list[RunResult]], tmp_path: Path) -> None:
    app = typer.Typer()
    cmd_report.register(app)

    @app.command("noop")
    def noop() -> None:  # a second command keeps `report` a named subcommand
        pass

    res = CliRunner().invoke(app, ["report", "--db", str(db[0]), "--out", str(tmp_path / "r"),
                                   "--n-boot", "200"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "r" / "report.md").exists()
    res = CliRunner().invoke(app, ["report", "--db", str(tmp_path / "nope.duckdb")])
    assert res.exit_code != 0
    assert "does not exist" in res.output


@pytest.mark.slow
def test_run_all_quick_smoke(tmp_path: Path) -> None:
    """`run-all --quick --max-steps 30`: all four stages on the bundled data (about 20 s)."""
    from socialav.pipeline import cmd_pipeline

    app = typer.Typer()
    cmd_pipeline.register(app)
    cmd_report.register(app)
    db_path = tmp_path / "out" / "socialav.duckdb"
    res = CliRunner().invoke(app, ["run-all", "--db", str(db_path), "--out",
                                   str(tmp_path / "out" / "report"), "--quick",
                                   "--max-steps", "30", "--workers", "2"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "out" / "report" / "report.md").exists()
    assert (tmp_path / "out" / "report" / "table3.csv").exists()
    with Store(db_path, read_only=True) as st:
        runs = st.query("SELECT scenario, svo, rrd_path FROM runs")
    assert len(runs) == 16 and runs["rrd_path"].notna().all()
    assert sum(s.startswith("ngsim:") for s in runs["scenario"]) == 12
