"""`socialav ingest` end to end: real DuckDB files in tmp_path, the real CLI, real NGSIM data.

Reference numbers: the I-80 pairs' manifest (../shared/data/ngsim/i80-pairs/manifest.csv, feet)
converted at 1 ft = 0.3048 m; the Peachtree file's 19 duplicated keys (its README); the bundled
synthetic raw file's ground truth (datasets/ngsim_synthetic_truth.json, made by
``python -m socialav.pipeline.make_datasets``), mean gaps within 2%.
"""

from __future__ import annotations

import gzip
import json
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from socialav.pipeline import ingest as ingest_module
from socialav.pipeline.cli import app
from socialav.pipeline.errors import InputError
from socialav.pipeline.store import Store
from typer.testing import CliRunner

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT / ".." / "shared" / "data"
PAIRS = SHARED / "ngsim" / "i80-pairs"
PEACHTREE = SHARED / "ngsim" / "peachtree-raw" / "NGSIM.csv"
BUNDLED_RAW = ROOT / "datasets" / "ngsim_synthetic_raw.txt.gz"
BUNDLED_TRUTH = ROOT / "datasets" / "ngsim_synthetic_truth.json"
BUNDLED_DEMOS = ROOT / "datasets" / "sim_demos.csv"
FT = 0.3048

needs_pairs = pytest.mark.skipif(
    not (PAIRS / "manifest.csv").is_file(),
    reason=f"the shared NGSIM data is not present ({PAIRS})",
)
needs_peachtree = pytest.mark.skipif(
    not PEACHTREE.is_file(), reason=f"the shared NGSIM data is not present ({PEACHTREE})"
)


# The real CLI (no fallback: a broken cli.py must fail these tests).
APP = app


def run(*args: str | Path) -> tuple[int, str]:
    result = CliRunner().invoke(APP, ["ingest", *[str(a) for a in args]])
    return result.exit_code, result.stderr


def fingerprint(db: Path) -> dict[str, tuple[int, int]]:
    with Store(db) as store:
        return store.fingerprint()


def raw_lines(n: int) -> list[str]:
    """The first n rows of the bundled synthetic raw file (18 whitespace columns)."""
    with gzip.open(BUNDLED_RAW, "rt") as handle:
        return [next(handle) for _ in range(n)]


@pytest.fixture()
def db(tmp_path: Path) -> Path:
    """A database that already holds one source (the bundled simulator demos)."""
    path = tmp_path / "socialav.duckdb"
    code, err = run(BUNDLED_DEMOS, "--db", path)
    assert code == 0, err
    return path


# -- real data -----------------------------------------------------------------------------


@needs_pairs
def test_i80_pairs_become_120_si_events(tmp_path: Path) -> None:
    db = tmp_path / "pairs.duckdb"
    code, err = run(PAIRS, "--db", db)
    assert code == 0, err
    assert "recognized as ngsim-pairs" in err
    manifest = pd.read_csv(PAIRS / "manifest.csv")
    with Store(db) as store:
        events = store.list_events()
        assert len(events) == 120
        assert events["split"].value_counts().to_dict() == {"train": 100, "test": 20}
        # Events are written in manifest order.
        np.testing.assert_allclose(events["mean_gap_m"], manifest["mean_gap"] * FT, rtol=1e-9)
        np.testing.assert_allclose(events["min_gap_m"], manifest["min_gap"] * FT, rtol=1e-9)
        np.testing.assert_allclose(events["mean_speed_mps"], manifest["mean_speed"] * FT,
                                   rtol=1e-6)
        np.testing.assert_allclose(events["duration_s"], manifest["duration_s"], atol=1e-6)
        assert events["follower_id"].tolist() == manifest["follower"].tolist()
        assert events["leader_id"].tolist() == manifest["leader"].tolist()
        assert events["period"].tolist() == manifest["src"].tolist()
        assert events["driver_id"].isna().all()
        assert store.table_counts()["event_samples"] == int(manifest["n_points"].sum())
        first = store.load_event(int(events["event_id"].iloc[0]))
        pair = pd.read_csv(PAIRS / manifest["path"].iloc[0])
        np.testing.assert_allclose(first.gap_m, pair["spacing"] * FT)
        np.testing.assert_allclose(first.speed_mps, pair["v_follower"] * FT)
        np.testing.assert_allclose(first.lead_speed_mps, pair["v_leader"] * FT)
        # DESIGN.md: without its own speed limit, the max of the leader's speed.
        np.testing.assert_allclose(first.speed_limit_mps, pair["v_leader"].max() * FT)
        train = store.list_events(split="train")
        assert len(train) == 100
        assert len(store.list_events("split = 'test' AND duration_s >= 50")) == 20


