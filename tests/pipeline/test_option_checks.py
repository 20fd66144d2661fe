"""Issue 26, problems 3, 4, 5, 7 and 9: options are checked before anything is stored, and
every user error is one stderr line with the right exit code.

Each case runs the real CLI on real DuckDB files; a refused command leaves the database
byte-identical (or makes none).
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import typer
from socialav.pipeline.cli import app
from socialav.pipeline.cmd_common import user_errors
from socialav.pipeline.options import (
    INT32_MAX,
    MAX_WORKERS_PER_CORE,
    check_workers,
    core_count,
)
from socialav.pipeline.store import Store
from typer.testing import CliRunner

ROOT = Path(__file__).resolve().parents[2]
BUNDLED_DEMOS = ROOT / "datasets" / "sim_demos.csv"


def cli(*args: str | Path) -> tuple[int, str, str]:
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


def one_line(err: str, *words: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture()
def db(tmp_path: Path) -> Path:
    path = tmp_path / "s.duckdb"
    code, _, err = cli("ingest", BUNDLED_DEMOS, "--db", path)
    assert code == 0, err
    return path


def test_memory_database_is_refused(tmp_path: Path) -> None:
    for args in (["ingest", BUNDLED_DEMOS], ["evaluate", "--svo", "0", "--max-steps", "5",
                                             "--no-record"], ["fit-irl"]):
        code, _, err = cli(*args, "--db", ":memory:")
        assert code == 2, err
        one_line(err, ":memory:", "nothing would be saved")


def test_workers_are_capped_at_a_multiple_of_the_cores(db: Path) -> None:
    before = digest(db)
    cap = MAX_WORKERS_PER_CORE * core_count()
    t0 = time.perf_counter()
    code, _, err = cli("evaluate", "--db", db, "--svo", "0", "--max-steps", "5", "--no-record",
                       "--workers", str(cap + 1))
    assert code == 2 and time.perf_counter() - t0 < 10.0
    one_line(err, "--workers", str(cap))
    for command in (["fit-irl"], ["validate", "--fit", "x", "--events", "true"]):
        code, _, err = cli(*command, "--db", db, "--workers", "1000")
        assert code == 2
        one_line(err, "--workers")
    assert digest(db) == before
    assert check_workers(0) == check_workers(None) == core_count()
    assert check_workers(cap) == cap


def test_max_steps_past_int32_is_refused_before_a_sweep(db: Path) -> None:
    before = digest(db)
    code, _, err = cli("evaluate", "--db", db, "--svo", "0", "--no-record", "--max-steps",
                       str(INT32_MAX + 1))
    assert code == 2
    one_line(err, "--max-steps", "2,147,483,647")
    assert digest(db) == before


def test_a_usage_error_is_one_line(db: Path) -> None:
    for args in (["evaluate", "--max-steps", "1e12"], ["evaluate", "--no-such-option"],
                 ["fit-irl", "--workers", "many"]):
        code, _, err = cli(*args, "--db", db)
        assert code == 2, err
        one_line(err, "error:", "--help")


def test_ray_engine_without_ray_stores_no_sweep(db: Path) -> None:
    before = digest(db)
    block_ray = ("import sys; sys.modules['ray'] = None; "
                 "from socialav.pipeline.cli import main; main()")
    result = subprocess.run([sys.executable, "-c", block_ray, "evaluate", "--db", str(db),
                             "--engine", "ray", "--svo", "0", "--max-steps", "5",
                             "--no-record"], capture_output=True, text=True, timeout=120,
                            check=False)
    assert result.returncode == 2, result.stderr
    one_line(result.stderr, "--engine ray", "not installed")
    assert digest(db) == before
    with Store(db, read_only=True) as store:
        assert store.newest_sweep() is None


def test_a_csv_given_as_db_is_named(db: Path) -> None:
    for command in (["list", "fits"], ["fit-irl"], ["evaluate", "--svo", "0", "--no-record"]):
        code, _, err = cli(*command, "--db", BUNDLED_DEMOS)
        assert code == 2
        one_line(err, str(BUNDLED_DEMOS), "not a DuckDB database file")


def test_a_path_with_a_newline_stays_on_one_line(db: Path, tmp_path: Path) -> None:
    odd = tmp_path / "pv\nprofile.csv"
    code, _, err = cli("evaluate", "--db", db, "--pv-csv", odd, "--svo", "0", "--no-record")
    assert code == 2
    one_line(err, "pv\\nprofile.csv")
    code, _, err = cli("evaluate", "--db", tmp_path / "a\nb.duckdb", "--svo", "0",
                       "--no-record")
    assert code == 2
    one_line(err, "newline")


def test_numeric_warnings_are_one_line() -> None:
    small = typer.Typer()

    @small.command()
    def noisy() -> None:
        with user_errors(), warnings.catch_warnings():
            warnings.simplefilter("always", RuntimeWarning)
            big = np.array([1e300])
            _ = big * big
            _ = np.array([0.0]) / np.array([0.0])
            _ = np.log(np.array([-1.0]))

    result = CliRunner().invoke(small, [])
    assert result.exit_code == 0
    one_line(result.stderr, "warning: 3 numeric warnings", "overflow")


def test_the_short_run_table_prints_without_figures(db: Path) -> None:
    code, out, err = cli("evaluate", "--db", db, "--svo", "0", "--max-steps", "3",
                         "--no-record", "--workers", "1")
    assert code == 0, err
    assert "scenario commute" in out


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_folder_is_found_before_the_work(db: Path, tmp_path: Path) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    copy = folder / "s.duckdb"
    copy.write_bytes(db.read_bytes())
    folder.chmod(0o555)
    try:
        t0 = time.perf_counter()
        code, _, err = cli("fit-irl", "--db", copy)
        assert code == 2 and time.perf_counter() - t0 < 10.0
        one_line(err, "not writable")
        code, _, err = cli("report", "--db", db, "--out", folder / "report")
        assert code == 2
        one_line(err, "--out", "not writable")
    finally:
        folder.chmod(0o755)


def _sigint_as_in_a_terminal() -> None:
    """The child's SIGINT at its default action, as under a terminal: a test run started in
    the background by a non-interactive shell ignores SIGINT (SigIgn 0x6: SIGINT and SIGQUIT),
    Python keeps an ignored SIGINT ignored, and the child would inherit that."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_during_a_duckdb_query_exits_130(db: Path) -> None:
    slow = ("(SELECT sum(a.k * b.k * c.k) FROM event_samples a, event_samples b, "
            "event_samples c) > 0")  # 10^12 rows: minutes
    proc = subprocess.Popen([sys.executable, "-c",
                             "from socialav.pipeline.cli import main; main()", "fit-irl",
                             "--db", str(db), "--events", slow],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_sigint_as_in_a_terminal)
    try:
        time.sleep(6.0)  # imports (about 2 s), then the query
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        # a query that outlived the signal would run its 10^12 rows for minutes beside the
        # rest of the suite
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    one_line(err, "interrupted")


