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
4. With `--results FILE --ours FIGURES`: the devkit's AP of a detector's results file (written by
   `priorlens eval --results-out`, whose `--json` FIGURES holds our `ap_nuscenes`) agrees with ours
   within 0.01 per class. Our one vehicle class is written as `car`, so the devkit scores it
   against every vehicle-like class folded into `car`, as our evaluation does.

usage: .venv-nuscenes/bin/python scripts/nuscenes_devkit_check.py DATAROOT LOG [LOG ...]
       [--version v1.0-priorlens] [--split priorlens] [--results FILE --ours FIGURES]
Exit status 0 when all hold.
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


#: The benchmark's vehicle-like classes: our one vehicle class stands for all of them.
VEHICLES = ("car", "truck", "bus", "trailer", "construction_vehicle")
#: How far the devkit's AP of our results may be from ours (the issue's bound).
AGREEMENT = 0.01


def devkit_aps(nusc: NuScenes, results: Path, split: str, fold_vehicles: bool) -> dict[str, float]:
    """The devkit's mean-distance AP per class of a results file, with the vehicle-like ground
    truth folded into `car` when ``fold_vehicles`` (after the devkit's own filtering, which ranges
    all of them at 50 m, so the folding changes no range)."""
    with tempfile.TemporaryDirectory() as tmp:
        evaluation = DetectionEval(
            nusc, config_factory("detection_cvpr_2019"), str(results), split, str(Path(tmp) / "eval"), verbose=False
        )
        if fold_vehicles:
            for box in evaluation.gt_boxes.all:
                if box.detection_name in VEHICLES:
                    box.detection_name = "car"
        metrics, _ = evaluation.evaluate()
    return {name: float(ap) for name, ap in metrics.mean_dist_aps.items()}


def check_results(nusc: NuScenes, results: Path, ours_file: Path, split: str) -> bool:
    """The devkit's AP of our results file against ours (`ap_nuscenes` of `priorlens eval --json`)."""
    ours = json.loads(ours_file.read_text())["ap_nuscenes"]
    theirs = devkit_aps(nusc, results, split, fold_vehicles=True)
    ok = True
    for cls, name in (("vehicle", "car"), ("human", "pedestrian")):
        diff = abs(theirs[name] - ours[cls])
        ok &= diff <= AGREEMENT
        line = f"devkit {theirs[name]:.4f}, priorlens {ours[cls]:.4f} (diff {diff:.4f})"
        print(f"nuScenes AP of {results.name}, {cls}: {line}")
    return ok


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataroot")
    ap.add_argument("logs", nargs="+", help="the logs that were exported")
    ap.add_argument("--version", default="v1.0-priorlens")
    ap.add_argument("--split", default="priorlens", help="the split of splits.json to evaluate")
    ap.add_argument(
        "--results", type=Path, help="a detector's results file on the export (priorlens eval --results-out)"
    )
    ap.add_argument("--ours", type=Path, help="priorlens eval --json of the same run: our ap_nuscenes")
    a = ap.parse_args()
    if (a.results is None) != (a.ours is None):
        ap.error("--results and --ours go together")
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
        aps = devkit_aps(nusc, results, a.split, fold_vehicles=False)
    ours = {n: ap for n, ap in aps.items() if n in present and not np.isnan(ap)}
    listed = ", ".join(f"{n} {ap:.4f}" for n, ap in sorted(ours.items()))
    print(f"detection AP of the ground truth as results: {listed}")
    ok = bad == 0 and ours and all(ap > 0.9999 for ap in ours.values())
    if a.results is not None:
        ok &= check_results(nusc, a.results, a.ours, a.split)
    print(f"devkit check: {time.perf_counter() - start:.1f} s")
    print("devkit check: " + ("passed" if ok else "FAILED"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