@needs_peachtree
def test_peachtree_raw_csv_drops_and_counts_19_duplicate_keys(tmp_path: Path) -> None:
    db = tmp_path / "peachtree.duckdb"
    code, err = run(PEACHTREE, "--db", db, "--min-event-s", "5")
    assert code == 0, err
    assert "recognized as ngsim-raw (data.transportation.gov CSV" in err
    assert "duplicate_key 19" in err
    with Store(db) as store:
        summary = json.loads(store.query("SELECT summary FROM sources")["summary"].iloc[0])
        assert summary["rows_read"] == 5000
        assert summary["duplicate_keys"] == 19
        assert summary["rows_dropped"] == {"duplicate_key": 19}
        traj = store.query("SELECT vehicle_id, frame, location FROM trajectories")
        assert len(traj) == 5000 - 19
        assert not traj.duplicated(["vehicle_id", "frame"]).any()
        assert set(traj["location"]) == {"peachtree"}
        assert summary["events_found"] == len(store.list_events()) > 0


# -- bundled data --------------------------------------------------------------------------


def test_bundled_raw_file_events_match_the_simulation_ground_truth(tmp_path: Path) -> None:
    truth = json.loads(BUNDLED_TRUTH.read_text())
    db = tmp_path / "bundled.duckdb"
    code, err = run(BUNDLED_RAW, "--db", db)
    assert code == 0, err
    assert "recognized as ngsim-raw (original 18-column whitespace .txt)" in err
    with Store(db) as store:
        events = store.list_events().sort_values("follower_id").reset_index(drop=True)
        summary = json.loads(store.query("SELECT summary FROM sources")["summary"].iloc[0])
    expected = pd.DataFrame(truth["events"]).sort_values("follower_id").reset_index(drop=True)
    assert len(events) == truth["n_events"] == len(expected)
    assert events["leader_id"].tolist() == expected["leader_id"].tolist()
    assert events["lane"].tolist() == expected["lane"].tolist()
    np.testing.assert_allclose(events["duration_s"], expected["duration_s"], atol=1e-6)
    np.testing.assert_allclose(events["t_start_s"], expected["t_start_s"], atol=1e-6)
    np.testing.assert_allclose(events["mean_gap_m"], expected["mean_gap_m"], rtol=0.02)
    np.testing.assert_allclose(events["mean_speed_mps"], expected["mean_speed_mps"], rtol=0.02)
    quality = summary["quality"]
    # Differentiated noisy positions are implausible; the smoothed ones are not.
    assert quality["share_abs_accel_gt_4_raw"] > 0.3
    assert quality["share_abs_accel_gt_4_smoothed"] < 0.01
    assert summary["rows_not_in_events"]["not_passenger_car"] > 0


def test_bundled_platoon_is_reproducible_from_the_generator() -> None:
    from socialav.pipeline.make_datasets import SEED, simulate_platoons

    truth = json.loads(BUNDLED_TRUTH.read_text())
    platoon = simulate_platoons(np.random.default_rng(SEED))
    assert platoon.truth["n_rows"] == truth["n_rows"]
    regenerated = pd.DataFrame(platoon.truth["events"])
    np.testing.assert_allclose(regenerated["mean_gap_m"],
                               pd.DataFrame(truth["events"])["mean_gap_m"], rtol=1e-9)


