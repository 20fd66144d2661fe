"""The DuckDB store: pinned schema, schema version, transactions, event reads."""

from __future__ import annotations

from pathlib import Path

import duckdb
import numpy as np
import pandas as pd
import pytest
from socialav.pipeline.errors import InputError
from socialav.pipeline.store import SCHEMA_VERSION, Store

# DESIGN.md, "Data model": table names and the columns checks query.
PINNED = {
    "sources": {"source_id", "kind", "path", "sha256", "n_rows", "options", "created_at"},
    "trajectories": {"source_id", "vehicle_id", "frame", "t_s", "lane", "position_m",
                     "speed_mps", "accel_mps2", "length_m", "vehicle_class", "leader_id",
                     "speed_smooth_mps", "accel_smooth_mps2"},
    "events": {"event_id", "source_id", "follower_id", "leader_id", "lane", "t_start_s",
               "duration_s", "driver_id", "split", "flag_negative_gap", "flag_hard_accel"},
    "event_samples": {"event_id", "k", "t_s", "gap_m", "speed_mps", "accel_mps2",
                      "lead_speed_mps", "speed_limit_mps"},
    "irl_fits": {"fit_id", "acceleration", "desired_speed", "relative_speed",
                 "relative_distance", "tau_h_s", "speed_limit_mps", "horizon", "data",
                 "log_likelihood", "method", "options", "validation", "code_version",
                 "created_at"},
    "runs": {"run_id", "scenario", "svo", "fit_id", "config", "rrd_path", "created_at"},
    "run_metrics": {"run_id", "vehicle", "mean_gap_m", "mean_time_headway_s", "min_gap_m",
                    "n_headway_excluded"},
    "run_steps": {"run_id", "k", "t_s", "vehicle", "gap_m", "speed_mps", "accel_mps2",
                  "input_mps2", "step_ms", "iterations", "fallback", "br_error"},
    "schema_meta": {"key", "value"},
}


def _columns(path: Path) -> dict[str, set[str]]:
    con = duckdb.connect(str(path), read_only=True)
    rows = con.execute(
        "SELECT table_name, column_name FROM information_schema.columns"
    ).fetchall()
    con.close()
    out: dict[str, set[str]] = {}
    for table, column in rows:
        out.setdefault(table, set()).add(column)
    return out


def _add_event(store: Store, event_id: int, driver: str, n: int = 5) -> None:
    store.insert_frame("events", pd.DataFrame({
        "event_id": [event_id], "source_id": [1], "t_start_s": [0.0],
        "duration_s": [(n - 1) * 0.1], "n_samples": [n], "driver_id": [driver],
    }))
    store.insert_frame("event_samples", pd.DataFrame({
        "event_id": event_id, "k": np.arange(n), "t_s": np.arange(n) * 0.1,
        "gap_m": 20.0 + np.arange(n), "speed_mps": 10.0, "accel_mps2": 0.0,
        "lead_speed_mps": 11.0, "speed_limit_mps": 12.0,
    }))


def test_creates_every_pinned_table_and_column(tmp_path: Path) -> None:
    path = tmp_path / "s.duckdb"
    Store(path).close()
    columns = _columns(path)
    for table, pinned in PINNED.items():
        assert pinned <= columns.get(table, set()), (table, pinned - columns.get(table, set()))
    with Store(path) as store:
        assert store.query("SELECT value FROM schema_meta")["value"].tolist() == [
            str(SCHEMA_VERSION)
        ]


def test_reopening_keeps_content_and_a_foreign_version_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "s.duckdb"
    with Store(path) as store, store.transaction():
        _add_event(store, 1, "D1")
    with Store(path) as store:
        assert store.table_counts()["events"] == 1
        store.con.execute("UPDATE schema_meta SET value = '999'").fetchall()
    with pytest.raises(InputError, match="schema version 999"):
        Store(path)


def test_transaction_rolls_back_everything_on_error(tmp_path: Path) -> None:
    with Store(tmp_path / "s.duckdb") as store:
        with store.transaction():
            _add_event(store, 1, "D1")
        before = store.fingerprint()
        with pytest.raises(RuntimeError), store.transaction():
            _add_event(store, 2, "D2")
            with store.transaction():  # nested blocks join the outer transaction
                _add_event(store, 3, "D3")
            raise RuntimeError("boom")
        assert store.fingerprint() == before
        assert store.next_id("events", "event_id") == 2


def test_list_and_load_events(tmp_path: Path) -> None:
    with Store(tmp_path / "s.duckdb") as store:
        with store.transaction():
            for i, driver in enumerate(["D1", "D2", "D1"], start=1):
                _add_event(store, i, driver, n=5 + i)
        assert store.list_events(driver_id="D1")["event_id"].tolist() == [1, 3]
        assert store.list_events("n_samples > 6")["event_id"].tolist() == [2, 3]
        assert store.list_events("n_samples > 6", driver_id="D1")["event_id"].tolist() == [3]
        ev = store.load_event(2)
        assert len(ev) == 7
        np.testing.assert_allclose(ev.gap_m, 20.0 + np.arange(7))
        np.testing.assert_allclose(ev.t_s, np.arange(7) * 0.1)
        assert [e.event_id for e in store.load_events([3, 1])] == [1, 3]
        with pytest.raises(InputError, match="no samples for event 9"):
            store.load_event(9)
        with pytest.raises(InputError, match="bad event filter"):
            store.list_events("no_such_column = 1")


def test_opens_only_empty_or_socialav_databases_and_leaves_others_byte_identical(
    tmp_path: Path,
) -> None:
    """Issue 13: inspected read-only first; a DuckDB file of another program, a file that is not
    DuckDB and another schema version are refused, byte for byte untouched."""
    foreign = tmp_path / "theirs.duckdb"
    con = duckdb.connect(str(foreign))
    con.execute("CREATE TABLE readings (x DOUBLE)")
    con.close()
    not_duckdb = tmp_path / "notes.duckdb"
    not_duckdb.write_text("hello")
    old = tmp_path / "old.duckdb"
    with Store(old) as store:
        store.con.execute("UPDATE schema_meta SET value = '1'").fetchall()
    refused = 0
    for path, problem in ((foreign, "not a socialav database"),
                          (not_duckdb, "not a DuckDB database file"),
                          (old, "schema version 1")):
        before = path.read_bytes()
        for read_only in (False, True):
            with pytest.raises(InputError, match=problem):
                Store(path, read_only=read_only)
            refused += 1
        assert path.read_bytes() == before
    assert refused == 6
    empty = tmp_path / "empty.duckdb"
    duckdb.connect(str(empty)).close()
    with Store(empty) as store:
        assert store.table_counts()["sources"] == 0


def test_a_database_held_by_another_writer_is_in_use(tmp_path: Path) -> None:
    import subprocess
    import sys

    from socialav.pipeline.errors import DatabaseInUseError

    path = tmp_path / "s.duckdb"
    Store(path).close()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import duckdb, sys, time; c = duckdb.connect(sys.argv[1]); "
         "print('held', flush=True); time.sleep(30)", str(path)],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        for read_only in (False, True):
            with pytest.raises(DatabaseInUseError, match=r"database is in use .*PID "
                               f"{holder.pid}"):
                Store(path, read_only=read_only)
    finally:
        holder.kill()
        holder.wait()
    Store(path).close()
