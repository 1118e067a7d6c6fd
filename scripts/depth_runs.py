"""Figures of the depth-guided runs that are not shipped (the twelve-points-a-ray run, equal in
queries to the 5 m sampling: ``runs/feat-loc-depth-query-<N>``), evaluated on the test preset
as the report evaluates the shipped decoders. Writes JSON (default docs/depth-runs.json), which
``priorlens report`` adds to its depth-guided table.

usage: python scripts/depth_runs.py [--runs runs] [--logs LOG ...] [--out docs/depth-runs.json]
"""

from __future__ import annotations

import argparse
import sys

from model.atomic import atomic_write_json
from model.detector.evaluation import evaluate_detector
from model.detector.loading import load_detector
from model.detector.variants import DEPTH_GUIDED, slug
from model.detector.zoo import numbered_runs
from model.errors import UserError

KEYS = ("ap_bev_iou_0.1", "ap_centre_4m", "coverage_m", "smearing_queries", "smearing", "frames")


def main() -> int:
    from inspector.commands.report import _add_test_logs, _test_logs
    from inspector.report import decoder_time_ms

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", default="runs")
    _add_test_logs(p)  # --logs (default: the test preset), --backbone, --cache, --presets-dir
    p.add_argument("--out", default="docs/depth-runs.json")
    a = p.parse_args()
    found = numbered_runs(a.runs, f"{slug(DEPTH_GUIDED)}-")
    if not found:
        raise UserError(f"{a.runs}: no finished run {slug(DEPTH_GUIDED)}-N (the depth-guided runs not shipped)")
    logs, cache = _test_logs(a)
    runs = []
    for path in found:
        model, doc = load_detector(path)
        figures = evaluate_detector(model, logs, cache)
        row = {"checkpoint": str(path), "depth_points": model.config.depth_points, **{k: figures[k] for k in KEYS}}
        row["decoder_ms"] = decoder_time_ms(model, logs, cache)
        runs.append(row)
        ap = figures["ap_bev_iou_0.1"]
        print(f"{path}: {row['depth_points']} a ray, IoU 0.1 V {ap['vehicle']:.3f} H {ap['human']:.3f}")
    atomic_write_json(a.out, {"runs": runs})
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except UserError as e:
        sys.exit(f"depth_runs: error: {e}")
