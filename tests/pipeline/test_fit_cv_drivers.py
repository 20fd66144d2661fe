"""`socialav fit-irl --cv K` folds by driver (issue 28): on real I-80 pairs whose events are
given drivers with several events each, no driver is split across a fold's training and test
events; where every driver has one event (the shared pairs as ingested) the folds are the
event folds and say so."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import typer
from socialav.irl.folds import driver_folds
from socialav.irl.human_model import fold_of
from socialav.pipeline import cmd_fit_irl
from socialav.pipeline.errors import InputError
from socialav.pipeline.fits import load_chosen_events
from socialav.pipeline.ingest import ingest
from socialav.pipeline.store import Store
from socialav.pipeline.validation_fits import cross_validate_irl
from typer.testing import CliRunner

# events 1-12 get 4 drivers of 3 events each: driver d<r> drives the events with id % 4 == r
DRIVEN = "event_id <= 12"


def _run(args: list[str]) -> tuple[int, str, str]:
    app = typer.Typer()

    @app.callback()
    def _root() -> None:
        """socialav (test shell with fit-irl only)."""

    cmd_fit_irl.register(app)
    result = CliRunner().invoke(app, ["fit-irl", *args])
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


@pytest.fixture(scope="module")
def driven_db(db: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = Path(tmp_path_factory.mktemp("drivers")) / "drivers.duckdb"
    path.write_bytes(db.read_bytes())
    with Store(path) as store:
        store.con.execute("UPDATE events SET driver_id = 'd' || (event_id % 4) "
                          f"WHERE {DRIVEN}")
    return path


def test_the_shared_pairs_have_one_event_per_driver(db: Path) -> None:
    chosen = load_chosen_events(db)
    assert len(chosen.events) == 120
    assert len(set(chosen.drivers)) == 120          # a driver per (period, follower)
    with Store(db, read_only=True) as store:
        followers = store.query("SELECT count(DISTINCT follower_id) AS n FROM events")
    assert int(followers["n"].iloc[0]) < 120        # follower ids alone would merge drivers
    folds = driver_folds(chosen.event_ids, chosen.drivers, 5)
    assert folds.fold_by == "event"
    assert list(folds.fold) == fold_of(list(chosen.event_ids), 5)


def test_cv_never_splits_a_driver(driven_db: Path) -> None:
    code, out, err = _run(["--db", str(driven_db), "--json", "--cv", "3", "--events", DRIVEN,
                           "--max-replay-steps", "40", "--workers", "1"])
    assert code == 0, err
    doc = json.loads(out)
    assert doc["fold_by"] == "driver" and doc["n_drivers"] == 4
    fold_of_event = {e: f["fold"] for f in doc["folds"] for e in f["event_ids"]}
    assert sorted(fold_of_event) == list(range(1, 13))
    for r in range(4):
        assert len({fold_of_event[e] for e in range(1, 13) if e % 4 == r}) == 1, r
    assert all(f["irl"]["n_samples"] == 41 * f["n_events"] for f in doc["folds"])  # the cap
    # the event folds would have split them: the check above can fail
    by_event = fold_of(list(range(1, 13)), 3)
    assert len({by_event[e - 1] for e in (1, 5, 9)}) > 1


def test_cv_by_event_where_each_driver_has_one(db: Path) -> None:
    cv = cross_validate_irl(db, 2, events_where="event_id <= 4", max_replay_steps=20)
    d = cv.as_dict()
    assert d["fold_by"] == "event" and d["n_drivers"] == 4
    assert [f["event_ids"] for f in d["folds"]] == [[1, 3], [2, 4]]


def test_fewer_drivers_than_folds_is_an_input_error(driven_db: Path) -> None:
    with pytest.raises(InputError, match="needs at least 5 drivers.*12 events of 4"):
        cross_validate_irl(driven_db, 5, events_where=DRIVEN)
    code, _, err = _run(["--db", str(driven_db), "--cv", "5", "--events", DRIVEN])
    assert code == 2 and "needs at least 5 drivers" in err
