"""Schema migrations: how a database of an older schema version becomes the current one.

A :class:`Migration` takes a database from version k to k + 1: SQL statements run in order,
then an optional function for what SQL alone cannot say. :data:`MIGRATIONS` lists them in
order; the last one ends at ``SCHEMA_VERSION``. A writing :class:`~.database.Database` that
opens an older database applies the chain from its version in ONE transaction together with
the new ``schema_meta`` version, so a migration that fails anywhere leaves the database as it
was. A read-only open of an older database raises an ``InputError`` that says what to run
(``socialav migrate --db PATH``, or any writing command).

Adding a migration: change ``schema.TABLES`` (what a new database gets), raise
``SCHEMA_VERSION`` by one, and append the ``Migration`` from the previous version here (what an
existing database gets). Its test opens the committed fixture of the previous version
(tests/pipeline/data/) and checks the migrated database against a new one.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import duckdb

from ..errors import InputError
from .schema import SCHEMA_VERSION, TABLES


@dataclass(frozen=True)
class Migration:
    """One step of the schema, from ``from_version`` to ``from_version + 1``.

    Parameters
    ----------
    from_version
        The schema version this migration starts from.
    description
        What changes, in a line (shown by ``socialav migrate``).
    statements
        SQL statements run in order (``ALTER TABLE ...``, ``CREATE TABLE ...``, ``UPDATE``).
    apply
        Optional: run after the statements on the same connection, inside the transaction.
    """

    from_version: int
    description: str
    statements: tuple[str, ...] = ()
    apply: Callable[[duckdb.DuckDBPyConnection], None] | None = None

    def __post_init__(self) -> None:
        if self.from_version < 1:
            raise ValueError(f"Migration.from_version must be >= 1, got {self.from_version}")
        if not self.statements and self.apply is None:
            raise ValueError(f"migration from version {self.from_version} does nothing: give "
                             "statements or apply")

    @property
    def to_version(self) -> int:
        return self.from_version + 1

    def run(self, con: duckdb.DuckDBPyConnection) -> None:
        """Apply this step on ``con`` (the caller holds the transaction)."""
        for sql in self.statements:
            con.execute(sql).fetchall()
        if self.apply is not None:
            self.apply(con)


# Version 3: the AV's controller of each run, the studies' per-run figures and
# settings, and the per-vehicle safety, comfort and energy metrics. Runs stored before it were
# all Stackelberg runs; their new metrics stay null (not computed then: re-run them).
TO_V3 = Migration(
    from_version=2,
    description="runs: av_controller, metric_settings, perturbation and string stability; "
                "run_metrics: safety, comfort and energy metrics",
    statements=(
        "ALTER TABLE runs ADD COLUMN av_controller VARCHAR NOT NULL DEFAULT 'stackelberg'",
        "ALTER TABLE runs ADD COLUMN metric_settings JSON",
        "ALTER TABLE runs ADD COLUMN perturbation_start_s DOUBLE",
        "ALTER TABLE runs ADD COLUMN string_amplification DOUBLE",
        "ALTER TABLE runs ADD COLUMN string_amplification_peak DOUBLE",
        "ALTER TABLE runs ADD COLUMN string_amplification_by_vehicle JSON",
        *(f"ALTER TABLE run_metrics ADD COLUMN {name} DOUBLE" for name in (
            "min_ttc_s", "tet_s", "tit_s2", "max_drac_mps2", "rms_accel_mps2",
            "rms_jerk_mps3", "fuel_ml", "fuel_l_per_100km")),
    ))

# Version 4: a position along the road in run_steps, for the trajectories of SUMO runs (a
# time-space diagram); evaluate's runs leave it null (their positions follow from the gaps).
TO_V4 = Migration(
    from_version=3,
    description="run_steps: position_m (SUMO runs' trajectories)",
    statements=("ALTER TABLE run_steps ADD COLUMN position_m DOUBLE",))

# Every migration of the library, oldest first (version 2 is the first schema that databases
# are migrated from).
MIGRATIONS: tuple[Migration, ...] = (TO_V3, TO_V4)


@dataclass(frozen=True)
class Schema:
    """A schema version, the tables a new database of it gets, and the migrations to it.

    ``migrations`` are consecutive and end at ``version`` (a ``ValueError`` otherwise).
    """

    version: int
    tables: Mapping[str, str]
    migrations: tuple[Migration, ...] = ()

    def __post_init__(self) -> None:
        if "schema_meta" not in self.tables:
            raise ValueError("a Schema needs the schema_meta table")
        for a, b in zip(self.migrations, self.migrations[1:], strict=False):
            if b.from_version != a.to_version:
                raise ValueError(f"migrations are not consecutive: {a.from_version} -> "
                                 f"{a.to_version}, then from {b.from_version}")
        if self.migrations and self.migrations[-1].to_version != self.version:
            raise ValueError(f"the last migration ends at version "
                             f"{self.migrations[-1].to_version}, the schema is {self.version}")

    @property
    def oldest_migratable(self) -> int:
        """The oldest version this schema migrates from (its own version without any)."""
        return self.migrations[0].from_version if self.migrations else self.version

    def chain_from(self, version: int) -> tuple[Migration, ...] | None:
        """The migrations from ``version`` to this one in order, or None where there is no
        path (a version older than :attr:`oldest_migratable`, or newer than this one)."""
        if version == self.version:
            return ()
        if not self.oldest_migratable <= version < self.version:
            return None
        return tuple(m for m in self.migrations if m.from_version >= version)


CURRENT_SCHEMA = Schema(version=SCHEMA_VERSION, tables=TABLES, migrations=MIGRATIONS)


def parse_version(found: str | None) -> int | None:
    """A ``schema_meta`` version as an integer (None for a missing or non-integer one)."""
    try:
        return int(found) if found is not None else None
    except ValueError:
        return None


def refusal(found: str | None, schema: Schema) -> str | None:
    """Why a database of version ``found`` is never written by this schema, or None when it
    is this version or one it migrates from."""
    version = parse_version(found)
    if version is not None and schema.chain_from(version) is not None:
        return None
    head = (f"database schema version {found}, this socialav expects {schema.version}; "
            "refusing to write to it")
    if version is not None and version > schema.version:
        return head + " (it was written by a newer socialav: upgrade socialav)"
    if version is not None:
        return (head + f" (socialav migrates databases of version {schema.oldest_migratable} "
                "and later; ingest into a new --db)")
    return head


def needs_migration(found: str | None, schema: Schema, path: Path) -> str:
    """The message of a read-only open of a database that a writing open would migrate."""
    return (f"database schema version {found} is older than this socialav's "
            f"{schema.version}; run `socialav migrate --db {path}` (or any writing command) "
            "to migrate it, then try again")


def apply_migrations(con: duckdb.DuckDBPyConnection, chain: tuple[Migration, ...],
                     path: Path) -> None:
    """Run ``chain`` on ``con`` in order and record the new version in ``schema_meta``.

    The caller holds the transaction, so a failure leaves the database as it was.

    Raises
    ------
    InputError
        Naming the migration that failed and why.
    """
    for m in chain:
        try:
            m.run(con)
        except Exception as exc:
            raise InputError(
                f"migrating the database from schema version {m.from_version} to "
                f"{m.to_version} ({m.description}) failed: {exc}; the database is unchanged",
                path) from exc
    if chain:
        con.execute("UPDATE schema_meta SET value = ? WHERE key = 'schema_version'",
                    [str(chain[-1].to_version)]).fetchall()
