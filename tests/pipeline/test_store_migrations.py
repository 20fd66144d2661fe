"""Schema migrations (pipeline/store/migrations.py) on a database made by the store of schema
version 2, committed as tests/pipeline/data/store_v2.duckdb.gz (a few rows in every table).

The library's own migrations (``MIGRATIONS``) take the fixture to ``SCHEMA_VERSION``, with the
columns a new database gets. The tests register one more migration on a Schema of version
``SCHEMA_VERSION + 1`` (``NEXT``), to show what any later one gets: a writing open migrates the
whole chain in one transaction, a failure anywhere in the chain leaves the database as it was,
a read-only open says what to run.

Regenerate the fixture (only when SCHEMA_VERSION changes: then keep the old one, add the new
version's, and test the new migration on the old one):
``.venv/bin/python tests/pipeline/test_store_migrations.py --write``.
"""

from __future__ import annotations

import gzip
import json
import shutil
import sys
import tempfile
from datetime import UTC, datetime
from pathlib import Path

import duckdb
import pandas as pd
import pytest
import typer
from socialav.controllers.params import HumanWeights
from socialav.pipeline import cmd_migrate
from socialav.pipeline.errors import InputError
from socialav.pipeline.store import (
    MIGRATIONS,
    SCHEMA_VERSION,
    TABLES,
    FitRow,
    Migration,
    Schema,
    Store,
    SweepRow,
    migrate_database,
)
from typer.testing import CliRunner

FIXTURE = Path(__file__).parent / "data" / "store_v2.duckdb.gz"
FIXTURE_VERSION = 2
# Rows per table in the fixture (``write_fixture``).
FIXTURE_COUNTS = {"schema_meta": 1, "sources": 1, "trajectories": 2, "events": 2,
                  "event_samples": 6, "irl_fits": 1, "sweeps": 1, "runs": 1, "run_beliefs": 2,
                  "run_metrics": 2, "run_steps": 4}

NEXT = SCHEMA_VERSION + 1
NEXT_TABLES = {**TABLES,
               "runs": TABLES["runs"].rstrip() + ",\n        note VARCHAR DEFAULT 'none'",
               "run_notes": "run_id VARCHAR NOT NULL, text VARCHAR"}
TO_NEXT = Migration(from_version=SCHEMA_VERSION, description="runs.note, run_notes",
                    statements=("ALTER TABLE runs ADD COLUMN note VARCHAR DEFAULT 'none'",
                                "CREATE TABLE run_notes (run_id VARCHAR NOT NULL, text VARCHAR)"))
NEXT_SCHEMA = Schema(version=NEXT, tables=NEXT_TABLES, migrations=(*MIGRATIONS, TO_NEXT))


