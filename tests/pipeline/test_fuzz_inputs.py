"""Fuzz the real CLI with mutated real inputs (issue 13), small enough for CI (about 20 s).

The cases are bench/fuzz.py's (seeds: the bundled raw file and demo CSV, the shared I-80
pairs and manifest, a PV CSV; mutations: truncation, byte flips, dropped / renamed / swapped
columns, NaN/inf/huge values, wrong types, other encodings, rows, archives with corrupt or
extra members). For every case: exit 0 or 2, no traceback, one stderr line on exit 2, and on
exit 2 the database file byte-identical. ``python -m bench.fuzz --cases 500`` runs many more.
"""

from __future__ import annotations

import importlib.util
import shutil
import sys
from collections import Counter
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[2]


def _load_bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("socialav_bench_fuzz", ROOT / "bench" / "fuzz.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


fuzz = _load_bench()
SEEDS = fuzz.seed_texts()
KINDS = tuple(k for k in fuzz.KINDS if k in SEEDS)


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("fuzz")
    return folder, fuzz.base_database(folder)


def _check(outcome: Any) -> None:
    assert outcome.outcome in ("ok", "refused"), (outcome.case, outcome.outcome, outcome.stderr)


def test_every_mutation_of_every_input_exits_0_or_2_and_never_changes_the_db_on_2(
    work: tuple[Path, Path]
) -> None:
    folder, base = work
    outcomes: Counter[str] = Counter()
    n = 0
    for kind in KINDS:
        for mutation in fuzz.ALL_MUTATIONS:
            if kind == "pairs" and mutation == "archive":
                continue
            result = fuzz.run_case(fuzz.Case(kind, mutation, seed=13), SEEDS, base, folder)
            _check(result)
            outcomes[result.outcome] += 1
            n += 1
    assert n >= 3 * len(fuzz.MUTATIONS)  # the matrix really ran
    # Both outcomes occur: mutations that are harmless load, the others are refused.
    assert outcomes["ok"] >= 3 and outcomes["refused"] >= 10, outcomes


def test_unmutated_seeds_load(work: tuple[Path, Path], tmp_path: Path) -> None:
    """The fuzz seeds themselves are valid input (so a refusal is the mutation's doing)."""
    from socialav.pipeline.cli import app
    from socialav.pipeline.scenarios import read_profile_csv
    from typer.testing import CliRunner

    _, base = work
    db = tmp_path / "db.duckdb"
    shutil.copyfile(base, db)
    loaded = 0
    for kind in KINDS:
        folder = tmp_path / kind
        for rel, data in SEEDS[kind].items():
            (folder / rel).parent.mkdir(parents=True, exist_ok=True)
            (folder / rel).write_bytes(data)
        if kind == "pv":
            assert len(read_profile_csv(folder / "pv.csv")) == 80
        else:
            target = folder if kind == "pairs" else folder / next(iter(SEEDS[kind]))
            res = CliRunner().invoke(app, ["ingest", str(target), "--db", str(db)])
            assert res.exit_code == 0, res.stderr
        loaded += 1
    assert loaded == len(KINDS) >= 3


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(KINDS), mutation=st.sampled_from(fuzz.ALL_MUTATIONS),
       seed=st.integers(0, 2**31 - 1))
def test_fuzz_cli_contract(work: tuple[Path, Path], kind: str, mutation: str, seed: int) -> None:
    folder, base = work
    _check(fuzz.run_case(fuzz.Case(kind, mutation, seed), SEEDS, base, folder))
