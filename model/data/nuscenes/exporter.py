"""nuScenes out: our logs as a dataset in the devkit's on-disk layout (:func:`export_logs`)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np

from model.atomic import replace_directory, scratch_folder
from model.classes import CLASS_NAMES
from model.data.nuscenes.results import sample_tokens
from model.data.nuscenes.tables import LIDAR, TABLES, stable_token
from model.geometry import (
    invert_transform,
    make_transform,
    quaternion_wxyz,
    rotation_z,
    transform_points,
)
from model.naming import unique_names

#: The category each of our (class, subtype) pairs is written as; a class's other subtypes take
#: its first entry. An import gives the same classes back.
CATEGORY_OF = {
    ("vehicle", "car"): "vehicle.car",
    ("vehicle", "van"): "vehicle.car",
    ("vehicle", "truck"): "vehicle.truck",
    ("vehicle", "bus"): "vehicle.bus.rigid",
    ("human", "pedestrian"): "human.pedestrian.adult",
    ("human", "child"): "human.pedestrian.child",
}
DEFAULT_CATEGORY = {"vehicle": "vehicle.car", "human": "human.pedestrian.adult"}
#: The version folder an export writes.
EXPORT_VERSION = "v1.0-priorlens"
#: Timestamps of an export: microseconds from this origin (a log's seconds are added).
EXPORT_EPOCH_US = 1_500_000_000_000_000
#: The four visibility bins, their tokens and levels (upper bounds of the visible fraction).
VISIBILITY_BINS = (("1", "v0-40", 0.4), ("2", "v40-60", 0.6), ("3", "v60-80", 0.8), ("4", "v80-100", 1.01))


def _pose_record(T: np.ndarray) -> dict:
    return {
        "translation": [float(v) for v in T[:3, 3]],
        "rotation": [float(v) for v in quaternion_wxyz(T[:3, :3])],
    }


def _visibility_token(fraction: float) -> str:
    if not np.isfinite(fraction):
        return ""
    return next(token for token, _, upper in VISIBILITY_BINS if fraction < upper)


def export_logs(logs: list, out: Path, progress=None) -> Path:
    """Our logs as a nuScenes dataroot ``out``: the 13 tables and ``splits.json`` under
    :data:`EXPORT_VERSION`, the images (copied) and ``.pcd.bin`` sweeps under ``samples/``, a 1x1
    map image; one scene per log. Written in a scratch folder and moved into place whole."""
    out = Path(out)
    staging = scratch_folder(out)
    try:
        tables = _export_tables(logs, staging, progress)
        folder = staging / EXPORT_VERSION
        folder.mkdir()
        for name in TABLES:
            (folder / f"{name}.json").write_text(json.dumps(tables[name], indent=0))
        splits = {"priorlens": [s["name"] for s in tables["scene"]]}
        (folder / "splits.json").write_text(json.dumps(splits))
        replace_directory(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return out


def _export_tables(logs: list, root: Path, progress) -> dict[str, list]:
    t: dict[str, list] = {name: [] for name in TABLES}
    t["visibility"] = [{"token": tok, "level": level, "description": level} for tok, level, _ in VISIBILITY_BINS]
    categories = sorted(set(CATEGORY_OF.values()) | set(DEFAULT_CATEGORY.values()))
    t["category"] = [{"token": stable_token("category", c), "name": c, "description": c} for c in categories]
    t["attribute"] = [{"token": stable_token("attribute", "none"), "name": "none", "description": "unused"}]
    (root / "maps").mkdir(parents=True)
    _, png = cv2.imencode(".png", np.zeros((1, 1), np.uint8))
    (root / "maps" / "blank.png").write_bytes(png.tobytes())
    t["map"] = [{"token": "blank", "log_tokens": [], "category": "semantic_prior", "filename": "maps/blank.png"}]
    stems = unique_names([log.name for log in logs], "the logs' names (each is a scene of the export)")
    for log, stem in zip(logs, stems):
        log_token = stable_token(log.name, "log")
        t["map"][0]["log_tokens"].append(log_token)
        t["log"].append({"token": log_token, "logfile": log.name, "vehicle": "priorlens", "date_captured": "",
                         "location": "priorlens"})  # fmt: skip
        sensors = [(c.name, "camera", c.T_ego_cam, c.K.tolist()) for c in log.rig.cameras]
        # The folder and file names of each channel: names from the log, made safe.
        channels = [c.name for c in log.rig.cameras] + [LIDAR]
        folders = dict(zip(channels, unique_names(channels, f"{log.name}: camera names", "camera")))
        has_lidar = any(f.lidar_file for f in log.frames)
        T_ego_lidar = log.rig.T_ego_lidar if log.rig.T_ego_lidar is not None else np.eye(4)
        if has_lidar:
            sensors.append((LIDAR, "lidar", T_ego_lidar, []))
        calibrated = {}
        for channel, modality, T, K in sensors:
            if not any(s["channel"] == channel for s in t["sensor"]):
                t["sensor"].append({"token": stable_token("sensor", channel), "channel": channel, "modality": modality})
            sensor_token = next(s["token"] for s in t["sensor"] if s["channel"] == channel)
            calibrated[channel] = stable_token(log.name, "calibrated_sensor", channel)
            t["calibrated_sensor"].append(
                {"token": calibrated[channel], "sensor_token": sensor_token, **_pose_record(T), "camera_intrinsic": K}
            )
        samples = sample_tokens(log)  # the results files' names of the frames
        scene_token = stable_token(log.name, "scene")
        t["scene"].append({"token": scene_token, "name": log.name, "description": "", "log_token": log_token,
                           "nbr_samples": len(samples), "first_sample_token": samples[0],
                           "last_sample_token": samples[-1]})  # fmt: skip
        last_annotation: dict[int, dict] = {}
        instances: dict[int, dict] = {}
        for k, frame in enumerate(log.frames):
            stamp = EXPORT_EPOCH_US + round(frame.timestamp * 1e6)
            t["sample"].append({"token": samples[k], "timestamp": stamp, "scene_token": scene_token,
                                "prev": samples[k - 1] if k else "",
                                "next": samples[k + 1] if k + 1 < len(samples) else ""})  # fmt: skip
            ego_token = stable_token(log.name, "ego_pose", frame.index)
            t["ego_pose"].append({"token": ego_token, "timestamp": stamp, **_pose_record(frame.T_world_ego)})
            for channel, modality, _, _ in sensors:
                own, pose_token, data_stamp = frame.camera_poses.get(channel), ego_token, stamp
                if own is not None:  # the camera fired at its own time: its own ego pose
                    pose_token = stable_token(log.name, "ego_pose", frame.index, channel)
                    data_stamp = EXPORT_EPOCH_US + round(own.timestamp * 1e6)
                    own_record = {"token": pose_token, "timestamp": data_stamp, **_pose_record(own.T_world_ego)}
                    t["ego_pose"].append(own_record)
                if modality == "camera":
                    name = f"samples/{folders[channel]}/{stem}__{folders[channel]}__{frame.index:06d}.jpg"
                    data = frame.jpeg(channel)
                    camera = log.rig.camera(channel)
                    size = (camera.width, camera.height)
                else:
                    points = frame.lidar()
                    if not len(points):
                        continue
                    xyz = transform_points(invert_transform(T_ego_lidar), points[:, :3])
                    ring = np.zeros((len(points), 1))
                    raw = np.concatenate([xyz, points[:, 3:4] * 255.0, ring], 1).astype(np.float32)
                    name = f"samples/{folders[channel]}/{stem}__{folders[channel]}__{frame.index:06d}.pcd.bin"
                    data, size = raw.tobytes(), (0, 0)
                path = root / name
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(data)
                t["sample_data"].append({
                    "token": stable_token(log.name, "sample_data", channel, frame.index), "sample_token": samples[k],
                    "ego_pose_token": pose_token, "calibrated_sensor_token": calibrated[channel],
                    "timestamp": data_stamp,
                    "fileformat": "jpg" if modality == "camera" else "pcd", "is_key_frame": True,
                    "height": size[1], "width": size[0], "filename": name, "prev": "", "next": "",
                })  # fmt: skip
            inside = _lidar_counts(frame) if (frame.lidar_points < 0).any() else None  # only where unknown
            for j in range(len(frame.boxes)):
                cls = CLASS_NAMES[int(frame.classes[j])]
                track = int(frame.track_ids[j])
                category = CATEGORY_OF.get((cls, frame.subtypes[j]), DEFAULT_CATEGORY[cls])
                if track not in instances:
                    instances[track] = {"token": stable_token(log.name, "instance", track),
                                        "category_token": stable_token("category", category), "nbr_annotations": 0,
                                        "first_annotation_token": "", "last_annotation_token": ""}  # fmt: skip
                    t["instance"].append(instances[track])
                x, y, z, l, w, h, yaw = (float(v) for v in frame.boxes[j])
                T_box = frame.T_world_ego @ make_transform(rotation_z(yaw), np.array([x, y, z]))
                ann = {"token": stable_token(log.name, "annotation", frame.index, track), "sample_token": samples[k],
                       "instance_token": instances[track]["token"], **_pose_record(T_box), "size": [w, l, h],
                       "visibility_token": _visibility_token(float(frame.visibility[j])), "attribute_tokens": [],
                       "num_lidar_pts": int(frame.lidar_points[j]) if frame.lidar_points[j] >= 0 else int(inside[j]),
                       "num_radar_pts": 0, "prev": "", "next": ""}  # fmt: skip
                previous = last_annotation.get(track)
                if previous is not None:
                    previous["next"], ann["prev"] = ann["token"], previous["token"]
                else:
                    instances[track]["first_annotation_token"] = ann["token"]
                instances[track]["last_annotation_token"] = ann["token"]
                instances[track]["nbr_annotations"] += 1
                last_annotation[track] = ann
                t["sample_annotation"].append(ann)
            if progress:
                progress()
    return t


def _lidar_counts(frame) -> np.ndarray:
    """Lidar returns inside each box of ``frame`` (0 without lidar)."""
    points = frame.lidar()[:, :3] if frame.lidar_file else np.zeros((0, 3))
    counts = np.zeros(len(frame.boxes), np.int64)
    for j, (x, y, z, l, w, h, yaw) in enumerate(frame.boxes):
        local = (points - [x, y, z]) @ rotation_z(yaw)  # rows: points in the box's axes
        counts[j] = int((np.abs(local) <= [l / 2, w / 2, h / 2]).all(1).sum())
    return counts