def write_fixture(path: Path) -> None:
    """A database of today's schema with a few rows in every table, made by the store API."""
    with Store(path) as store, store.transaction():
        source_id = store.add_source(kind="sim-demos", path="demos.csv", sha256="ab" * 32,
                                     n_rows=6, options={"format": "auto"},
                                     summary={"rows_read": 6}, code_version="0.1.0")
        events = pd.DataFrame({"event": [0, 1], "t_start_s": [0.0, 10.0],
                               "duration_s": [0.2, 0.2], "n_samples": [3, 3],
                               "driver_id": ["D1", "D2"], "split": ["train", "test"]})
        samples = pd.DataFrame({"event": [0, 0, 0, 1, 1, 1], "k": [0, 1, 2] * 2,
                                "t_s": [0.0, 0.1, 0.2] * 2, "gap_m": [20.0, 20.5, 21.0] * 2,
                                "speed_mps": [10.0] * 6, "accel_mps2": [0.0] * 6,
                                "lead_speed_mps": [10.5] * 6, "speed_limit_mps": [15.0] * 6})
        store.insert_events(source_id, events, samples)
        store.insert_trajectories(source_id, pd.DataFrame({
            "vehicle_id": [1, 1], "frame": [1, 2], "t_s": [0.0, 0.1],
            "position_m": [0.0, 1.0], "speed_mps": [10.0, 10.0]}))
        store.insert_fit(FitRow(
            fit_id="irl-fixture", weights=HumanWeights(acceleration=1.0, desired_speed=0.05,
                                                       relative_speed=0.5,
                                                       relative_distance=0.3),
            tau_h_s=1.1, ds_m=4.5, speed_limit_mps=15.0, horizon_steps=30, method="maxent",
            log_likelihood=-12.5, data={"train_event_ids": [1]},
            options={"human_model": {"speed_limit_scale": 1.0, "preview": "perfect"}},
            code_version="0.1.0", created_at=datetime(2024, 4, 13, tzinfo=UTC)))
        store.insert_sweep(SweepRow(sweep_id="sweep-fixture", options={"svo": [0.0]},
                                    av_model="fit:irl-fixture", hv0_model="same",
                                    fit_id="irl-fixture", max_steps=1, engine="local",
                                    n_runs=1, code_version="0.1.0",
                                    created_at=datetime(2024, 4, 13, 1, tzinfo=UTC)))
        store.insert_frame("runs", pd.DataFrame([{
            "run_id": "run-fixture", "scenario": "commute", "svo": 0.0,
            "fit_id": "irl-fixture", "config": json.dumps({"svo": 0.0}),
            "sweep_id": "sweep-fixture", "av_model": "fit:irl-fixture", "hv0_model": "same"}]))
        store.insert_frame("run_beliefs", pd.DataFrame({
            "run_id": ["run-fixture"] * 2, "t_s": [0.0, 0.1], "acceleration": [1.0, 1.1],
            "desired_speed": [0.05] * 2, "relative_speed": [0.5] * 2,
            "relative_distance": [0.3] * 2, "tau_h_s": [1.1] * 2, "ds_m": [4.5] * 2}))
        store.insert_frame("run_metrics", pd.DataFrame({
            "run_id": ["run-fixture"] * 2, "vehicle": ["AV", "HV0"],
            "mean_gap_m": [20.0, 21.0], "mean_time_headway_s": [2.0, 2.1],
            "min_gap_m": [19.0, 20.0], "n_headway_excluded": [0, 0]}))
        store.insert_frame("run_steps", pd.DataFrame({
            "run_id": ["run-fixture"] * 4, "k": [0, 0, 1, 1], "t_s": [0.0, 0.0, 0.1, 0.1],
            "vehicle": ["AV", "HV0"] * 2, "gap_m": [20.0, 21.0, 20.1, 21.1],
            "speed_mps": [10.0] * 4}))


@pytest.fixture
def v2(tmp_path: Path) -> Path:
    """A copy of the committed version-2 database."""
    path = tmp_path / "v2.duckdb"
    with gzip.open(FIXTURE, "rb") as src, path.open("wb") as dst:
        shutil.copyfileobj(src, dst)
    return path


def _columns(path: Path) -> dict[str, list[str]]:
    con = duckdb.connect(str(path), read_only=True)
    try:
        rows = con.execute("SELECT table_name, column_name FROM information_schema.columns "
                           "ORDER BY table_name, ordinal_position").fetchall()
    finally:
        con.close()
    out: dict[str, list[str]] = {}
    for table, column in rows:
        out.setdefault(str(table), []).append(str(column))
    return out


def _column_types(path: Path) -> list[tuple[object, ...]]:
    con = duckdb.connect(str(path), read_only=True)
    try:
        return [tuple(r) for r in con.execute(
            "SELECT table_name, column_name, data_type, is_nullable, column_default "
            "FROM information_schema.columns ORDER BY table_name, ordinal_position").fetchall()]
    finally:
        con.close()


def _version(path: Path) -> str:
    con = duckdb.connect(str(path), read_only=True)
    try:
        row = con.execute("SELECT value FROM schema_meta WHERE key = 'schema_version'").fetchone()
    finally:
        con.close()
    assert row is not None
    return str(row[0])


def test_todays_code_opens_the_committed_fixture(v2: Path) -> None:
    assert _version(v2) == str(FIXTURE_VERSION)
    with Store(v2) as store:        # a writing open: migrates it when SCHEMA_VERSION is newer
        assert [m.to_version for m in store.migrated] == list(
            range(FIXTURE_VERSION + 1, SCHEMA_VERSION + 1))
        counts = store.table_counts()
        assert {t: counts[t] for t in FIXTURE_COUNTS} == FIXTURE_COUNTS
        fit = store.fit("irl-fixture")
        assert fit is not None and fit.tau_h_s == 1.1 and fit.train_event_ids == (1,)
        sweep = store.newest_sweep()
        assert sweep is not None and sweep.sweep_id == "sweep-fixture"
        assert [e.event_id for e in store.load_events()] == [1, 2]
    assert _version(v2) == str(SCHEMA_VERSION)
    with Store(v2, read_only=True) as store:
        assert store.list_events(split="test")["event_id"].tolist() == [2]


