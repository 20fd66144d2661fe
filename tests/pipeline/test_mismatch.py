"""Model mismatch (issue 11): the AV's belief vs what HV0 really is, through `evaluate`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from socialav.pipeline.cli import app
from socialav.pipeline.errors import InputError
from socialav.pipeline.evaluate import run_sweep
from socialav.pipeline.models import parse_hv0_spec, parse_model_spec
from socialav.pipeline.scenarios import commute_profile, scenario_from_profile
from typer.testing import CliRunner

OTHER = "weights:4,0.01,1.5,0.8,1.4,6.0"


def _urban(steps: int = 600) -> list:
    pv = commute_profile()
    return [scenario_from_profile("commute", pv[:steps + 1], float(pv.max()))]


def test_model_specs(tmp_path: Path) -> None:
    db = tmp_path / "none.duckdb"
    assert parse_model_spec("default", db).spec == "default"
    choice = parse_model_spec(OTHER, db)
    assert choice.model.weights.as_dict() == {"acceleration": 4.0, "desired_speed": 0.01,
                                              "relative_speed": 1.5, "relative_distance": 0.8}
    assert (choice.model.tau_h_s, choice.model.ds_m) == (1.4, 6.0)
    assert parse_model_spec("weights:1,1,1,1", db).model.tau_h_s == 1.0
    assert parse_hv0_spec("idm", db).spec == "idm"
    for bad in ("weights:1,2", "weights:1,2,3,x", "weights:1,-2,3,4", "fit:", "person"):
        with pytest.raises(InputError):
            parse_model_spec(bad, db)
    with pytest.raises(InputError, match="irl-nope"):
        parse_hv0_spec("fit:irl-nope", db)


def test_the_av_predicts_its_own_model_exactly_and_a_stranger_not() -> None:
    """HV0 = the AV's model: the prediction of u_H[0] is the certificate (error ~ 0). HV0 =
    another human: it plans on its own and the AV's prediction misses."""
    same = run_sweep(Path("unused.duckdb"), scenarios=_urban(), svo=[math.pi / 4],
                     record=False, store=False, workers=1, av_model="default")
    other = run_sweep(Path("unused.duckdb"), scenarios=_urban(), svo=[math.pi / 4],
                      record=False, store=False, workers=1, av_model="default", hv0=OTHER)
    err_same = same.runs[0].trace.prediction_error
    err_other = other.runs[0].trace.prediction_error
    assert np.nanmax(err_same) < 1e-5
    assert np.nanmedian(err_other) > 1e-3
    doc = other.runs[0].to_dict()
    assert doc["av_model"] == "default" and doc["hv0_model"] == "weights:4,0.01,1.5,0.8,1.4,6"
    assert doc["solver"]["max_prediction_error"] == pytest.approx(np.nanmax(err_other))
    # HV0 starts at its own equilibrium: d_s + tau_H v with its own d_s and tau_H
    v0 = other.runs[0].trace.speed_mps[0, 1]
    assert other.runs[0].trace.gap_m[0, 1] == pytest.approx(6.0 + 1.4 * v0)


