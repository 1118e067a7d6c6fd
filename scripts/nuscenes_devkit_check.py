"""The nuScenes devkit's own view of a dataroot that `priorlens export --format nuscenes` wrote.

Runs in the devkit's environment (`scripts/nuscenes_env.sh`: nuscenes-devkit 1.2.0 pins numpy<2,
which priorlens's environment cannot have), so it imports nothing of priorlens: our side is read
from the logs' manifest.json as plain JSON.

1. `NuScenes(version, dataroot)` opens the export.
2. For every sample and camera, the devkit's `get_sample_data` boxes (visibility ANY) are the log's
   boxes that the same rule keeps (every corner 0.1 m in front of the camera, one more than 1 m in
   front inside the image), at the same camera-frame centres (within 1e-4 m).
3. `DetectionEval` on a results file made from the ground truth (score 1) gives AP 1 for every
   detection class the ground truth has.

usage: .venv-nuscenes/bin/python scripts/nuscenes_devkit_check.py DATAROOT LOG [LOG ...]
       [--version v1.0-priorlens] [--split priorlens]
Exit status 0 when all three hold.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from nuscenes.eval.common.config import config_factory
from nuscenes.eval.detection.evaluate import DetectionEval
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.geometry_utils import BoxVisibility, view_points

#: The detection benchmark's name of each category our export writes, and an attribute it allows.
DETECTION = {
    "vehicle.car": ("car", "vehicle.parked"),
    "vehicle.truck": ("truck", "vehicle.parked"),
    "vehicle.bus.rigid": ("bus", "vehicle.parked"),
    "human.pedestrian.adult": ("pedestrian", "pedestrian.standing"),
    "human.pedestrian.child": ("pedestrian", "pedestrian.standing"),
}


def corners_ego(box: dict) -> np.ndarray:
    """The corners ``[3, 8]`` of a manifest box, ego frame (in any order: only their set counts)."""
    l, w, h = box["size"]
    c, s = np.cos(box["yaw"]), np.sin(box["yaw"])
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    return (R @ (signs * [l / 2, w / 2, h / 2]).T) + np.asarray(box["center"])[:, None]


def check_boxes(nusc: NuScenes, manifests: dict[str, dict]) -> int:
    """Compare the devkit's per-camera boxes with the logs'; returns the mismatches (printed)."""
    bad = checked = 0
    for scene in nusc.scene:
        manifest = manifests[scene["name"]]
        rig = {c["name"]: c for c in manifest["rig"]["cameras"]}
        token, k = scene["first_sample_token"], 0
        while token:
            sample = nusc.get("sample", token)
            frame = manifest["frames"][k]
            for channel, camera in rig.items():
                _, devkit_boxes, _ = nusc.get_sample_data(sample["data"][channel], box_vis_level=BoxVisibility.ANY)
                T_ego_cam = np.asarray(camera["T_ego_cam"])
                T_cam_ego = np.linalg.inv(T_ego_cam)
                K = np.asarray(camera["K"])
                ours = []
                for box in frame["boxes"]:
                    corners = T_cam_ego[:3, :3] @ corners_ego(box) + T_cam_ego[:3, 3:]
                    if visible_any(corners, K, (camera["width"], camera["height"])):
                        ours.append(T_cam_ego[:3, :3] @ np.asarray(box["center"]) + T_cam_ego[:3, 3])
                theirs = [b.center for b in devkit_boxes]
                checked += 1
                same = len(ours) == len(theirs) and all(
                    min(np.linalg.norm(np.asarray(o) - t) for t in theirs) < 1e-4 for o in ours
                )
                if not same:
                    bad += 1
                    print(f"  {scene['name']} frame {k} {channel}: ours {len(ours)} boxes, the devkit's {len(theirs)}")
            token, k = sample["next"], k + 1
    print(f"boxes per camera: {checked - bad} of {checked} sample-camera pairs agree")
    return bad


def visible_any(corners_cam: np.ndarray, K: np.ndarray, size: tuple[int, int]) -> bool:
    """The devkit's BoxVisibility.ANY on our corners ``[3, 8]`` (camera frame): every corner at
    least 0.1 m in front of the camera, and one more than 1 m in front inside the image."""
    points = view_points(corners_cam, K, normalize=True)[:2]
    inside = (points[0] > 0) & (points[0] < size[0]) & (points[1] > 0) & (points[1] < size[1])
    return bool((inside & (corners_cam[2] > 1)).any() and (corners_cam[2] > 0.1).all())


def ground_truth_results(nusc: NuScenes) -> dict:
    results = {}
    for sample in nusc.sample:
        boxes = []
        for token in sample["anns"]:
            ann = nusc.get("sample_annotation", token)
            name, attribute = DETECTION.get(ann["category_name"], (None, None))
            if name is None or ann["num_lidar_pts"] + ann["num_radar_pts"] == 0:
                continue  # the devkit drops such ground truth from the evaluation
            boxes.append({
                "sample_token": sample["token"], "translation": ann["translation"], "size": ann["size"],
                "rotation": ann["rotation"], "velocity": [0.0, 0.0], "detection_name": name,
                "detection_score": 1.0, "attribute_name": attribute,
            })  # fmt: skip
        results[sample["token"]] = boxes
    meta = {"use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False, "use_external": False}
    return {"meta": meta, "results": results}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataroot")
    ap.add_argument("logs", nargs="+", help="the logs that were exported")
    ap.add_argument("--version", default="v1.0-priorlens")
    ap.add_argument("--split", default="priorlens", help="the split of splits.json to evaluate")
    a = ap.parse_args()
    start = time.perf_counter()
    nusc = NuScenes(version=a.version, dataroot=a.dataroot, verbose=False)
    print(f"the devkit opened {a.dataroot}: {len(nusc.scene)} scenes, {len(nusc.sample)} samples")
    manifests = {}
    for log in a.logs:
        manifest = json.loads((Path(log) / "manifest.json").read_text())
        manifests[manifest.get("name") or Path(log).name] = manifest
    bad = check_boxes(nusc, manifests)
    gt = ground_truth_results(nusc)
    present = {box["detection_name"] for boxes in gt["results"].values() for box in boxes}
    with tempfile.TemporaryDirectory() as tmp:
        results = Path(tmp) / "results.json"
        results.write_text(json.dumps(gt))
        evaluation = DetectionEval(
            nusc, config_factory("detection_cvpr_2019"), str(results), a.split, str(Path(tmp) / "eval"), verbose=False
        )
        metrics, _ = evaluation.evaluate()
    aps = {name: float(ap) for name, ap in metrics.mean_dist_aps.items()}
    ours = {n: ap for n, ap in aps.items() if n in present and not np.isnan(ap)}
    listed = ", ".join(f"{n} {ap:.4f}" for n, ap in sorted(ours.items()))
    print(f"detection AP of the ground truth as results: {listed}")
    print(f"devkit check: {time.perf_counter() - start:.1f} s")
    ok = bad == 0 and ours and all(ap > 0.9999 for ap in ours.values())
    print("devkit check: " + ("passed" if ok else "FAILED"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
