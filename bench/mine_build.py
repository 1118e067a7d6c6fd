"""Building a failure index at scale: synthetic logs of the test preset (default 50 of 200
frames, 10,000 frames) under the shipped decoders, indexed in worker processes, as many logs as
fit in the time budget (default 30 minutes of building on this machine), then a filter-and-sort
on the real objects table.

The logs are generated a few at a time, just before they are indexed, and kept under ``--work``
(a second run reuses them; generating them is not counted as building). Each round adds logs to
the same index with ``reuse``, as ``priorlens mine`` does when run again: only the new logs are
computed. It prints frames per second of building, the peak RSS of the main process and of the
largest worker, and the RSS after each round (flat when memory is bounded).

usage: python bench/mine_build.py [--logs 50] [--frames 200] [--minutes 30] [--workers 2]
                                  [--variants none feat feat,loc feat,loc,query] [--work DIR] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from bench.common import rss_mb  # noqa: E402
from model.data.log import read_log  # noqa: E402
from model.detector.variants import PAPER_VARIANTS  # noqa: E402
from model.detector.zoo import SHIPPED  # noqa: E402
from model.failure_index import DetectorSpec, FailureIndex, build_index  # noqa: E402

#: The first synthetic log of the benchmark within the test preset (clear of the shipped samples).
FIRST_SEED = 100


def synthesize(work: Path, first: int, count: int, frames: int, workers: int) -> list[Path]:
    """Logs ``first`` .. ``first + count - 1`` of the benchmark under ``work``/logs, made where
    missing, ``workers`` at a time (one process each)."""
    out = work / "logs"
    wanted = [out / f"bench-{first + k:03d}" for k in range(count)]
    missing = [k for k, p in enumerate(wanted) if not (p / "manifest.json").is_file()]
    for start in range(0, len(missing), workers):
        running = []
        for k in missing[start : start + workers]:
            scratch = work / f"synth-{first + k:03d}"
            command = [sys.executable, "-m", "inspector.cli", "synth", "--preset", "test", "--logs", "1"]
            command += ["--frames", str(frames), "--seed", str(FIRST_SEED + first + k), "--out", str(scratch)]
            command += ["--no-dense", "--no-lidar", "--workers", "1"]
            running.append(
                (k, scratch, subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
            )
        for k, scratch, process in running:
            _, err = process.communicate()
            if process.returncode:
                raise SystemExit(f"synth of log {first + k} failed: {err.decode()[-500:]}")
            made = next(p for p in scratch.iterdir() if not p.name.startswith("."))
            wanted[k].parent.mkdir(parents=True, exist_ok=True)
            made.rename(wanted[k])
            scratch.rmdir()
    return wanted


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logs", type=int, default=50)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--minutes", type=float, default=30.0, help="building time budget (default 30)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--variants", nargs="+", default=list(PAPER_VARIANTS), help="e.g. none feat,loc,query")
    ap.add_argument("--work", default=str(REPO / "build" / "bench-mine"), help="logs and index (kept)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    work = Path(a.work)
    index_dir = work / "index"
    shipped = REPO / SHIPPED
    specs = {v: DetectorSpec("decoder", str(shipped), v, str(shipped / "backbone")) for v in a.variants}
    paths: list[Path] = []
    built_s, rounds, rss_rounds, worker_peak = 0.0, 0, [], 0.0
    first_manifest = True
    while len(paths) < a.logs and built_s < 60 * a.minutes:
        count = min(a.workers, a.logs - len(paths))
        paths += synthesize(work, len(paths), count, a.frames, a.workers)
        logs = [read_log(p) for p in paths]
        start = time.perf_counter()
        reuse = index_dir if not first_manifest else None  # the first round starts a fresh index
        done = build_index(logs, specs, index_dir, workers=a.workers, reuse=reuse)
        built_s += time.perf_counter() - start
        worker_peak = max(worker_peak, done["worker_peak_rss_mb"] or 0.0)
        first_manifest = False
        rounds += 1
        rss_rounds.append(round(rss_mb(), 1))
        frames = sum(len(log) for log in logs)
        print(
            f"round {rounds}: {len(logs)} logs, {frames} frames indexed, {built_s:.0f} s building "
            f"({done['computed']} (variant, log) files computed, {done['reused']} kept), RSS {rss_rounds[-1]:.0f} MB",
            flush=True,
        )
    frames = sum(len(read_log(p)) for p in paths)
    main_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    index = FailureIndex.open(index_dir)
    objects = index.query("SELECT count(*) AS n FROM objects")[0]["n"]
    variant = next(iter(specs))
    index.worst_failures(variant, filters={"class": "human", "band": "30-40"}, limit=50)
    times = []
    for _ in range(30):
        t0 = time.perf_counter()
        index.worst_failures(variant, filters={"class": "human", "band": "30-40"}, limit=50)
        times.append(1000 * (time.perf_counter() - t0))
    figures = {
        "logs": len(paths),
        "frames": frames,
        "variants": len(specs),
        "workers": a.workers,
        "build_s": round(built_s, 1),
        "frames_per_s": round(frames / built_s, 3),
        "frame_variants_per_s": round(frames * len(specs) / built_s, 3),
        "peak_rss_mb_main": round(main_peak, 1),
        "peak_rss_mb_worker": round(worker_peak, 1),
        "rss_mb_after_each_round": rss_rounds,
        "objects_rows": objects,
        "query_p50_ms": round(statistics.median(times), 2),
    }
    print(
        f"indexed {frames} frames of {len(paths)} logs under {len(specs)} variants in {built_s:.0f} s with "
        f"{a.workers} workers: {figures['frames_per_s']:.2f} frames/s ({figures['frame_variants_per_s']:.2f} "
        f"frame-variants/s); peak RSS {main_peak:.0f} MB main, {worker_peak:.0f} MB per worker"
    )
    print(f"objects table: {objects:,} rows; filter and sort, first 50: p50 {figures['query_p50_ms']:.1f} ms")
    if a.json:
        Path(a.json).write_text(json.dumps(figures, indent=1) + "\n")


if __name__ == "__main__":
    main()