def test_hv0_idm_runs_collision_free_over_stop_and_go(tmp_path: Path) -> None:
    db = tmp_path / "m.duckdb"
    res = CliRunner().invoke(app, ["evaluate", "--db", str(db), "--svo", "0,pi/4", "--hv0",
                                   "idm", "--max-steps", "2500", "--no-record", "--json",
                                   "--workers", "2"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["sweep_id"].startswith("sweep-")
    for run in doc["runs"]:
        assert run["hv0_model"] == "idm" and run["av_model"] == "default"
        assert run["adaptation"] is None and run["sweep_id"] == doc["sweep_id"]
        assert all(g > 0 for g in run["min_gap_m"].values()), run["min_gap_m"]
        assert run["min_gap_m"]["AV"] >= 5.0 - 1e-6
    bad = CliRunner().invoke(app, ["evaluate", "--db", str(db), "--svo", "0", "--hv0",
                                   "weights:1,2", "--no-record"])
    assert bad.exit_code == 2 and "--hv0" in bad.stderr


def test_a_human_closer_than_the_believed_d_s_does_not_freeze_the_av() -> None:
    """HV0's true d_s is 3 m, the AV believes 5 m: with the believed model every best response
    would be soft and the piece search would fail; the AV relaxes its d_s to the observed gap
    (``controllers.bilevel.relaxation.relaxed_gap``), follows the PV out of the stop and
    takes no fallback. (The ladder's own cap, at most 0.5 s of the previous plan shifted, is
    tested with the relaxation off in tests/controllers/test_relaxed_model.py.)"""
    run = run_sweep(Path("unused.duckdb"), scenarios=_urban(), svo=[math.pi / 4], record=False,
                    store=False, workers=1, av_model="default",
                    hv0="weights:4,0.01,1.5,0.8,1.4,3.0").runs[0]
    tr = run.trace
    assert tr.speed_mps[:, 0].max() > 8.0          # it follows the PV out of the first stop
    assert np.all(tr.gap_m > 0)
    assert tr.gap_m[:, 0].min() >= 5.0 - 1e-6
    assert int(np.count_nonzero(tr.fallback)) == 0


def test_the_mismatch_study_cli_writes_its_report_and_stores_one_sweep_per_mode(
        tmp_path: Path) -> None:
    """`socialav mismatch`: known / belief / belief+adapt per true follower (an IDM has no
    known row), the rows as JSON, mismatch.md/.csv and the belief figure, one stored sweep per
    (follower, mode), no collision; the adaptive AV predicts the stranger better."""
    db, out = tmp_path / "m.duckdb", tmp_path / "out"
    res = CliRunner().invoke(app, ["mismatch", "--hv0", OTHER, "--hv0", "idm", "--steps", "300",
                                   "--db", str(db), "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    rows = {(r["follower"], r["av_plans_with"]): r for r in doc["rows"]}
    assert set(rows) == {(OTHER, "truth"), (OTHER, "belief"), (OTHER, "belief+adapt"),
                         ("idm", "belief"), ("idm", "belief+adapt")}
    assert rows[(OTHER, "truth")]["kept_pct"] == pytest.approx(100.0)
    assert rows[(OTHER, "belief+adapt")]["prediction_error_mps2"] < \
        rows[(OTHER, "belief")]["prediction_error_mps2"]
    assert all(r["min_gap_m"] > 0 and r["min_gap_av_m"] > 0 for r in doc["rows"])
    assert 0.0 < rows[(OTHER, "belief+adapt")]["belief_cosine"] <= 1.0
    assert rows[("idm", "belief")]["kept_pct"] is None        # NaN: no known IDM row
    for name in ("mismatch.md", "mismatch.csv", "fig_belief.png"):
        assert (out / name).stat().st_size > 0
    assert "## Model mismatch" in (out / "mismatch.md").read_text()
    import duckdb

    with duckdb.connect(str(db), read_only=True) as con:
        sweeps = {r[0] for r in con.execute("SELECT sweep_id FROM runs").fetchall()}
        assert sweeps == {r["sweep_id"] for r in doc["rows"]}
        assert con.execute("SELECT count(*) FROM run_beliefs").fetchone()[0] > 0


def test_the_mismatch_study_rejects_bad_input(tmp_path: Path) -> None:
    db = tmp_path / "m.duckdb"
    res = CliRunner().invoke(app, ["mismatch", "--hv0", "weights:1,2", "--db", str(db)])
    assert res.exit_code == 2
    assert "--hv0" in res.output
    assert not db.exists()


def test_the_run_says_which_d_s_the_av_planned_with() -> None:
    """Behind an IDM (s0 = 3 m) the AV ends up planning with a relaxed d_s below its
    believed 5 m: the run's solver figures and the recording's metadata say so; behind its
    own model HV0 never keeps a smaller gap, and d_s stays the believed one."""
    from socialav.pipeline.recording import metadata_markdown

    runs = run_sweep(Path("unused.duckdb"), scenarios=_urban(300), svo=[math.pi / 4],
                     record=False, store=False, workers=1, av_model="default", hv0="idm").runs
    stats = runs[0].solver_stats()
    assert stats["planned_ds_m"] is not None and stats["planned_ds_m"] < 3.0
    assert "planned with d_s" in metadata_markdown(runs[0])
    same = run_sweep(Path("unused.duckdb"), scenarios=_urban(300), svo=[math.pi / 4],
                     record=False, store=False, workers=1, av_model="default").runs[0]
    assert same.solver_stats()["planned_ds_m"] == 5.0
    assert "planned with d_s" not in metadata_markdown(same)
    # neither HV0 drives over the believed speed bound: v_max stays the believed one
    for run in (runs[0], same):
        assert run.solver_stats()["planned_speed_bound_mps"] == run.extra[
            "believed_speed_bound_mps"] == pytest.approx(run.speed_limit_mps)
        assert "planned with v_max" not in metadata_markdown(run)


def test_the_recording_note_names_a_relaxed_speed_bound() -> None:
    """A v_max relaxed above the believed one is named with both values; a d_s below the
    believed one too; neither when nothing moved."""
    from socialav.pipeline.recording.meta import _relaxed_note

    assert _relaxed_note(5.0, 5.0, 20.0, 20.0) == ""
    note = _relaxed_note(5.0, 5.0, 22.5, 20.0)
    assert "v_max 22.5 m/s" in note and "believed 20" in note and "d_s" not in note
    both = _relaxed_note(2.98, 5.0, 21.0, 20.0)
    assert "d_s 2.98 m" in both and "v_max 21 m/s" in both