def test_sim_demos_one_event_per_driver_and_run(tmp_path: Path) -> None:
    db = tmp_path / "demos.duckdb"
    code, err = run(BUNDLED_DEMOS, "--db", db)
    assert code == 0, err
    demos = pd.read_csv(BUNDLED_DEMOS, dtype={"driver_id": str, "run_id": str})
    runs = demos.groupby(["driver_id", "run_id"])
    with Store(db) as store:
        events = store.list_events()
        assert len(events) == runs.ngroups
        assert events["follower_id"].isna().all()
        d1 = store.list_events(driver_id="D1")
        assert len(d1) == demos.loc[demos["driver_id"] == "D1", "run_id"].nunique()
        sample = store.load_event(int(d1["event_id"].iloc[0]))
        rows = runs.get_group(("D1", d1["run_id"].iloc[0]))
        np.testing.assert_allclose(sample.gap_m, rows["gap_m"])
        np.testing.assert_allclose(sample.speed_limit_mps, rows["speed_limit_mps"])
        assert len(store.load_events()) == runs.ngroups


def test_sim_demos_without_speed_limit_use_the_leaders_max(tmp_path: Path) -> None:
    demos = pd.read_csv(BUNDLED_DEMOS).drop(columns="speed_limit_mps")
    demos = demos[demos["driver_id"] == "D2"]
    path = tmp_path / "demos.csv"
    demos.to_csv(path, index=False)
    db = tmp_path / "x.duckdb"
    code, err = run(path, "--db", db)
    assert code == 0, err
    with Store(db) as store:
        for ev in store.load_events():
            assert np.all(ev.speed_limit_mps == ev.lead_speed_mps.max())


@pytest.mark.parametrize("compress", ["gz", "zip"])
def test_raw_txt_compressed_parses_like_plain(tmp_path: Path, compress: str) -> None:
    lines = "".join(raw_lines(3000))
    plain = tmp_path / "trajectories-0400-0415.txt"
    plain.write_text(lines)
    packed = tmp_path / f"trajectories-0400-0415.txt.{compress}"
    if compress == "gz":
        packed.write_bytes(gzip.compress(lines.encode()))
    else:
        with zipfile.ZipFile(packed, "w") as archive:
            archive.writestr("trajectories-0400-0415.txt", lines)
    for path, db in ((plain, tmp_path / "a.duckdb"), (packed, tmp_path / "b.duckdb")):
        code, err = run(path, "--db", db)
        assert code == 0, err
    cols = "vehicle_id, frame, position_m, speed_smooth_mps, accel_smooth_mps2"
    with Store(tmp_path / "a.duckdb") as a, Store(tmp_path / "b.duckdb") as b:
        pd.testing.assert_frame_equal(
            a.query(f"SELECT {cols} FROM trajectories ORDER BY 1, 2"),
            b.query(f"SELECT {cols} FROM trajectories ORDER BY 1, 2"),
        )
        assert len(a.list_events()) == len(b.list_events()) > 0


# -- idempotence and atomicity -------------------------------------------------------------


def test_reingest_changes_nothing(db: Path) -> None:
    before = fingerprint(db)
    code, err = run(BUNDLED_DEMOS, "--db", db)
    assert code == 0, err
    assert "unchanged" in err
    assert fingerprint(db) == before


