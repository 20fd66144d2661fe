"""`socialav fit-irl` and `socialav validate` on real DuckDB stores: the shared I-80 pairs and
synthetic sim-demos."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import typer
from socialav.controllers.params import IDMParams
from socialav.irl.validate import simulate_idm
from socialav.pipeline import cmd_fit_irl, cmd_validate
from socialav.pipeline.errors import InputError
from socialav.pipeline.fits import load_fit
from socialav.pipeline.ingest import ingest
from socialav.pipeline.store import Store
from typer.testing import CliRunner

WEIGHT_NAMES = {"acceleration", "desired_speed", "relative_speed", "relative_distance"}


def _app() -> typer.Typer:
    app = typer.Typer()

    @app.callback()
    def _root() -> None:
        """socialav (test shell with the fit-irl and validate commands only)."""

    cmd_fit_irl.register(app)
    cmd_validate.register(app)
    return app


def _run(args: list[str], command: str = "fit-irl") -> tuple[int, str, str]:
    result = CliRunner().invoke(_app(), [command, *args])
    return result.exit_code, result.stdout, result.stderr


def _fingerprint(db: Path) -> dict[str, tuple[int, int]]:
    with Store(db, read_only=True) as store:
        return store.fingerprint()


def _n_fits(db: Path) -> int:
    with Store(db, read_only=True) as store:
        row = store.fetch_one("SELECT count(*) FROM irl_fits")
    return int(row[0]) if row else 0


class _Seed:
    def __init__(self, i: int, lead: np.ndarray) -> None:
        n = lead.size
        self.event_id = i
        self.gap_m = np.full(n, 18.0)
        self.speed_mps = np.full(n, lead[0])
        self.accel_mps2 = np.zeros(n)
        self.lead_speed_mps = lead
        self.speed_limit_mps = np.full(n, 20.0)


@pytest.fixture
def sim_db(tmp_path: Path) -> Path:
    """Six 40 s simulator runs of an IDM driver behind a wavy leader, ingested as sim-demos."""
    rng = np.random.default_rng(0)
    t = np.arange(400) * 0.1
    rows = []
    for i in range(6):
        lead = 12.0 + 3.0 * np.sin(0.2 * t + i) + rng.normal(0.0, 0.02, t.size).cumsum() * 0.1
        run = simulate_idm(IDMParams(desired_speed_mps=20.0), [_Seed(i, lead)])[0]
        rows.append(pd.DataFrame({
            "driver_id": "D1" if i < 3 else "D2", "run_id": f"r{i}", "t_s": t,
            "gap_m": run.gap_m, "speed_mps": run.speed_mps,
            "accel_mps2": np.gradient(run.speed_mps, 0.1), "lead_speed_mps": lead,
        }))
    csv = tmp_path / "demos.csv"
    pd.concat(rows).to_csv(csv, index=False)
    db = tmp_path / "sim.duckdb"
    ingest([csv], db=db, fmt="sim-demos", min_event_s=10.0)
    return db


def test_fit_irl_on_sim_demos_stores_a_fit(sim_db: Path) -> None:
    code, out, err = _run(["--db", str(sim_db), "--tau-h", "1.0", "--json",
                           "--max-replay-steps", "50"])
    assert code == 0, err
    doc = json.loads(out)
    assert set(doc["weights"]) == WEIGHT_NAMES
    assert doc["tau_h_s"] == 1.0
    assert doc["split_rule"] == "every 5th event by event_id"
    assert doc["n_test_events"] == 1 and doc["validation"]["n_events"] == 1
    assert math.isfinite(doc["log_likelihood"]) and doc["n_windows"] == 5 * 13
    loaded = load_fit(sim_db, None)
    assert loaded is not None
    fit_id = loaded.fit_id
    assert fit_id == doc["fit_id"] and loaded.tau_h_s == 1.0
    assert loaded.weights.as_dict() == pytest.approx(doc["weights"])
    with Store(sim_db, read_only=True) as store:
        row = store.fetch_one("SELECT code_version, validation, data FROM irl_fits")
    assert row is not None and row[0] and json.loads(row[1])["n_events"] == 1
    assert len(json.loads(row[2])["test_event_ids"]) == 1
    # per driver: three runs of D2 -> two train, one held out
    code, out, err = _run(["--db", str(sim_db), "--driver", "D2", "--json",
                           "--max-replay-steps", "20"])
    assert code == 0, err
    assert json.loads(out)["n_train_events"] == 2
    newest = load_fit(sim_db, None)
    assert newest is not None and newest.fit_id == json.loads(out)["fit_id"] != fit_id
    named = load_fit(sim_db, fit_id)
    assert named is not None and named.fit_id == fit_id
    with pytest.raises(InputError, match="no IRL fit"):
        load_fit(sim_db, "irl-nope")


def test_bad_inputs_give_clear_errors_and_store_nothing(sim_db: Path, tmp_path: Path) -> None:
    code, out, err = _run(["--db", str(sim_db), "--tau-h", "0"])
    assert code == 2 and "error:" in err and "--tau-h" in err and "Traceback" not in err
    code, _, err = _run(["--db", str(sim_db), "--events", "run_id = 'nope'"])
    assert code == 2 and "no events match" in err
    code, _, err = _run(["--db", str(sim_db), "--events", "no_such_column = 1"])
    assert code == 2 and "error:" in err
    missing = tmp_path / "missing.duckdb"
    code, _, err = _run(["--db", str(missing)])
    assert code == 2 and "does not exist" in err and not missing.exists()
    empty = tmp_path / "empty.duckdb"
    Store(empty).close()
    code, _, err = _run(["--db", str(empty)])
    assert code == 2 and "no events" in err
    assert load_fit(empty, None) is None
    with Store(sim_db) as store:
        store.con.execute("UPDATE event_samples SET gap_m = 'NaN'::DOUBLE "
                          "WHERE event_id = 2 AND k = 7").fetchall()
    code, _, err = _run(["--db", str(sim_db), "--tau-h", "1.0"])
    assert code == 2 and "NaN" in err and "event 2" in err, err
    assert _n_fits(sim_db) == 0 and _n_fits(empty) == 0


def test_fit_irl_on_the_shared_i80_pairs(i80_pairs: Path, tmp_path: Path) -> None:
    db = tmp_path / "i80.duckdb"
    ingest([i80_pairs], db=db)
    code, out, err = _run(["--db", str(db), "--json", "--max-replay-steps", "100"])
    assert code == 0, err
    doc = json.loads(out)
    assert doc["split_rule"].startswith("split column")
    assert doc["n_train_events"] == 100 and doc["n_test_events"] == 20
    assert doc["n_windows"] > 2000
    assert 0.3 < doc["tau_h_s"] < 2.0
    assert doc["optimizer"]["fit_time_s"] < 60.0
    v = doc["validation"]
    for model in ("irl", "idm"):
        assert {"spacing_rmse_m", "speed_rmse_mps", "nrmse"} <= set(v[model])
        assert 0.0 < v[model]["nrmse"] < 1.0
    assert math.isfinite(v["heldout_mean_log_likelihood"])
    assert _n_fits(db) == 1


def test_pinned_ds_and_tau_are_stored_and_validate_replays_the_fit(sim_db: Path) -> None:
    code, out, err = _run(["--db", str(sim_db), "--ds", "4", "--tau-h", "1.1", "--json",
                           "--max-replay-steps", "20"])
    assert code == 0, err
    doc = json.loads(out)
    assert doc["ds_m"] == 4.0 and doc["tau_h_s"] == 1.1 and not doc["ds_estimated"]
    fit = load_fit(sim_db, doc["fit_id"])
    assert fit is not None and fit.ds_m == 4.0 and fit.tau_h_s == 1.1
    before = _fingerprint(sim_db)
    code, out, err = _run(["--db", str(sim_db), "--fit", doc["fit_id"], "--events",
                           "event_id <= 2", "--json"], "validate")
    assert code == 0, err
    v = json.loads(out)
    assert v["fit_id"] == doc["fit_id"] and v["n_events"] == 2
    for model in ("irl", "idm"):  # DESIGN.md's validate JSON
        assert set(v[model]) == {"spacing_rmse_m", "speed_rmse_mps", "nrmse", "n_samples"}
        assert v[model]["n_samples"] == 2 * 400
    assert [e["event_id"] for e in v["per_event"]] == [1, 2]
    for e in v["per_event"]:
        assert e["n_samples"] == 400
        for model in ("irl", "idm"):
            assert e[model]["min_gap_m"] > 0.0 and e[model]["spacing_rmse_m"] >= 0.0
    assert v["human"]["ds_m"] == 4.0
    assert v["n_idm_events"] == len(json.loads(
        Store(sim_db, read_only=True).fetch_one("SELECT data FROM irl_fits")[0]  # type: ignore[index]
    )["train_event_ids"])
    assert _fingerprint(sim_db) == before  # validate stores nothing
    code, out, err = _run(["--db", str(sim_db), "--fit", doc["fit_id"], "--events",
                           "event_id = 3", "--idm-events", "event_id <> 3"], "validate")
    assert code == 0, err
    assert "IRL human" in out


def test_validate_bad_input_exits_2_and_stores_nothing(sim_db: Path, tmp_path: Path) -> None:
    code, out, err = _run(["--db", str(sim_db), "--max-replay-steps", "5", "--json"])
    assert code == 0, err
    fit_id = json.loads(out)["fit_id"]
    before = _fingerprint(sim_db)
    cases = [
        (["--fit", "irl-nope", "--events", "event_id = 1"], "no IRL fit"),
        (["--fit", fit_id, "--events", "event_id > 1000"], "no events match"),
        (["--fit", fit_id, "--events", "event_id = = 1"], "bad event filter"),
        (["--fit", fit_id, "--events", "event_id = 1", "--idm-events", "nope = 1"],
         "bad event filter"),
    ]
    for args, message in cases:
        code, _, err = _run(["--db", str(sim_db), *args], "validate")
        assert code == 2 and message in err and "Traceback" not in err, (args, err)
    assert _fingerprint(sim_db) == before
    missing = tmp_path / "missing.duckdb"
    code, _, err = _run(["--db", str(missing), "--fit", fit_id, "--events", "true"],
                        "validate")
    assert code == 2 and "does not exist" in err and not missing.exists()
    code, _, err = _run(["--db", str(sim_db), "--ds", "-1"])
    assert code == 2 and "--ds" in err
    code, _, err = _run(["--db", str(sim_db), "--preview", "psychic"])
    assert code == 2 and "preview" in err
    assert _fingerprint(sim_db) == before


def test_refine_stores_its_own_fit_next_to_the_irl_start(sim_db: Path) -> None:
    code, out, err = _run(["--db", str(sim_db), "--refine", "--refine-evals", "3", "--json",
                           "--max-replay-steps", "20"])
    assert code == 0, err
    doc = json.loads(out)
    base = doc["base_fit"]
    assert doc["method"].startswith("maxent-irl-laplace + trajectory")
    assert base["method"].startswith("maxent-irl-laplace (") and base["fit_id"] != doc["fit_id"]
    assert doc["refine"]["train_replay_rmse_final_m"] <= doc["refine"][
        "train_replay_rmse_start_m"]
    with Store(sim_db, read_only=True) as store:
        rows = store.query("SELECT fit_id, method, ds_m, tau_h_s, options FROM irl_fits")
    assert len(rows) == 2
    refined = rows[rows["fit_id"] == doc["fit_id"]].iloc[0]
    assert json.loads(refined["options"])["base_fit_id"] == base["fit_id"]
    assert refined["ds_m"] == pytest.approx(doc["ds_m"])
    newest = load_fit(sim_db, None)
    assert newest is not None and newest.ds_m == pytest.approx(doc["ds_m"])


def test_cv_reports_the_ratio_spread_and_stores_nothing(sim_db: Path) -> None:
    before = _fingerprint(sim_db)
    code, out, err = _run(["--db", str(sim_db), "--cv", "2", "--json"])
    assert code == 0, err
    doc = json.loads(out)
    assert doc["k"] == 2 and len(doc["folds"]) == 2
    # two simulator drivers of three runs each: one driver per fold (issue 28)
    assert doc["fold_by"] == "driver" and doc["n_drivers"] == 2
    assert [f["n_events"] for f in doc["folds"]] == [3, 3]
    ratios = [f["ratio"] for f in doc["folds"]]
    assert doc["ratio_mean"] == pytest.approx(float(np.mean(ratios)))
    assert doc["ratio_std"] == pytest.approx(float(np.std(ratios, ddof=1)))
    assert _fingerprint(sim_db) == before
    code, _, err = _run(["--db", str(sim_db), "--cv", "1"])
    assert code == 2 and "--cv" in err
