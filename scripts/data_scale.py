"""The data-scale experiment (the paper's Sec. IV-E): vanilla and all priors trained on fewer
training worlds (``runs/scale-N-<variant>``, ``priorlens train --max-logs N``) against the shipped
decoders trained on all of them, evaluated on the test preset. Writes the figures as JSON
(default docs/data-scale.json), which ``priorlens report`` turns into a table and a plot.

usage: python scripts/data_scale.py [--runs runs] [--checkpoints DIR]
                                    [--logs LOG ...] [--out docs/data-scale.json]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from model.atomic import atomic_write_json
from model.checkpoint import checkpoint_paths
from model.detector.evaluation import evaluate_detector
from model.detector.loading import load_detector
from model.detector.variants import ALL_PRIORS, VANILLA, slug
from model.detector.zoo import SHIPPED, detector_path, numbered_runs
from model.errors import UserError

KEYS = ("ap_bev_iou_0.1", "ap_centre_4m")


def scale_runs(runs: Path) -> list[tuple[str, Path]]:
    """(variant, checkpoint) of every finished data-scale run under ``runs``."""
    return [(v, path) for v in (VANILLA, ALL_PRIORS) for path in numbered_runs(runs, "scale-", f"-{slug(v)}")]


def main() -> int:
    from inspector.commands.report import _add_test_logs, _test_logs

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", default="runs")
    p.add_argument("--checkpoints", default=str(SHIPPED))
    _add_test_logs(p)  # --logs (default: the test preset), --backbone, --cache, --presets-dir
    p.add_argument("--out", default="docs/data-scale.json")
    a = p.parse_args()
    points = scale_runs(Path(a.runs))
    if not points:
        raise UserError(f"{a.runs}: no finished data-scale run (scale-N-{slug(VANILLA)}, scale-N-{slug(ALL_PRIORS)})")
    points += [(v, detector_path(a.checkpoints, v)) for v in (VANILLA, ALL_PRIORS)]
    logs, cache = _test_logs(a)
    rows = []
    for variant, path in points:
        model, doc = load_detector(path)
        if model.variant != variant:
            raise UserError(f"{checkpoint_paths(path)[1]}: a {model.variant} decoder, expected {variant}")
        history = doc.get("history", {})
        figures = evaluate_detector(model, logs, cache)
        row = {
            "variant": variant,
            "checkpoint": str(path),
            "train_frames": history.get("train_frames"),
            "epochs": history.get("epochs", [{}])[-1].get("epoch"),
            **{k: figures[k] for k in KEYS},
        }
        rows.append(row)
        ap = figures["ap_bev_iou_0.1"]
        print(f"{variant:16s} {row['train_frames']:>5} frames  IoU 0.1 V {ap['vehicle']:.3f} H {ap['human']:.3f}")
    frames = sum(len(log) for log in logs)
    doc = {"test_frames": frames, "test_logs": len(logs), "points": rows}
    atomic_write_json(a.out, doc)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except UserError as e:
        sys.exit(f"data_scale: error: {e}")
