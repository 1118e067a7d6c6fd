"""A filter-and-sort over a failure index's objects table of about a million rows (the budget:
at most 50 ms p50, docs/failures.md): 10,000 frames of 25 objects under 4 variants, written as
the index writes them (one Parquet file per variant and log, 50 logs), then queried through
``FailureIndex`` as the Failures tab will: one class, band and variant, the missed ones, worst
first, the first 50.

The rows are drawn at random in the index's schema (the values do not matter to the engine's
time, the row count and the columns do); building a real index of 10,000 frames is the build
benchmark's job.

usage: python bench/failure_query.py [--rows-per-file N] [--rounds R] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from model.failure_index import FORMAT, TABLES, VERSION, FailureIndex

VARIANTS = ("none", "feat", "feat,loc", "feat,loc,query")
LOGS = 50
QUERY = (
    "variant = ? AND class = ? AND band = ?",
    ["feat,loc,query", "human", "30-40"],
)


def synthetic_objects(rng, variant: str, log: str, frames: int, per_frame: int) -> pa.Table:
    n = frames * per_frame
    distance = rng.uniform(0, 50, n)
    band = np.array(["0-20", "20-30", "30-40", "40-50"])[np.minimum(np.searchsorted([20, 30, 40], distance), 3)]
    found = rng.random(n) < 0.7
    return pa.table({
        "variant": pa.array([variant] * n), "log": pa.array([log] * n),
        "frame": np.repeat(np.arange(frames), per_frame), "row": np.tile(np.arange(per_frame), frames),
        "class": np.where(rng.random(n) < 0.3, "human", "vehicle"), "distance": distance, "band": band,
        "in_range": np.ones(n, bool), "cameras": pa.array(["CAM_FRONT"] * n), "found_iou": found,
        "found_4m": found | (rng.random(n) < 0.5), "prediction": np.where(found, 0, -1),
        "prediction_score": np.where(found, rng.random(n), np.nan), "query": rng.integers(-1, 720, n),
        "nearest_query": rng.integers(-1, 720, n), "nearest_distance": rng.exponential(2, n),
        "error_along_m": rng.normal(0, 1, n), "error_across_m": rng.exponential(0.3, n),
        "size_error_m": rng.exponential(0.2, n), "yaw_error_rad": rng.uniform(0, 3, n), "best_score_4m": rng.random(n),
    })  # fmt: skip


def write_index(root: Path, rows_per_file: int) -> int:
    rng = np.random.default_rng(0)
    total = 0
    frames = max(1, rows_per_file // 25)
    for v, variant in enumerate(VARIANTS):
        for k in range(LOGS):
            log = f"log-{k:03d}"
            for table in TABLES:
                folder = root / table / f"v{v}"
                folder.mkdir(parents=True, exist_ok=True)
                if table == "objects":
                    data = synthetic_objects(rng, variant, log, frames, 25)
                    total += data.num_rows
                else:  # the other views only need to exist for the open
                    data = pa.table({"variant": [variant], "log": [log], "frame": [0], "row": [0]})
                pq.write_table(data, folder / f"{log}.parquet")
    logs = [{"name": f"log-{k:03d}", "file": f"log-{k:03d}", "manifest_sha256": ""} for k in range(LOGS)]
    (root / "index.json").write_text(json.dumps({"format": FORMAT, "version": VERSION, "logs": logs, "variants": []}))
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows-per-file", type=int, default=5000, help="objects per variant and log (default 5000)")
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "index"
        start = time.perf_counter()
        rows = write_index(root, a.rows_per_file)
        written = time.perf_counter() - start
        index = FailureIndex.open(root)
        index.worst_objects(*QUERY)  # the first query reads the files' metadata
        times = []
        for _ in range(a.rounds):
            t0 = time.perf_counter()
            found = index.worst_objects(*QUERY)
            times.append(1000 * (time.perf_counter() - t0))
    p50, p90 = statistics.median(times), sorted(times)[int(0.9 * (len(times) - 1))]
    print(f"objects table: {rows:,} rows in {len(VARIANTS) * LOGS} files (written in {written:.1f} s)")
    print(f"filter (variant, class, band, missed) and sort, first {len(found)}: p50 {p50:.1f} ms, p90 {p90:.1f} ms")
    print(f"budget: 50 ms p50 -> {'yes' if p50 <= 50 else 'no'}")
    if a.json:
        Path(a.json).write_text(json.dumps({"rows": rows, "query_p50_ms": p50, "query_p90_ms": p90}, indent=1))


if __name__ == "__main__":
    main()