def test_a_bad_file_among_good_ones_fails_mid_parse_and_writes_nothing(
    db: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The bad file passes detection and fails while it is parsed (a truncated row at line
    200), after the good file before it was parsed; the database stays byte-identical."""
    parsed: list[str] = []
    for kind, loader in list(ingest_module._LOADERS.items()):
        def counting(path: Path, _loader: object = loader, **kw: object) -> object:
            out = _loader(path, **kw)  # type: ignore[operator]
            parsed.append(Path(path).name)
            return out
        monkeypatch.setitem(ingest_module._LOADERS, kind, counting)
    bad = _truncated(tmp_path)
    before_bytes = db.read_bytes()
    code, err = run(BUNDLED_RAW, bad, "--db", db)
    assert code == 2, err
    assert "line 200: missing value" in err
    assert parsed == [BUNDLED_RAW.name]  # the good file was parsed before the bad one failed
    assert db.read_bytes() == before_bytes


def test_a_failure_while_writing_rolls_back_the_files_already_written(
    db: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Rollback across files: the first file's rows are in the transaction when the second
    file's write fails; afterwards the database holds neither."""
    real_write = ingest_module._write
    seen_inside: list[int] = []

    def write(store: Store, path: Path, *args: object, **kw: object) -> int:
        if path.name == "second.csv":
            row = store.fetch_one("SELECT count(*) FROM sources WHERE path LIKE '%first.csv'")
            seen_inside.append(int(row[0]) if row else 0)
            raise InputError("rejected while writing", path)
        return real_write(store, path, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(ingest_module, "_write", write)
    demos = pd.read_csv(BUNDLED_DEMOS)
    first, second = tmp_path / "first.csv", tmp_path / "second.csv"
    demos[demos["driver_id"] == "D1"].to_csv(first, index=False)
    demos[demos["driver_id"] == "D2"].to_csv(second, index=False)
    before = fingerprint(db)
    code, err = run(first, second, "--db", db)
    assert code == 2, err
    assert seen_inside == [1]  # the first file was written inside the transaction
    assert fingerprint(db) == before
    with Store(db) as store:
        assert store.fetch_one("SELECT count(*) FROM sources WHERE path LIKE '%first.csv'") \
            == (0,)


def _truncated(tmp: Path) -> Path:
    path = tmp / "truncated.txt"
    lines = raw_lines(200)
    path.write_text("".join(lines[:-1]) + " ".join(lines[-1].split()[:9]) + "\n")
    return path


def _non_numeric(tmp: Path) -> Path:
    path = tmp / "nonnumeric.txt"
    lines = raw_lines(200)
    fields = lines[57].split()
    fields[5] = "12x.5"
    lines[57] = "   ".join(fields) + "\n"
    path.write_text("".join(lines))
    return path


def _missing_column(tmp: Path) -> Path:
    path = tmp / "missing.csv"
    pd.read_csv(BUNDLED_DEMOS, nrows=50).drop(columns="gap_m").to_csv(path, index=False)
    return path


def _raw_csv_missing_column(tmp: Path) -> Path:
    path = tmp / "raw-missing.csv"
    frame = pd.DataFrame([line.split() for line in raw_lines(20)],
                         columns=[f"c{i}" for i in range(18)])
    frame.columns = ["Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X",
                     "Local_Y", "Global_X", "Global_Y", "v_length", "v_Width", "v_Class",
                     "v_Vel", "v_Acc", "Lane_ID", "Preceding", "Following", "Space_Headway",
                     "Time_Headway"]
    frame.drop(columns="Local_Y").assign(Location="i-80").to_csv(path, index=False)
    return path


def _empty(tmp: Path) -> Path:
    path = tmp / "empty.txt"
    path.write_text("")
    return path


def _corrupt_gz(tmp: Path) -> Path:
    path = tmp / "corrupt.txt.gz"
    data = gzip.compress("".join(raw_lines(500)).encode())
    path.write_bytes(data[: len(data) // 2])
    return path


def _negative_speed(tmp: Path) -> Path:
    path = tmp / "negative.csv"
    frame = pd.read_csv(BUNDLED_DEMOS, nrows=100)
    frame.loc[42, "speed_mps"] = -1.5
    frame.to_csv(path, index=False)
    return path


def _nonexistent(tmp: Path) -> Path:
    return tmp / "does-not-exist.txt"


@pytest.mark.parametrize(
    ("make", "problem"),
    [
        (_truncated, "line 200: missing value"),
        (_non_numeric, "line 58: non-numeric value '12x.5' in column Local_Y"),
        (_missing_column, "missing required column(s): gap_m"),
        (_raw_csv_missing_column, "missing required column(s): Local_Y"),
        (_empty, "file is empty"),
        (_corrupt_gz, "corrupt or truncated compressed file"),
        (_negative_speed, "line 44: negative speed -1.5 in column speed_mps"),
        (_nonexistent, "no such file or directory"),
    ],
    ids=["truncated", "non-numeric", "missing-column", "raw-csv-missing-column", "empty",
         "corrupt-gz", "negative-speed", "nonexistent"],
)
def test_bad_input_is_a_clear_error_and_leaves_the_db_as_it_was(
    db: Path, tmp_path: Path, make: object, problem: str
) -> None:
    assert callable(make)
    path: Path = make(tmp_path)
    before = fingerprint(db)
    code, err = run(path, "--db", db)
    assert code == 2
    assert err.startswith(f"error: {path}: "), err
    assert problem in err
    assert "Traceback" not in err
    assert fingerprint(db) == before