def test_the_library_migrations_give_the_fixture_what_a_new_database_gets(
        v2: Path, tmp_path: Path) -> None:
    """MIGRATIONS take the version-2 fixture to SCHEMA_VERSION with exactly the columns (names,
    types, defaults, nullability) of a new database, and keep every old row."""
    with Store(v2) as store:
        counts = store.table_counts()
        runs = store.query("SELECT av_controller, string_amplification FROM runs")
        metrics = store.query("SELECT min_ttc_s, fuel_ml FROM run_metrics")
    assert {t: counts[t] for t in FIXTURE_COUNTS} == FIXTURE_COUNTS
    assert runs["av_controller"].tolist() == ["stackelberg"]   # every old run was one
    assert runs["string_amplification"].isna().all()           # not computed then
    assert metrics.isna().all().all()
    fresh = tmp_path / "fresh.duckdb"
    Store(fresh).close()
    assert _column_types(v2) == _column_types(fresh)


def test_a_writing_open_migrates_an_older_database_to_what_a_new_one_gets(
        v2: Path, tmp_path: Path) -> None:
    before = Store(v2, read_only=True, schema=Schema(version=FIXTURE_VERSION, tables=TABLES,
                                                     migrations=()))
    old = before.fingerprint()
    before.close()
    with Store(v2, schema=NEXT_SCHEMA) as store:
        assert store.migrated == (*MIGRATIONS, TO_NEXT)
        assert store.query("SELECT note FROM runs")["note"].tolist() == ["none"]
        assert store.table_counts()["run_notes"] == 0
        now = store.fingerprint()
    assert _version(v2) == str(NEXT)
    changed = ("runs", "run_metrics", "run_steps", "schema_meta")  # the tables it alters
    assert {t: now[t] for t in old if t not in changed} == {
        t: old[t] for t in old if t not in changed}
    fresh = tmp_path / "fresh.duckdb"
    Store(fresh, schema=NEXT_SCHEMA).close()
    assert _columns(v2) == _columns(fresh)
    with Store(v2, schema=NEXT_SCHEMA) as again:          # migrated once: nothing left to do
        assert again.migrated == ()


def test_a_read_only_open_of_an_older_database_says_what_to_run(v2: Path) -> None:
    before = v2.read_bytes()
    with pytest.raises(InputError, match=rf"schema version 2 is older than this socialav's "
                                         rf"{NEXT}; run `socialav migrate --db .*v2\.duckdb`"):
        Store(v2, read_only=True, schema=NEXT_SCHEMA)
    assert v2.read_bytes() == before


@pytest.mark.parametrize("where", ["the first step", "the last step"])
def test_a_migration_that_fails_leaves_the_database_as_it_was(v2: Path, where: str) -> None:
    def fail(con: duckdb.DuckDBPyConnection) -> None:
        raise RuntimeError("disk on fire")

    if where == "the first step":
        chain: tuple[Migration, ...] = (
            Migration(2, "runs.note, then a failure",
                      statements=("ALTER TABLE runs ADD COLUMN note VARCHAR",), apply=fail),)
    else:
        chain = (*MIGRATIONS, TO_NEXT,
                 Migration(NEXT, "a failure", statements=("DROP TABLE run_steps",),
                           apply=fail))
    target = Schema(version=2 + len(chain), tables=NEXT_TABLES, migrations=chain)
    with Store(v2, read_only=True, schema=Schema(version=FIXTURE_VERSION, tables=TABLES)
               ) as store:
        old = store.fingerprint()
    columns = _columns(v2)
    before = v2.read_bytes()
    with pytest.raises(InputError, match="failed: disk on fire; the database is unchanged"):
        Store(v2, schema=target)
    assert v2.read_bytes() == before
    assert _version(v2) == "2"
    assert _columns(v2) == columns
    with Store(v2, read_only=True, schema=Schema(version=FIXTURE_VERSION, tables=TABLES)
               ) as store:
        assert store.fingerprint() == old


