"""nuScenes in: a dataset in the devkit's on-disk layout becomes priorlens logs, one per scene.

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

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.data.log import Camera, LogWriter, Rig
from model.errors import UserError
from model.geometry import (
    BOX_EDGES,
    box_corners,
    invert_transform,
    make_transform,
    project,
    rotation_from_wxyz,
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
    """The 4x4 transform of a ``translation`` and a ``rotation`` (w, x, y, z)."""
    return make_transform(rotation_from_wxyz(np.asarray(record["rotation"], float)), np.asarray(record["translation"]))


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
        scenes = sorted(self.tables["scene"].values(), key=lambda s: s["name"])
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
            self.channel[cs["token"]] = (sensor["channel"], sensor["modality"])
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
        K = np.asarray(cs["camera_intrinsic"], float)
        cameras.append(Camera(channel, K, int(sd["width"]), int(sd["height"]), pose(cs)))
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
    source = {"kind": "nuscenes", "version": ds.version, "scene": scene["name"], "scene_token": scene["token"]}
    with LogWriter(path, rig, name=scene["name"], source=source) as writer:
        for i, sample in enumerate(samples):
            data = index.keyframes.get(sample["token"], {})
            missing = [c for c in rig.camera_names if c not in data]
            if missing:
                raise UserError(f"{scene['name']}: sample {sample['token']} has no keyframe of {', '.join(missing)}")
            anchor = data.get(LIDAR) or data[rig.camera_names[0]]
            T_world_ego = pose(ds.tables["ego_pose"][anchor["ego_pose_token"]])
            images = {c: _read(ds.root / data[c]["filename"]) for c in rig.camera_names}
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


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as e:
        raise UserError(f"{path}: cannot read ({e.strerror})") from None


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
        center, yaw = T[:3, 3], float(yaw_of_rotation(T[:3, :3]))
        box = {
            "track_id": track,
            "class": cls,
            "subtype": category.split(".")[-1],
            "center": [round(float(v), 4) for v in center],
            "size": [round(l, 4), round(w, 4), round(h, 4)],
            "yaw": round(yaw, 6),
        }
        if ann.get("num_lidar_pts") is not None:
            box["lidar_points"] = int(ann["num_lidar_pts"])
        visibility = VISIBILITY.get(str(ann.get("visibility_token", "")))
        if visibility is not None:
            box["visibility"] = visibility
        out.append(box)
        flat.append([*center, l, w, h, yaw])
    return out, np.asarray(flat, float).reshape(-1, 7)
