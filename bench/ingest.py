"""Bench (issue 4): ingest a 1,000,000-row raw 18-column NGSIM file into a fresh DuckDB.

Run: ``.venv/bin/python bench/ingest.py [--rows 1000000] [--repeats 3]``. The file is made by
the bundled-data simulator (platoons of IDM vehicles, noisy positions) in a temp dir; each
ingest runs in its own child process into a new database, so the peak RSS reported is that of
one ingest (target: <= 15 s wall, <= 2 GB peak).
"""

from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd


def make_file(path: Path, rows: int) -> int:
    from socialav.pipeline.make_datasets import raw_text, simulate_platoons

    rng = np.random.default_rng(7)
    parts: list[pd.DataFrame] = []
    total, offset = 0, 0
    while total < rows:
        part = simulate_platoons(rng, n_lanes=8, vehicles_per_lane=60, duration_s=420.0).rows
        for col in ("Vehicle_ID", "Preceding", "Following"):
            part.loc[part[col] > 0, col] += offset
        offset = int(part["Vehicle_ID"].max())
        parts.append(part)
        total += len(part)
    frame = pd.concat(parts, ignore_index=True)
    frame = frame.iloc[:rows]
    path.write_bytes(raw_text(frame))
    return len(frame)


def child(path: str, db: str) -> None:
    from socialav.pipeline.ingest import ingest

    t0 = time.perf_counter()
    report = ingest([Path(path)], db=db)
    elapsed = time.perf_counter() - t0
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    sys.stdout.write(f"{elapsed:.4f} {peak_kb} {report.n_events}\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--rows", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--child", nargs=2, metavar=("FILE", "DB"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(*args.child)
        return
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "bench-trajectories.txt"
        t0 = time.perf_counter()
        n = make_file(raw, args.rows)
        sys.stdout.write(
            f"generated {n} rows x 18 columns ({raw.stat().st_size / 1e6:.0f} MB) in "
            f"{time.perf_counter() - t0:.1f} s\n"
        )
        walls: list[float] = []
        peaks: list[float] = []
        for i in range(args.repeats):
            db = Path(tmp) / f"bench-{i}.duckdb"
            out = subprocess.run(
                [sys.executable, __file__, "--child", str(raw), str(db)],
                check=True, capture_output=True, text=True,
            ).stdout.split()
            walls.append(float(out[0]))
            peaks.append(int(out[1]) / 1024)
            sys.stdout.write(
                f"  run {i + 1}: {walls[-1]:.2f} s, peak RSS {peaks[-1]:.0f} MiB, "
                f"{out[2]} events, db {db.stat().st_size / 1e6:.0f} MB\n"
            )
        sys.stdout.write(
            f"ingest of {n} raw rows: median wall {statistics.median(walls):.2f} s "
            f"(target <= 15 s), peak RSS {max(peaks):.0f} MiB (target <= 2048 MiB)\n"
        )


if __name__ == "__main__":
    main()
