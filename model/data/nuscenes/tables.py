"""The tables of a nuScenes version folder, read as plain JSON (the devkit pins numpy<2 and is
never imported here): the records by token, what the import looks up per sample, and the
conventions both directions share."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.errors import UserError
from model.geometry import (
    make_transform,
    rotation_from_wxyz,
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


def stable_token(*parts) -> str:
    """A 32-hex-digit token made from ``parts`` (the export's tokens, stable across runs)."""
    return hashlib.sha1("/".join(str(p) for p in parts).encode()).hexdigest()[:32]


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
