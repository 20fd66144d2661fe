"""`socialav fit-irl --per-driver` and `--bootstrap B` on real I-80 pairs (issue 28): the
per-driver study's JSON and table (each human against its like), bootstrap intervals that hold
their estimates' spread and are reproducible by seed, neither storing a fit; bad combinations
exit 2 with one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import typer
from socialav.pipeline import cmd_fit_irl
from socialav.pipeline.errors import InputError
from socialav.pipeline.ingest import ingest
from socialav.pipeline.store import Store
from socialav.pipeline.validation_fits import bootstrap_irl
from typer.testing import CliRunner

FEW = "event_id <= 10"


def _run(args: list[str]) -> tuple[int, str, str]:
    app = typer.Typer()

    @app.callback()
    def _root() -> None:
        """socialav (test shell with fit-irl only)."""

    cmd_fit_irl.register(app)
    result = CliRunner().invoke(app, ["fit-irl", *args], terminal_width=160)
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pairs = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "ngsim" \
        / "i80-pairs"
    if not (pairs / "manifest.csv").exists():
        pytest.skip(f"real I-80 pairs not found at {pairs}")
    path = Path(tmp_path_factory.mktemp("i80")) / "i80.duckdb"
    ingest([pairs], db=path)
    return path


def _n_fits(db: Path) -> int:
    with Store(db, read_only=True) as store:
        return int(store.query("SELECT count(*) AS n FROM irl_fits")["n"].iloc[0])


def test_per_driver_json_and_table(db: Path) -> None:
    args = ["--db", str(db), "--per-driver", "--events", "event_id <= 3", "--fit-steps", "60",
            "--fit-evals", "2", "--max-replay-steps", "60", "--workers", "1"]
    code, out, err = _run([*args, "--json"])
    assert code == 0, err
    doc = json.loads(out)
    assert doc["n_events"] == 3 and len(doc["per_event"]) == 3
    assert doc["models"]["alone"]["against"] == "idm"
    assert doc["models"]["pooled"]["against"] == "pooled_idm"
    assert doc["options"] == {"fit_steps": 60, "eval_steps": 60, "max_nfev": 2,
                              "prior_log_sd": 1.0, "prior_ds_sd_m": 1.0}
    assert all(e["second_half"]["idm"]["n_samples"] == 61 for e in doc["per_event"])
    code, out, err = _run(args)
    assert code == 0, err
    assert "driver MAP" in out and "driver IDM" in out and "pooled IDM" in out
    assert _n_fits(db) == 0


def test_per_driver_prior_widths_reach_the_map_fit(db: Path) -> None:
    """A prior this tight holds every driver's MAP fit at the pooled fit; the default lets
    it move (so the widths given on the command line are the ones the fit used)."""
    args = ["--db", str(db), "--per-driver", "--events", "event_id <= 2", "--fit-steps", "60",
            "--fit-evals", "2", "--max-replay-steps", "20", "--workers", "1", "--json"]

    def map_moves(extra: list[str]) -> tuple[dict[str, object], list[float]]:
        code, out, err = _run([*args, *extra])
        assert code == 0, err
        doc = json.loads(out)
        p = doc["pooled_fit"]
        moves = [max(abs(e["map"]["tau_h_s"] / p["tau_h_s"] - 1),
                     abs(e["map"]["ds_m"] - p["ds_m"]),
                     *(abs(e["map"]["weights"][k] / p["weights"][k] - 1)
                       for k in p["weights"])) for e in doc["per_event"]]
        return doc["options"], moves

    options, tight = map_moves(["--prior-log-sd", "1e-6", "--prior-ds-sd", "1e-6"])
    assert options["prior_log_sd"] == 1e-6 and options["prior_ds_sd_m"] == 1e-6
    assert max(tight) < 1e-4
    _, loose = map_moves([])
    assert max(loose) > 1e-2


def test_bootstrap_intervals_are_seeded_and_hold_the_spread(db: Path) -> None:
    a = bootstrap_irl(db, 3, seed=1, events_where=FEW)
    b = bootstrap_irl(db, 3, seed=1, events_where=FEW)
    c = bootstrap_irl(db, 3, seed=2, events_where=FEW)
    assert a.samples == b.samples and a.samples != c.samples
    assert a.n_events == 8                       # every 5th event is held out, as fit-irl
    names = {"w_acceleration", "w_desired_speed", "w_relative_speed", "w_relative_distance",
             "tau_h_s", "ds_m"}
    assert {i.name for i in a.intervals} == names
    for i in a.intervals:
        assert i.low <= i.median <= i.high
        assert min(a.samples[i.name]) <= i.low and i.high <= max(a.samples[i.name])
    assert a.interval("tau_h_s").std > 0       # the resamples differ
    assert _n_fits(db) == 0


def test_bootstrap_cli(db: Path) -> None:
    code, out, err = _run(["--db", str(db), "--bootstrap", "2", "--seed", "3", "--events", FEW,
                           "--json"])
    assert code == 0, err
    doc = json.loads(out)
    assert doc["n_resamples"] == 2 and doc["seed"] == 3
    assert set(doc["parameters"]["tau_h_s"]) == {"estimate", "low", "high", "median", "std",
                                                 "degenerate"}
    code, out, err = _run(["--db", str(db), "--bootstrap", "2", "--events", FEW])
    assert code == 0, err
    assert "97.5%" in out and "tau_h_s" in out


@pytest.mark.parametrize(("args", "message"), [
    (["--per-driver", "--cv", "3"], "choose one of --cv, --per-driver, --bootstrap"),
    (["--bootstrap", "2", "--per-driver"], "choose one of"),
    (["--bootstrap", "1"], "--bootstrap needs B >= 2"),
    (["--seed", "4"], "--seed is the seed of --bootstrap only"),
    (["--per-driver", "--preview", "constant-speed"], "perfect preview"),
    (["--prior-log-sd", "0.5"], "--prior-log-sd: the prior of the per-driver study"),
    (["--cv", "3", "--prior-ds-sd", "2"], "--prior-ds-sd: the prior of the per-driver"),
    (["--per-driver", "--prior-ds-sd", "-1"], "--prior-ds-sd must be a positive number"),
    (["--per-driver", "--prior-log-sd", "nan"], "--prior-log-sd must be a positive number"),
])
def test_bad_study_options_exit_2(db: Path, args: list[str], message: str) -> None:
    code, _, err = _run(["--db", str(db), "--events", FEW, *args])
    assert code == 2, err
    assert message in err and len(err.strip().splitlines()) == 1


def test_bootstrap_needs_two_training_events(db: Path) -> None:
    with pytest.raises(InputError, match="at least 2"):
        bootstrap_irl(db, 2, events_where="event_id <= 2")