def test_a_newer_database_is_refused_and_left_alone(v2: Path) -> None:
    Store(v2, schema=NEXT_SCHEMA).close()
    before = v2.read_bytes()
    for read_only in (False, True):
        with pytest.raises(InputError, match=f"schema version {NEXT}, this socialav expects "
                                             f"{SCHEMA_VERSION}; refusing .* written by a "
                                             "newer socialav"):
            Store(v2, read_only=read_only)
    assert v2.read_bytes() == before


def test_migrate_database_reports_what_it_applied(v2: Path) -> None:
    report = migrate_database(v2, schema=NEXT_SCHEMA)
    assert (report.from_version, report.to_version, report.applied) == (
        2, NEXT, (*(m.description for m in MIGRATIONS), "runs.note, run_notes"))
    again = migrate_database(v2, schema=NEXT_SCHEMA)
    assert (again.from_version, again.applied) == (NEXT, ())
    with pytest.raises(InputError, match="does not exist"):
        migrate_database(v2.with_name("none.duckdb"))


def test_the_migrate_command_migrates_then_has_nothing_left_to_do(v2: Path) -> None:
    app = typer.Typer()
    cmd_migrate.register(app)
    app.command("noop", hidden=True)(lambda: None)
    res = CliRunner().invoke(app, ["migrate", "--db", str(v2), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout) == {
        "db": str(v2), "from_version": FIXTURE_VERSION, "to_version": SCHEMA_VERSION,
        "applied": [m.description for m in MIGRATIONS]}
    res = CliRunner().invoke(app, ["migrate", "--db", str(v2), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc == {"db": str(v2), "from_version": SCHEMA_VERSION,
                   "to_version": SCHEMA_VERSION, "applied": []}
    missing = CliRunner().invoke(app, ["migrate", "--db", str(v2.with_name("no.duckdb"))])
    assert missing.exit_code == 2 and "does not exist" in missing.output


def test_a_schema_rejects_a_broken_chain() -> None:
    with pytest.raises(ValueError, match="not consecutive"):
        Schema(version=NEXT + 1, tables=TABLES,
               migrations=(*MIGRATIONS, Migration(NEXT, "x", ("SELECT 1",))))
    with pytest.raises(ValueError, match=f"ends at version {SCHEMA_VERSION}"):
        Schema(version=NEXT, tables=TABLES, migrations=MIGRATIONS)
    with pytest.raises(ValueError, match="does nothing"):
        Migration(2, "nothing")


def test_the_version_3_fixture_gets_run_steps_positions(tmp_path: Path) -> None:
    """TO_V4 on the committed version-3 fixture: run_steps gains position_m (null for the
    old rows), every row kept, and the columns are a new database's."""
    v3 = tmp_path / "store_v3.duckdb"
    with gzip.open(FIXTURE.with_name("store_v3.duckdb.gz"), "rb") as src, v3.open("wb") as dst:
        shutil.copyfileobj(src, dst)
    assert _version(v3) == "3"
    before = duckdb.connect(str(v3), read_only=True)
    try:
        n_steps = before.execute("SELECT count(*) FROM run_steps").fetchall()[0][0]
    finally:
        before.close()
    with Store(v3) as store:
        assert [m.to_version for m in store.migrated] == list(range(4, SCHEMA_VERSION + 1))
        steps = store.query("SELECT position_m FROM run_steps")
        assert len(steps) == n_steps > 0 and steps["position_m"].isna().all()
        migrated = store.columns("run_steps")
    with Store(tmp_path / "new.duckdb") as fresh:
        assert migrated == fresh.columns("run_steps")
    assert _version(v3) == str(SCHEMA_VERSION)


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit("usage: python tests/pipeline/test_store_migrations.py --write")
    target = FIXTURE.with_name(f"store_v{SCHEMA_VERSION}.duckdb.gz")
    with tempfile.TemporaryDirectory() as tmp:
        made = Path(tmp) / "store.duckdb"
        write_fixture(made)
        with made.open("rb") as src, gzip.GzipFile(target, "wb", mtime=0) as dst:
            shutil.copyfileobj(src, dst)
    print(f"wrote {target} (schema version {SCHEMA_VERSION})")
