"""The DuckDB store: one file (default ``socialav.duckdb``) holding every table of DESIGN.md.

The store owns the SQL: the rest of the pipeline calls its methods and gets named records
(:class:`FitRow`, :class:`SweepRow`, :class:`SourceRow`) or frames with named columns. Each
command runs its writes inside :meth:`Store.transaction`, so a failed command leaves the
database exactly as it was. Everything in the store is SI.

Modules, one concern each:

- ``schema``: the tables (``TABLES``) and ``SCHEMA_VERSION``;
- ``migrations``: the migrations from older schema versions, applied in one transaction;
- ``database``: opening (guarded: only empty or socialav databases are written), version
  checks, migration on a writing open, transactions, generic helpers;
- ``sources``: ingested files and their trajectories;
- ``events``: car-following events and their samples;
- ``filters``: event filters given by users, checked and run on a sandboxed connection;
- ``fits``: IRL fits;
- ``sweeps``: one row per ``evaluate``;
- ``runs``: closed-loop runs, their metrics and per-step traces;
- ``listing``: the ``list`` views and table export;
- ``locate``: which database a reading command opens without ``--db``.
"""

from __future__ import annotations

from .database import Database, MigrationReport, json_object, migrate_database
from .events import EventQueries, EventSourceRow, source_kind_filter
from .filters import check_filter, select_event_ids
from .fits import FitQueries, FitRow
from .listing import EXPORT_FORMATS, LIST_KINDS, ListingQueries
from .locate import DB_ENV, find_database
from .migrations import CURRENT_SCHEMA, MIGRATIONS, Migration, Schema
from .runs import RunQueries, StoredRun, steps_frame, store_runs
from .schema import DEFAULT_DB, SCHEMA_VERSION, TABLES
from .sources import SourceQueries, SourceRow
from .sumo_runs import SumoRunQueries
from .sweeps import SweepQueries, SweepRow


class Store(SourceQueries, EventQueries, FitQueries, SweepQueries, RunQueries, ListingQueries,
            SumoRunQueries):
    """A socialav database: :class:`Database` (opening, transactions) with the reads and
    writes of each group of tables.

    ``Store(path)`` opens (creating if needed, migrating an older schema) the file; use it as a
    context manager or call :meth:`close`. ``read_only=True`` opens an existing, current file
    without writing.
    """


__all__ = [
    "CURRENT_SCHEMA", "DB_ENV", "DEFAULT_DB", "EXPORT_FORMATS", "LIST_KINDS", "MIGRATIONS",
    "SCHEMA_VERSION", "TABLES", "Database", "EventSourceRow", "FitRow", "Migration",
    "MigrationReport", "Schema", "SourceRow", "Store", "StoredRun", "SweepRow",
    "check_filter", "find_database", "json_object", "migrate_database", "select_event_ids",
    "source_kind_filter", "steps_frame", "store_runs",
]
