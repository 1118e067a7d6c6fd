"""nuScenes in and out: a dataset in the devkit's on-disk layout becomes priorlens logs, one per
scene (:func:`import_scene`), and our logs become such a dataset (:func:`export_logs`).

The tables are read as plain JSON (the devkit pins numpy<2 and is never imported here). A scene's
keyframes (samples, 2 Hz) become the log's frames:

- the rig is the scene's cameras (``calibrated_sensor``: camera to ego, intrinsics; the size from
  ``sample_data``) and the lidar mount; cameras of any count and size;
- a frame's ego pose is the ``ego_pose`` of its lidar sweep (of its first camera without lidar).
  Each camera of a nuScenes sample has its own timestamp and ego pose; the rig keeps one mount
  per camera, so the camera's own pose is not used (at 50 km/h the 0-50 ms offsets between a
  sweep and a camera move the ego up to 0.7 m);
- the images are copied byte for byte; the lidar sweep (``.pcd.bin``: float32 x, y, z,
  intensity, ring in the lidar frame) is stored in the ego frame, intensity / 255;
- the boxes (global frame, size w, l, h) are moved into the ego frame, sizes reordered to l, w, h;
  classes by :data:`CLASS_OF_CATEGORY`, other categories are left out; the track id numbers the
  scene's instances in order of appearance; ``visibility`` is the middle of nuScenes' bin
  (:data:`VISIBILITY`); ``lidar_points`` is ``num_lidar_pts``;
- each camera's 2D boxes are the projections of the 3D boxes, their edges clipped at the image
  plane's near side and the result at the image border.

Logs from nuScenes have no depth or instance maps.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from model.atomic import replace_directory, scratch_folder
from model.classes import CLASS_NAMES
from model.data.log import Camera, LogWriter, Rig
from model.errors import UserError
from model.geometry import (
    BOX_EDGES,
    box_corners,
    invert_transform,
    make_transform,
    project,
    quaternion_wxyz,
    rotation_from_wxyz,
    rotation_z,
    transform_points,
    yaw_of_rotation,
)

#: The tables a version folder holds (the devkit needs all of them to open it).
TABLES = (
    "category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor", "ego_pose", "log",
    "scene", "sample", "sample_data", "sample_annotation", "map",
)  # fmt: skip
#: The tables the import reads.
READ = ("category", "instance", "sensor", "calibrated_sensor", "ego_pose", "scene", "sample", "sample_data",
        "sample_annotation")  # fmt: skip
#: nuScenes categories (by name prefix) and the class each becomes: the detection benchmark's
#: car, truck, bus, trailer and construction_vehicle are vehicles, its pedestrian is human.
CLASS_OF_CATEGORY = (
    ("vehicle.car", "vehicle"),
    ("vehicle.truck", "vehicle"),
    ("vehicle.bus.", "vehicle"),
    ("vehicle.trailer", "vehicle"),
    ("vehicle.construction", "vehicle"),
    ("human.pedestrian.adult", "human"),
    ("human.pedestrian.child", "human"),
    ("human.pedestrian.construction_worker", "human"),
    ("human.pedestrian.police_officer", "human"),
)
#: nuScenes visibility tokens (the fraction of the object visible over the six cameras, in bins)
#: and the fraction a log stores: each bin's middle.
VISIBILITY = {"1": 0.2, "2": 0.5, "3": 0.7, "4": 0.9}
#: Camera order of the rig (the inspector shows the cameras in this order); others follow by name.
CAMERA_ORDER = ("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT")
LIDAR = "LIDAR_TOP"
#: Box corners nearer than this (metres of camera z) are clipped before projecting.
NEAR = 0.1


def class_of(category: str) -> str | None:
    for prefix, cls in CLASS_OF_CATEGORY:
        if category.startswith(prefix):
            return cls
    return None


def pose(record: dict) -> np.ndarray:
    """The 4x4 transform of a ``translation`` and a ``rotation`` (w, x, y, z); a one-line error
    (naming the record's token) unless both are finite and the quaternion's norm is moderate."""
    t = np.asarray(record["translation"], float).reshape(3)
    q = np.asarray(record["rotation"], float).reshape(4)
    if not (np.isfinite(t).all() and np.isfinite(q).all() and np.abs(t).max() < 1e7 and 1e-6 < np.abs(q).max() < 1e6):
        raise UserError(f"record {record.get('token')!r}: translation, rotation: expected finite, moderate numbers")
    return make_transform(rotation_from_wxyz(q), t)


@dataclass
class Dataset:
    """The tables of one version folder, each as token -> record."""

    root: Path
    version: str
    tables: dict[str, dict[str, dict]]

    @classmethod
    def open(cls, dataroot: str | Path, version: str) -> Dataset:
        root = Path(dataroot)
        folder = root / version
        if not folder.is_dir():
            raise UserError(f"{folder}: no such folder (expected the {version} tables of a nuScenes dataroot)")
        tables = {}
        for name in READ:
            path = folder / f"{name}.json"
            if not path.is_file():
                raise UserError(f"{path}: missing (a nuScenes version folder holds {', '.join(TABLES)})")
            try:
                rows = json.loads(path.read_text())
                tables[name] = {r["token"]: r for r in rows}
            except (ValueError, TypeError, KeyError):
                raise UserError(f"{path}: expected a JSON list of records with a 'token' each") from None
        return cls(root, version, tables)

    def scenes(self, names: list[str] | None = None) -> list[dict]:
        scenes = sorted(self.tables["scene"].values(), key=lambda s: str(s["name"]))
        if not scenes:
            raise UserError(f"{self.root / self.version}/scene.json: no scenes")
        bad = [s["name"] for s in scenes if not isinstance(s["name"], str) or not s["name"] or "/" in s["name"]]
        if bad:
            raise UserError(f"{self.root / self.version}/scene.json: name: expected a folder name, got {bad[0]!r}")
        if not names:
            return scenes
        by_name = {s["name"]: s for s in scenes}
        unknown = [n for n in names if n not in by_name]
        if unknown:
            have = ", ".join(by_name) or "none"
            raise UserError(f"--scenes: no scene {', '.join(unknown)} in {self.version} (scenes: {have})")
        return [by_name[n] for n in names]

    def samples(self, scene: dict) -> list[dict]:
        out, token = [], scene["first_sample_token"]
        while token:
            sample = self.tables["sample"][token]
            out.append(sample)
            token = sample.get("next", "")
        return out


class Index:
    """What the import looks up per sample: keyframe sample_data by channel, annotations."""

    def __init__(self, ds: Dataset):
        t = ds.tables
        self.channel = {}
        for cs in t["calibrated_sensor"].values():
            sensor = t["sensor"][cs["sensor_token"]]
            channel = sensor["channel"]
            if not isinstance(channel, str) or not channel or "/" in channel or channel.startswith("."):
                raise UserError(f"{ds.root / ds.version}/sensor.json: {sensor.get('token')!r}: channel: "
                                f"expected a name such as CAM_FRONT, got {channel!r}")  # fmt: skip
            self.channel[cs["token"]] = (channel, sensor["modality"])
        self.keyframes: dict[str, dict[str, dict]] = {}
        for sd in t["sample_data"].values():
            if sd.get("is_key_frame", True):
                channel, _ = self.channel[sd["calibrated_sensor_token"]]
                self.keyframes.setdefault(sd["sample_token"], {})[channel] = sd
        self.annotations: dict[str, list[dict]] = {}
        for ann in t["sample_annotation"].values():
            self.annotations.setdefault(ann["sample_token"], []).append(ann)


def _rig(ds: Dataset, index: Index, first: dict) -> Rig:
    data = index.keyframes.get(first["token"], {})
    cameras = []
    for channel, sd in data.items():
        if index.channel[sd["calibrated_sensor_token"]][1] != "camera":
            continue
        cs = ds.tables["calibrated_sensor"][sd["calibrated_sensor_token"]]
        K = np.asarray(cs["camera_intrinsic"], float).reshape(3, 3)
        width, height = int(sd["width"]), int(sd["height"])
        if not (
            np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1])
            and 0 < width < 1e5 and 0 < height < 1e5
        ):  # fmt: skip
            raise UserError(
                f"{ds.root / ds.version}/calibrated_sensor.json: {cs['token']} ({channel}): camera_intrinsic, and "
                "the sample_data width, height: expected a 3x3 matrix of positive focal lengths, last row 0 0 1, "
                "and an image size"
            )
        cameras.append(Camera(channel, K, width, height, pose(cs)))
    if not cameras:
        raise UserError(f"{ds.root / ds.version}: sample {first['token']} has no camera keyframes")
    rank = {name: i for i, name in enumerate(CAMERA_ORDER)}
    cameras.sort(key=lambda c: (rank.get(c.name, len(rank)), c.name))
    lidar = data.get(LIDAR)
    T_ego_lidar = pose(ds.tables["calibrated_sensor"][lidar["calibrated_sensor_token"]]) if lidar else None
    return Rig(tuple(cameras), T_ego_lidar)


def boxes_2d(corners: np.ndarray, camera: Camera) -> np.ndarray | None:
    """The image box ``[x0, y0, x1, y1]`` of a 3D box's corners ``[8, 3]`` (ego frame) in
    ``camera``, or None where nothing of it is in front of the camera and inside the image."""
    cam = transform_points(invert_transform(camera.T_ego_cam), corners)
    points = [cam[cam[:, 2] >= NEAR]]
    a, b = cam[BOX_EDGES[:, 0]], cam[BOX_EDGES[:, 1]]
    crossing = (a[:, 2] >= NEAR) != (b[:, 2] >= NEAR)
    if crossing.any():  # the edges through the near plane end on it
        a, b = a[crossing], b[crossing]
        s = (NEAR - a[:, 2]) / (b[:, 2] - a[:, 2])
        points.append(a + s[:, None] * (b - a))
    front = np.concatenate(points)
    if not len(front):
        return None
    uv, _ = project(front, camera.K)
    lo, hi = np.array([-0.5, -0.5]), np.array([camera.width - 0.5, camera.height - 0.5])
    x0, y0 = np.maximum(uv.min(0), lo)
    x1, y1 = np.minimum(uv.max(0), hi)
    return np.array([x0, y0, x1, y1]) if x1 > x0 and y1 > y0 else None


def import_scene(ds: Dataset, scene: dict, out: Path, index: Index | None = None, progress=None) -> Path:
    """One scene as the log ``out / <scene name>``; ``progress()`` after each frame."""
    index = index or Index(ds)
    samples = ds.samples(scene)
    rig = _rig(ds, index, samples[0])
    track_ids: dict[str, int] = {}
    path = Path(out) / scene["name"]
    source = {
        "kind": "nuscenes", "version": ds.version, "scene": scene["name"], "scene_token": scene["token"],
        "sample_tokens": [sample["token"] for sample in samples],  # results files name frames by them
    }  # fmt: skip
    for sample in samples:
        t = sample["timestamp"]
        # Microseconds since 1970; 1e17 is past the year 5000.
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 <= t < 1e17:
            raise UserError(
                f"{ds.root / ds.version}/sample.json: {sample['token']}: timestamp: expected microseconds "
                f"since 1970, got {t!r}"
            )
    with LogWriter(path, rig, name=scene["name"], source=source) as writer:
        for i, sample in enumerate(samples):
            data = index.keyframes.get(sample["token"], {})
            missing = [c for c in rig.camera_names if c not in data]
            if missing:
                raise UserError(f"{scene['name']}: sample {sample['token']} has no keyframe of {', '.join(missing)}")
            anchor = data.get(LIDAR) or data[rig.camera_names[0]]
            T_world_ego = pose(ds.tables["ego_pose"][anchor["ego_pose_token"]])
            images = {c: _camera_image(ds.root / data[c]["filename"], rig.camera(c)) for c in rig.camera_names}
            lidar = None
            if rig.T_ego_lidar is not None and LIDAR in data:
                raw = np.frombuffer(_read(ds.root / data[LIDAR]["filename"]), np.float32)
                if raw.size % 5:
                    raise UserError(f"{ds.root / data[LIDAR]['filename']}: expected float32 x, y, z, intensity, ring")
                raw = raw.reshape(-1, 5)
                xyz = transform_points(rig.T_ego_lidar, raw[:, :3])
                lidar = np.concatenate([xyz, np.clip(raw[:, 3:4] / 255.0, 0, 1)], 1).astype(np.float32)
            boxes, flat = _boxes(ds, index.annotations.get(sample["token"], []), T_world_ego, track_ids)
            planes = {}
            for camera in rig.cameras:
                planes[camera.name] = [
                    {"track_id": b["track_id"], "class": b["class"], "xyxy": [round(float(v), 3) for v in xyxy]}
                    for b, corners in zip(boxes, box_corners(flat) if len(flat) else [])
                    if (xyxy := boxes_2d(corners, camera)) is not None
                ]
            writer.add_frame(
                index=i,
                timestamp=(sample["timestamp"] - samples[0]["timestamp"]) / 1e6,
                T_world_ego=T_world_ego,
                boxes=boxes,
                images=None,
                jpegs=images,
                lidar=lidar,
                boxes_2d=planes,
            )
            if progress:
                progress()
    return path


def _camera_image(path: Path, camera: Camera) -> bytes:
    """The JPEG file of ``camera``, checked: it decodes, at the size ``sample_data`` gives."""
    from model.data.codecs import read_jpeg

    data = _read(path)
    shape = read_jpeg(path).shape[:2]
    if shape != (camera.height, camera.width):
        raise UserError(
            f"{path}: image is {shape[1]}x{shape[0]}, sample_data says {camera.width}x{camera.height} for {camera.name}"
        )
    return data


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as e:
        raise UserError(f"{path}: cannot read ({e.strerror})") from None


def _count(ann: dict, key: str) -> int:
    """``ann[key]`` as a count (an integer >= 0); anything else is a one-line error naming it."""
    n = ann[key]
    if isinstance(n, float) and n.is_integer():
        n = int(n)
    if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n < 2**63:
        raise UserError(f"sample_annotation {ann.get('token')!r}: {key}: expected an integer >= 0, got {n!r}")
    return n


def _boxes(ds: Dataset, annotations: list[dict], T_world_ego: np.ndarray, track_ids: dict) -> tuple[list, np.ndarray]:
    """The manifest boxes (ego frame) of a sample's annotations, and the same as ``[N, 7]``."""
    T_ego_world = invert_transform(T_world_ego)
    out, flat = [], []
    for ann in sorted(annotations, key=lambda a: a["token"]):
        instance = ds.tables["instance"][ann["instance_token"]]
        category = ds.tables["category"][instance["category_token"]]["name"]
        cls = class_of(category)
        if cls is None:
            continue
        track = track_ids.setdefault(ann["instance_token"], len(track_ids) + 1)
        T = T_ego_world @ pose(ann)
        w, l, h = (float(v) for v in ann["size"])
        if not all(0 < v < 1e4 for v in (w, l, h)):
            raise UserError(f"sample_annotation {ann.get('token')!r}: size: expected three positive lengths (w, l, h)")
        center, yaw = T[:3, 3], float(yaw_of_rotation(T[:3, :3]))
        box = {
            "track_id": track,
            "class": cls,
            "subtype": category.split(".")[-1],
            "center": [round(float(v), 6) for v in center],
            "size": [round(l, 6), round(w, 6), round(h, 6)],
            "yaw": round(yaw, 6),
        }
        if ann.get("num_lidar_pts") is not None:
            box["lidar_points"] = _count(ann, "num_lidar_pts")
        visibility = VISIBILITY.get(str(ann.get("visibility_token", "")))
        if visibility is not None:
            box["visibility"] = visibility
        out.append(box)
        flat.append([*center, l, w, h, yaw])
    return out, np.asarray(flat, float).reshape(-1, 7)


# --- nuScenes out ---------------------------------------------------------------------------------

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


def _token(*parts) -> str:
    return hashlib.sha1("/".join(str(p) for p in parts).encode()).hexdigest()[:32]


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
    t["category"] = [{"token": _token("category", c), "name": c, "description": c} for c in categories]
    t["attribute"] = [{"token": _token("attribute", "none"), "name": "none", "description": "unused"}]
    (root / "maps").mkdir(parents=True)
    _, png = cv2.imencode(".png", np.zeros((1, 1), np.uint8))
    (root / "maps" / "blank.png").write_bytes(png.tobytes())
    t["map"] = [{"token": "blank", "log_tokens": [], "category": "semantic_prior", "filename": "maps/blank.png"}]
    for log in logs:
        log_token = _token(log.name, "log")
        t["map"][0]["log_tokens"].append(log_token)
        t["log"].append({"token": log_token, "logfile": log.name, "vehicle": "priorlens", "date_captured": "",
                         "location": "priorlens"})  # fmt: skip
        sensors = [(c.name, "camera", c.T_ego_cam, c.K.tolist()) for c in log.rig.cameras]
        has_lidar = any(f.lidar_file for f in log.frames)
        T_ego_lidar = log.rig.T_ego_lidar if log.rig.T_ego_lidar is not None else np.eye(4)
        if has_lidar:
            sensors.append((LIDAR, "lidar", T_ego_lidar, []))
        calibrated = {}
        for channel, modality, T, K in sensors:
            if not any(s["channel"] == channel for s in t["sensor"]):
                t["sensor"].append({"token": _token("sensor", channel), "channel": channel, "modality": modality})
            sensor_token = next(s["token"] for s in t["sensor"] if s["channel"] == channel)
            calibrated[channel] = _token(log.name, "calibrated_sensor", channel)
            t["calibrated_sensor"].append(
                {"token": calibrated[channel], "sensor_token": sensor_token, **_pose_record(T), "camera_intrinsic": K}
            )
        samples = sample_tokens(log)  # the results files' names of the frames
        scene_token = _token(log.name, "scene")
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
            ego_token = _token(log.name, "ego_pose", frame.index)
            t["ego_pose"].append({"token": ego_token, "timestamp": stamp, **_pose_record(frame.T_world_ego)})
            for channel, modality, _, _ in sensors:
                if modality == "camera":
                    name = f"samples/{channel}/{log.name}__{channel}__{frame.index:06d}.jpg"
                    data = (Path(log.path) / frame.image_files[channel]).read_bytes()
                    camera = log.rig.camera(channel)
                    size = (camera.width, camera.height)
                else:
                    points = frame.lidar()
                    if not len(points):
                        continue
                    xyz = transform_points(invert_transform(T_ego_lidar), points[:, :3])
                    ring = np.zeros((len(points), 1))
                    raw = np.concatenate([xyz, points[:, 3:4] * 255.0, ring], 1).astype(np.float32)
                    name = f"samples/{channel}/{log.name}__{channel}__{frame.index:06d}.pcd.bin"
                    data, size = raw.tobytes(), (0, 0)
                path = root / name
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(data)
                t["sample_data"].append({
                    "token": _token(log.name, "sample_data", channel, frame.index), "sample_token": samples[k],
                    "ego_pose_token": ego_token, "calibrated_sensor_token": calibrated[channel], "timestamp": stamp,
                    "fileformat": "jpg" if modality == "camera" else "pcd", "is_key_frame": True,
                    "height": size[1], "width": size[0], "filename": name, "prev": "", "next": "",
                })  # fmt: skip
            inside = _lidar_counts(frame) if (frame.lidar_points < 0).any() else None  # only where unknown
            for j in range(len(frame.boxes)):
                cls = CLASS_NAMES[int(frame.classes[j])]
                track = int(frame.track_ids[j])
                category = CATEGORY_OF.get((cls, frame.subtypes[j]), DEFAULT_CATEGORY[cls])
                if track not in instances:
                    instances[track] = {"token": _token(log.name, "instance", track),
                                        "category_token": _token("category", category), "nbr_annotations": 0,
                                        "first_annotation_token": "", "last_annotation_token": ""}  # fmt: skip
                    t["instance"].append(instances[track])
                x, y, z, l, w, h, yaw = (float(v) for v in frame.boxes[j])
                T_box = frame.T_world_ego @ make_transform(rotation_z(yaw), np.array([x, y, z]))
                ann = {"token": _token(log.name, "annotation", frame.index, track), "sample_token": samples[k],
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


# --- results files ------------------------------------------------------------------------------

#: The detection benchmark's class names and the class each becomes (the others are left out).
RESULT_CLASSES = {
    "car": "vehicle", "truck": "vehicle", "bus": "vehicle", "trailer": "vehicle", "construction_vehicle": "vehicle",
    "pedestrian": "human",
    "motorcycle": None, "bicycle": None, "traffic_cone": None, "barrier": None,
}  # fmt: skip
#: The benchmark's limit of boxes per sample.
MAX_RESULT_BOXES = 500


def sample_tokens(log) -> list[str]:
    """The nuScenes sample token of each frame of ``log``: the imported sample's, or for our own
    logs the token :func:`export_logs` gives it."""
    tokens = log.source.get("sample_tokens") if isinstance(log.source, dict) else None
    if isinstance(tokens, list) and len(tokens) == len(log.frames):
        return [str(t) for t in tokens]
    return [_token(log.name, "sample", f.index) for f in log.frames]


def frames_by_token(logs: list) -> dict:
    """Sample token -> ``(log, frame)`` for every frame of ``logs`` (:func:`sample_tokens`)."""
    return {token: (log, frame) for log in logs for frame, token in zip(log.frames, sample_tokens(log))}


def read_results(path: str | Path, logs: list) -> dict[tuple[str, int], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """A nuScenes results file's boxes for the frames of ``logs``, in each frame's ego frame:
    ``(str(frame.log_dir), frame index) -> (boxes [N, 7], scores [N], class ids [N])``; frames the file
    has no entry for get none. One-line errors name the file and the field."""
    from model.classes import CLASS_IDS

    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except OSError as e:
        raise UserError(f"{path}: cannot read ({e.strerror})") from None
    except ValueError as e:
        raise UserError(f"{path}: not JSON ({e})") from None
    results = doc.get("results") if isinstance(doc, dict) else None
    if not isinstance(results, dict):
        raise UserError(f"{path}: results: expected an object of sample token -> list of boxes")
    frames = frames_by_token(logs)
    unknown = [t for t in results if t not in frames]
    if unknown:
        raise UserError(f"{path}: results.{unknown[0]}: a sample token of none of the logs ({len(unknown)} such)")
    out = {}
    for token, boxes in results.items():
        log, frame = frames[token]
        where = f"{path}: results.{token}"
        if not isinstance(boxes, list):
            raise UserError(f"{where}: expected a list of boxes")
        if len(boxes) > MAX_RESULT_BOXES:
            raise UserError(f"{where}: {len(boxes)} boxes, the benchmark allows at most {MAX_RESULT_BOXES}")
        T_ego_world = invert_transform(frame.T_world_ego)
        rows, scores, classes = [], [], []
        for i, box in enumerate(boxes):
            name = box.get("detection_name") if isinstance(box, dict) else None
            if not isinstance(name, str) or name not in RESULT_CLASSES:
                raise UserError(
                    f"{where}[{i}].detection_name: expected one of {', '.join(RESULT_CLASSES)}, got {name!r}"
                )
            try:
                t = np.asarray(box["translation"], float).reshape(3)
                w, l, h = np.asarray(box["size"], float).reshape(3)
                q = np.asarray(box["rotation"], float).reshape(4)
                score = float(box["detection_score"])
            except (KeyError, TypeError, ValueError):
                raise UserError(
                    f"{where}[{i}]: expected translation [3], size [3], rotation [4], detection_score"
                ) from None
            values = np.concatenate([t, [w, l, h], q, [score]])
            if not np.isfinite(values).all() or min(w, l, h) <= 0 or not 0 < np.abs(q).max() < 1e6:
                raise UserError(
                    f"{where}[{i}]: expected finite numbers, positive sizes and a rotation quaternion of non-zero, "
                    "moderate norm"
                )
            if RESULT_CLASSES[name] is None:
                continue
            T = T_ego_world @ make_transform(rotation_from_wxyz(q), t)
            rows.append([*T[:3, 3], l, w, h, float(yaw_of_rotation(T[:3, :3]))])
            scores.append(score)
            classes.append(CLASS_IDS[RESULT_CLASSES[name]])
        out[(str(frame.log_dir), frame.index)] = (
            np.asarray(rows, float).reshape(-1, 7),
            np.asarray(scores, float),
            np.asarray(classes, np.int64),
        )
    return out


#: The detection benchmark's name our classes are written as.
RESULT_NAME = {"vehicle": "car", "human": "pedestrian"}


def results_document(logs: list, predictions: dict) -> dict:
    """A nuScenes results file of ``predictions``: ``(log folder, frame index) -> (boxes [N, 7],
    scores [N], class ids [N])`` in each frame's ego frame, moved into the global frame, sizes
    w, l, h; every frame of ``logs`` has an entry (empty without predictions)."""
    results = {}
    for log in logs:
        for frame, token in zip(log.frames, sample_tokens(log)):
            boxes, scores, classes = predictions.get((str(frame.log_dir), frame.index), (np.zeros((0, 7)), [], []))
            out = []
            for b, score, cls in list(zip(boxes, scores, classes))[:MAX_RESULT_BOXES]:
                T = frame.T_world_ego @ make_transform(rotation_z(float(b[6])), np.asarray(b[:3], float))
                out.append({
                    "sample_token": token, "translation": [float(v) for v in T[:3, 3]],
                    "size": [float(b[4]), float(b[3]), float(b[5])],
                    "rotation": [float(v) for v in quaternion_wxyz(T[:3, :3])], "velocity": [0.0, 0.0],
                    "detection_name": RESULT_NAME[CLASS_NAMES[int(cls)]], "detection_score": float(score),
                    "attribute_name": "",
                })  # fmt: skip
            results[token] = out
    meta = {"use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False, "use_external": False}
    return {"meta": meta, "results": results}
