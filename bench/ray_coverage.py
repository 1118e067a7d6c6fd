"""Where the location priors put their reference points: the paper's every-5-m sampling against
depth-guided points (the depth prior under each 2D box), by queries per frame and by how close the
nearest reference point comes to each object (BEV, within 50 m, objects a camera sees).

It needs no trained decoder: the points depend on the backbone's 2D boxes and depth map alone
(read through the feature cache). It measures the coverage half of issue 16's comparison; the AP
half needs the trained variants.

usage: python bench/ray_coverage.py [--logs LOG ...] [--backbone CKPT] [--cache DIR] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from model.classes import CLASS_NAMES  # noqa: E402
from model.data.log import open_logs  # noqa: E402
from model.detector.evaluation import MAX_RANGE, coverage_distances  # noqa: E402
from model.detector.interface import camera_tensors  # noqa: E402
from model.detector.queries import depth_reference_points, ray_reference_points  # noqa: E402
from model.detector.truth import seen_by_a_camera  # noqa: E402
from model.detector.zoo import SHIPPED  # noqa: E402
from model.priors.cache import FeatureCache  # noqa: E402
from model.priors.sources import BackboneSource  # noqa: E402

#: (label, points per ray or step, placement)
PLACEMENTS = [
    ("every 5 m (the paper)", 5.0, "steps"),
    ("every 10 m (half the queries)", 10.0, "steps"),
    ("depth-guided, 6 a ray (half)", 6, "depth"),
    ("depth-guided, 4 a ray", 4, "depth"),
    ("depth-guided, 2 a ray", 2, "depth"),
]


def points_of(priors, cams, value, placement):
    if placement == "steps":
        return ray_reference_points(priors.detections, cams["K"], cams["T_ego_cam"], step=value)[0]
    return depth_reference_points(
        priors.detections, priors.depth, priors.image_size, cams["K"], cams["T_ego_cam"], value
    )[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", nargs="+", default=["sample_logs/test-000000", "sample_logs/test-000001"])
    ap.add_argument("--backbone", default=str(SHIPPED / "backbone"))
    ap.add_argument("--cache", default="data/cache")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    logs = open_logs(a.logs)
    cache = FeatureCache(a.cache, BackboneSource(a.backbone))
    cache.build(logs)
    frames = [(log, frame) for log in logs for frame in log.frames]
    print(
        f"{len(frames)} frames of {len(logs)} logs, the backbone's 2D boxes and depth; objects within {MAX_RANGE:.0f} m"
    )
    print(f"{'placement':<32} {'queries':>8}  " + "  ".join(f"{c + ': median, <=1 m, <=2 m':<28}" for c in CLASS_NAMES))
    figures = {}
    for label, value, placement in PLACEMENTS:
        dist, queries = {c: [] for c in CLASS_NAMES}, []
        for log, frame in frames:
            ref = points_of(cache(frame), camera_tensors(log.rig), value, placement)
            queries.append(len(ref))
            seen = seen_by_a_camera(frame)
            gt, classes = frame.boxes[seen], frame.classes[seen]
            near = np.hypot(gt[:, 0], gt[:, 1]) <= MAX_RANGE
            for c, d in zip(classes[near], coverage_distances(ref.numpy(), gt[near])):
                dist[CLASS_NAMES[int(c)]].append(float(d))
        row = {"queries_per_frame": float(np.mean(queries))}
        for c, v in dist.items():
            v = np.array(v)
            row[c] = {
                "median_m": float(np.median(v)),
                "within_1m": float(np.mean(v <= 1)),
                "within_2m": float(np.mean(v <= 2)),
            }
        figures[label] = row
        cells = "  ".join(
            f"{row[c]['median_m']:5.2f} m  {row[c]['within_1m']:4.0%}  {row[c]['within_2m']:4.0%}{'':<9}"
            for c in CLASS_NAMES
        )
        print(f"{label:<32} {row['queries_per_frame']:>8.0f}  {cells}")
    if a.json:
        Path(a.json).write_text(json.dumps(figures, indent=1) + "\n")


if __name__ == "__main__":
    main()
