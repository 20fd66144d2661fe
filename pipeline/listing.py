"""What is in a database, for a user: ``list`` (the ids other commands take) and ``export``.

``list_items(db, kind)`` returns the rows a user needs to choose ``--fit FIT_ID`` (``fits``),
``--scenario ngsim:EVENT_ID`` (``events``), a run (``runs``) or ``report --sweep SWEEP_ID``
(``sweeps``), newest first for fits, runs and sweeps (the newest fit is the one ``evaluate``
uses by default) and by id for events. ``export_table(db, table, out)`` copies one table to a
Parquet or CSV file with DuckDB's ``COPY``. Both open the database read-only: they never write
it (and can run while no other process holds it for writing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import date, datetime
from pathlib import Path
from typing import Any

import duckdb
import numpy as np
import pandas as pd

from .errors import InputError
from .store import Store

LIST_KINDS: tuple[str, ...] = ("fits", "events", "runs", "sweeps")
EXPORT_FORMATS: dict[str, str] = {".parquet": "parquet", ".csv": "csv"}

# kind -> the SELECT that lists it (columns in the order they are shown).
_LIST_SQL: dict[str, str] = {
    "fits": """
        SELECT fit_id, created_at, acceleration, desired_speed, relative_speed,
               relative_distance, tau_h_s, ds_m, log_likelihood, method, data
        FROM irl_fits ORDER BY created_at DESC, fit_id""",
    "events": """
        SELECT e.event_id,
               CASE WHEN s.kind LIKE 'ngsim%' THEN 'ngsim:' || e.event_id END AS scenario,
               s.kind AS source_kind, e.follower_id, e.leader_id, e.lane, e.driver_id,
               e.run_id, e.split, e.t_start_s, e.duration_s, e.n_samples, e.mean_gap_m,
               e.mean_speed_mps, e.flag_negative_gap, e.flag_hard_accel
        FROM events e LEFT JOIN sources s USING (source_id) ORDER BY e.event_id""",
    "runs": """
        SELECT run_id, sweep_id, created_at, scenario, svo, fit_id, av_model, hv0_model,
               rrd_path
        FROM runs ORDER BY created_at DESC, run_id""",
    "sweeps": """
        SELECT w.sweep_id, w.created_at, w.engine, w.av_model, w.hv0_model, w.fit_id,
               w.max_steps, count(r.run_id) AS n_runs
        FROM sweeps w LEFT JOIN runs r USING (sweep_id)
        GROUP BY ALL ORDER BY w.created_at DESC, w.sweep_id""",
}


@dataclass(frozen=True)
class Listing:
    """The rows of one ``list`` kind: column names and one dict per row (JSON-ready)."""

    kind: str
    columns: tuple[str, ...]
    rows: tuple[dict[str, Any], ...]

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "n": len(self.rows), "columns": list(self.columns),
                "items": [dict(r) for r in self.rows]}


@dataclass(frozen=True)
class ExportReport:
    """What ``export_table`` wrote."""

    table: str
    path: Path
    format: str
    n_rows: int

    def to_dict(self) -> dict[str, Any]:
        return {"table": self.table, "path": str(self.path), "format": self.format,
                "n_rows": self.n_rows}


def _plain(value: Any) -> Any:
    """A DuckDB/pandas cell as a JSON-ready Python value (NaN/NaT/NA become None)."""
    if value is None or value is pd.NaT or value is pd.NA:
        return None
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, datetime | date | pd.Timestamp):
        return value.isoformat()
    return value


def list_items(db: Path | str, kind: str) -> Listing:
    """The ``kind`` rows of ``db`` (module docstring). Raises ``InputError`` for an unknown
    kind or a missing database."""
    if kind not in _LIST_SQL:
        raise InputError(f"unknown list {kind!r}: use one of {', '.join(LIST_KINDS)}")
    with Store(db, read_only=True) as store:
        frame = store.query(_LIST_SQL[kind])
    columns = tuple(str(c) for c in frame.columns)
    rows = tuple({c: _plain(v) for c, v in zip(columns, rec, strict=True)}
                 for rec in frame.itertuples(index=False, name=None))
    return Listing(kind=kind, columns=columns, rows=rows)


def format_listing(listing: Listing, *, max_width: int = 40) -> str:
    """An aligned plain-text table (one header line, one line per row); long cells are cut to
    ``max_width`` characters with an ellipsis, except in the last column (a path, a filter),
    which is shown whole. An empty listing says so in one line."""
    if not listing.rows:
        return f"no {listing.kind} in the database"

    def cell(v: Any, last: bool = False) -> str:
        if v is None:
            text = "-"
        elif isinstance(v, float):
            text = f"{v:.6g}"
        else:
            text = str(v)
        return text if last or len(text) <= max_width else text[:max_width - 3] + "..."

    final = listing.columns[-1]
    table = [list(listing.columns)] + [[cell(r[c], c == final) for c in listing.columns]
                                       for r in listing.rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(listing.columns))]
    return "\n".join("  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)).rstrip()
                     for row in table)


def export_format(out: Path | str) -> str:
    """``parquet`` or ``csv`` from the file's extension; ``InputError`` naming any other."""
    suffix = Path(out).suffix.lower()
    if suffix not in EXPORT_FORMATS:
        shown = suffix or "(none)"
        raise InputError(f"unknown export extension {shown!r}: use .parquet or .csv", out)
    return EXPORT_FORMATS[suffix]


def export_table(db: Path | str, table: str, out: Path | str) -> ExportReport:
    """Copy ``table`` of ``db`` to ``out`` (``.parquet`` or ``.csv`` with a header) by DuckDB
    ``COPY``; the database is opened read-only. Raises ``InputError`` naming an unknown table
    (and listing the known ones) or extension, before anything is written."""
    out = Path(out)
    fmt = export_format(out)
    with Store(db, read_only=True) as store:
        known = [str(t) for t in store.query(
            "SELECT table_name FROM duckdb_tables() WHERE schema_name = 'main' "
            "ORDER BY table_name")["table_name"]]
        if table not in known:
            raise InputError(f"unknown table {table!r}: the database has {', '.join(known)}",
                             db)
        out.parent.mkdir(parents=True, exist_ok=True)
        target = str(out).replace("'", "''")
        options = "FORMAT parquet" if fmt == "parquet" else "FORMAT csv, HEADER true"
        try:
            row = store.fetch_one(f"COPY (SELECT * FROM \"{table}\") TO '{target}' ({options})")
        except duckdb.Error as exc:
            raise InputError(f"cannot export table {table!r}: {exc}", out) from exc
    n_rows = int(row[0]) if row is not None and row[0] is not None else 0
    return ExportReport(table=table, path=out, format=fmt, n_rows=n_rows)