def test_sigterm_is_handled_like_ctrl_c(db: Path) -> None:
    before = digest(db)
    proc = subprocess.Popen([sys.executable, "-c",
                             "from socialav.pipeline.launch import main; main()", "evaluate",
                             "--db", str(db), "--svo", "0,pi/12,pi/6,pi/4",
                             "--no-record", "--workers", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    # mid-sweep: after its first progress line (a fixed sleep outlived a whole fast run)
    first = proc.stderr.readline()
    assert first.startswith("evaluate:") and proc.poll() is None, first
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    _, rest = proc.communicate(timeout=60)
    err = first + rest
    assert proc.returncode == 143, err
    lines = [line for line in err.splitlines()
             if line.strip() and not line.startswith("evaluate:")]  # progress lines
    assert lines == ["terminated (SIGTERM)"], err
    with Store(db, read_only=True) as store:
        sweeps = store.newest_sweep_ids(10)
    assert len(sweeps) <= 1 and (sweeps or digest(db) == before)


def test_sigterm_during_start_up_is_one_line_and_143(tmp_path: Path) -> None:
    """The console script's start-up (importing the commands takes 1-3 s): a SIGTERM there
    met the default action (exit -15, no line) before pipeline.launch set a handler first."""
    proc = subprocess.Popen([sys.executable, "-c",
                             "from socialav.pipeline.launch import main; main()", "list",
                             "fits", "--db", str(tmp_path / "none.duckdb")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(0.3)
    assert proc.poll() is None
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err.strip().splitlines() == ["terminated (SIGTERM) during start-up"], err
