"""Export speed and size on a sample log, for every format of the exporters table that writes logs:
frames per second and bytes per frame of the log alone (no model run: the DESIGN.md budget is at
least 10 frames/s for every format), and, for the formats that take variants, with model inference
(backbone and decoder run for every frame, nothing cached; the budget is at least 10 frames/s to
.rrd on the CPU).

The backbone runs in the precision ``priorlens export`` takes by default (``auto``: bfloat16 on
CPUs with AMX), or ``--backbone-precision``; the frames are computed in forked worker processes, as
``priorlens export`` computes them, or on threads (``--frames-on threads``, as the inspector's
Export tab does).

usage: python bench/export_speed.py [--log LOG] [--checkpoints DIR] [--variant V] [--formats rrd viser ...]
                                    [--frames-on processes|threads]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from inspector.export.formats import FORMATS, LOGS, VARIANTS  # noqa: E402
from model.data.log import read_log  # noqa: E402
from model.detector.inspection import Inspection  # noqa: E402
from model.detector.zoo import SHIPPED  # noqa: E402
from model.priors.sources import PRECISIONS, resolve_precision  # noqa: E402

#: The formats that write logs (with or without variants); not a failure index's tables.
TIMED = [f.name for f in FORMATS.values() if f.reads in (VARIANTS, LOGS)]
BUDGET_FPS = 10.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", default="sample_logs/test-000000")
    ap.add_argument("--checkpoints", default=str(SHIPPED))
    ap.add_argument("--variant", default="feat,loc,query")
    ap.add_argument("--formats", nargs="+", choices=TIMED, default=TIMED)
    ap.add_argument("--backbone-precision", default="auto", choices=PRECISIONS)
    ap.add_argument("--frames-on", default="processes", choices=("processes", "threads"))
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    log = read_log(a.log)
    rows = {}
    precision = resolve_precision(a.backbone_precision)
    print(
        f"export of {a.log} ({len(log)} frames): alone, and under {a.variant} with the backbone ({precision}) and"
        f" decoder run per frame, frames computed on {a.frames_on}"
    )
    print(f"{'format':<9} {'alone f/s':>9} {'KB/frame':>9} {'model f/s':>9} {'KB/frame':>9}  budget")
    for fmt in a.formats:
        f = FORMATS[fmt]
        alone_s, alone_bytes = _timed(f, log, None, [])
        row = {"alone_frames_per_s": len(log) / alone_s, "alone_kb_per_frame": alone_bytes / len(log) / 1e3}
        if f.reads == VARIANTS:
            # A new inspection per format: nothing cached.
            processes = a.frames_on == "processes"
            inspection = Inspection(
                Path(a.checkpoints) / "backbone", a.checkpoints, precision=precision, frame_processes=processes
            )
            inspection.model(a.variant)  # loading the weights is not export time
            seconds, size = _timed(f, log, inspection, [a.variant])
            row |= {"frames_per_s": len(log) / seconds, "kb_per_frame": size / len(log) / 1e3}
        rows[fmt] = row
        budget = f">= {BUDGET_FPS:.0f} f/s alone" + (", and with the model" if fmt == "rrd" else "")
        model = (
            f"{row['frames_per_s']:>9.2f} {row['kb_per_frame']:>9.1f}"
            if "frames_per_s" in row
            else f"{'-':>9} {'-':>9}"
        )
        print(f"{fmt:<9} {row['alone_frames_per_s']:>9.2f} {row['alone_kb_per_frame']:>9.1f} {model}  {budget}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1) + "\n")


def _timed(f, log, inspection, variants: list[str]) -> tuple[float, int]:
    """Seconds to export ``log`` in format ``f`` (under ``variants``; the logs alone for a format
    of logs alone) into a fresh folder, and the bytes it wrote."""
    export = f.exporter()  # imported before the clock starts (Rerun, OpenCV, viser take a second)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        start = time.perf_counter()
        if f.reads == LOGS:
            export([log], out)
        else:
            export([log], inspection, variants, out)
        seconds = time.perf_counter() - start
        return seconds, sum(p.stat().st_size for p in out.rglob("*") if p.is_file())


if __name__ == "__main__":
    main()
