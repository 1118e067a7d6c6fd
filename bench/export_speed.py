"""Export speed and size on a sample log: frames per second of each format with model inference
(backbone and decoder run for every frame, nothing cached), and bytes per frame. The budget
(DESIGN.md) is at least 10 frames/s to .rrd with inference on the CPU.

The backbone runs in the precision ``priorlens export`` takes by default (``auto``: bfloat16 on
CPUs with AMX), or ``--backbone-precision``; the frames are computed in forked worker processes, as
``priorlens export`` computes them, or on threads (``--frames-on threads``, as the inspector's
Export tab does).

usage: python bench/export_speed.py [--log LOG] [--checkpoints DIR] [--variant V] [--formats rrd viser mp4]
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

from inspector.export.formats import FORMATS, VARIANTS  # noqa: E402
from model.data.log import read_log  # noqa: E402
from model.detector.inspection import Inspection  # noqa: E402
from model.detector.zoo import SHIPPED  # noqa: E402
from model.priors.sources import PRECISIONS, resolve_precision  # noqa: E402

#: The formats of files (not folders) that export logs under variants: rrd, viser, mp4.
TIMED = [f.name for f in FORMATS.values() if f.reads == VARIANTS and f.suffix is not None]
RRD_BUDGET_FPS = 10.0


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
        f"export of {a.log} ({len(log)} frames), variant {a.variant}, backbone ({precision}) and decoder per frame,"
        f" frames computed on {a.frames_on}"
    )
    print(f"{'format':<7} {'frames/s':>9} {'KB/frame':>9}  budget")
    for fmt in a.formats:
        processes = a.frames_on == "processes"
        backbone = Path(a.checkpoints) / "backbone"
        # A new inspection per format: nothing cached.
        inspection = Inspection(backbone, a.checkpoints, precision=precision, frame_processes=processes)
        inspection.model(a.variant)  # loading the weights is not export time
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            written = FORMATS[fmt].exporter()([log], inspection, [a.variant], Path(tmp))
            seconds = time.perf_counter() - start
            size = sum(p.stat().st_size for p in written)
        rows[fmt] = {"frames_per_s": len(log) / seconds, "kb_per_frame": size / len(log) / 1e3}
        budget = f">= {RRD_BUDGET_FPS:.0f} frames/s" if fmt == "rrd" else "-"
        print(f"{fmt:<7} {rows[fmt]['frames_per_s']:>9.2f} {rows[fmt]['kb_per_frame']:>9.1f}  {budget}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
