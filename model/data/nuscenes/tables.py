"""The tables of a nuScenes version folder, read as plain JSON (the devkit pins numpy<2 and is
never imported here): the records by token, what the import looks up per sample, and the
conventions both directions share.

A dataroot is someone else's: every table is read through :mod:`model.files` (regular files,
bounded, inside the dataroot) and :mod:`model.jsonio`; every record has a string token of its
own; every token a record names must be in its table (the devkit fails on a dangling one too);
a scene's samples are walked with cycle detection; a sample has at most one keyframe per
channel. Each problem is one line naming the table, the record and the field.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.errors import UserError, shown
from model.files import inside, read_json
from model.geometry import make_transform, rotation_from_wxyz
from model.jsonio import numbers
from model.naming import safe_name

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
#: Most bytes one table may hold (v1.0-trainval's largest, sample_data.json, has about 400 MB).
MAX_TABLE_BYTES = 2 * 2**30
#: The tokens each table's records name: (table, field, the table the token must be in).
REFERENCES = (
    ("calibrated_sensor", "sensor_token", "sensor"),
    ("sample_data", "calibrated_sensor_token", "calibrated_sensor"),
    ("sample_data", "sample_token", "sample"),
    ("sample_data", "ego_pose_token", "ego_pose"),
    ("sample", "scene_token", "scene"),
    ("sample_annotation", "sample_token", "sample"),
    ("sample_annotation", "instance_token", "instance"),
    ("instance", "category_token", "category"),
)


def stable_token(*parts) -> str:
    """A 32-hex-digit token made from ``parts`` (the export's tokens, stable across runs)."""
    return hashlib.sha1("/".join(str(p) for p in parts).encode()).hexdigest()[:32]


def class_of(category: str) -> str | None:
    for prefix, cls in CLASS_OF_CATEGORY:
        if category.startswith(prefix):
            return cls
    return None


def vector(value, n: int, where: str, bound: float = 1e15) -> np.ndarray:
    """:func:`model.jsonio.numbers` as ``[n]`` float64."""
    return np.array(numbers(value, n, bound, where), np.float64)


def pose(record: dict, where: str = "record") -> np.ndarray:
    """The 4x4 transform of a ``translation`` and a ``rotation`` (w, x, y, z); a one-line error
    (naming ``where`` and the record's token) unless both are flat lists of finite numbers,
    moderate in size, the quaternion's norm well away from 0."""
    name = f"{where} {record.get('token')!r}"
    t = vector(record.get("translation"), 3, f"{name}: translation")
    q = vector(record.get("rotation"), 4, f"{name}: rotation")
    if np.abs(t).max() >= 1e7 or not 1e-6 < np.abs(q).max() < 1e6:
        raise UserError(f"{name}: translation, rotation: expected moderate numbers and a non-zero quaternion")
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
        if not isinstance(version, str) or not version or "/" in version or version.startswith("."):
            raise UserError(f"--version: expected the name of a version folder such as v1.0-mini, got {version!r}")
        folder = root / version
        if not folder.is_dir():
            raise UserError(f"{folder}: no such folder (expected the {version} tables of a nuScenes dataroot)")
        tables = {}
        for name in READ:
            path = folder / f"{name}.json"
            if not path.exists() and not path.is_symlink():
                raise UserError(f"{path}: missing (a nuScenes version folder holds {', '.join(TABLES)})")
            rows = read_json(inside(root, f"{version}/{name}.json", "the dataroot's tables"), MAX_TABLE_BYTES)
            tables[name] = _by_token(path, rows)
        ds = cls(root, version, tables)
        ds._check_references()
        return ds

    def table(self, name: str) -> Path:
        """The file of table ``name`` (for messages)."""
        return self.root / self.version / f"{name}.json"

    def pose(self, table: str, token: str) -> np.ndarray:
        """:func:`pose` of the record ``token`` of ``table``, its errors naming the table."""
        return pose(self.tables[table][token], str(self.table(table)))

    def file(self, sample_data: dict) -> Path:
        """The file a ``sample_data`` record names, inside the dataroot (:func:`model.files.inside`:
        no absolute path, no ``..``, no symlink out of it)."""
        where = f"{self.table('sample_data')} record {sample_data['token']!r} filename"
        return inside(self.root, sample_data.get("filename"), where)

    def _check_references(self) -> None:
        """Every token a record names is in its table; one line for the first that is not."""
        for table, field, target in REFERENCES:
            rows, targets = self.tables[table], self.tables[target]
            bad = [r for r in rows.values() if not isinstance(r.get(field), str) or r[field] not in targets]
            if bad:
                r, count = bad[0], f" ({len(bad)} such records)" if len(bad) > 1 else ""
                value = r.get(field)
                if field not in r:
                    said = f"has no {field}"
                elif not isinstance(value, str):
                    said = f"{field}: expected a token, got {shown(value)}"
                else:
                    said = f"{field} {shown(value)} is not in {target}.json"
                raise UserError(f"{self.table(table)}: record {r['token']!r} {said}{count}")

    def scenes(self, names: list[str] | None = None) -> list[dict]:
        """The scenes to import (every one by default, else those ``names``), sorted by name. A
        name must be text without control characters; the log folder it becomes is
        :func:`model.naming.safe_name` of it."""
        where = self.table("scene")
        for s in self.tables["scene"].values():
            name = s.get("name")
            if not isinstance(name, str) or not name.strip() or not name.isprintable():
                raise UserError(f"{where}: record {s['token']!r}: name: expected a printable name, got {shown(name)}")
        scenes = sorted(self.tables["scene"].values(), key=lambda s: s["name"])
        if not scenes:
            raise UserError(f"{where}: no scenes")
        if not names:
            return scenes
        by_name = {s["name"]: s for s in scenes}
        unknown = [n for n in names if n not in by_name]
        if unknown:
            have = ", ".join(by_name) or "none"
            raise UserError(f"--scenes: no scene {', '.join(unknown)} in {self.version} (scenes: {have})")
        return [by_name[n] for n in dict.fromkeys(names)]

    def samples(self, scene: dict) -> list[dict]:
        """The scene's samples in order: from ``first_sample_token`` along ``next``, each one of
        this scene, none twice (a cycle), ending at ``last_sample_token``."""
        where = f"{self.table('sample')}: scene {scene['name']!r}"
        samples, out, seen = self.tables["sample"], [], set()
        token = scene.get("first_sample_token")
        while token != "":
            if not isinstance(token, str) or token not in samples:
                raise UserError(f"{where}: sample {shown(token)} is not in sample.json")
            if token in seen:
                raise UserError(f"{where}: the samples' next tokens form a cycle at {token!r}")
            seen.add(token)
            sample = samples[token]
            if sample["scene_token"] != scene["token"]:
                raise UserError(f"{where}: sample {token!r} belongs to scene {sample['scene_token']!r}")
            out.append(sample)
            token = sample.get("next", "")
        if not out:
            raise UserError(f"{where}: no samples (first_sample_token is empty)")
        last = scene.get("last_sample_token")
        if isinstance(last, str) and last and last != out[-1]["token"]:
            raise UserError(f"{where}: the samples end at {out[-1]['token']!r}, last_sample_token says {last!r}")
        return out


def _by_token(path: Path, rows) -> dict[str, dict]:
    """The records of a table by token; each must be an object with a string token of its own."""
    if not isinstance(rows, list):
        raise UserError(f"{path}: expected a JSON list of records")
    out: dict[str, dict] = {}
    for i, r in enumerate(rows):
        token = r.get("token") if isinstance(r, dict) else None
        if not isinstance(token, str) or not token:
            raise UserError(f"{path}: [{i}]: expected a record with a string 'token'")
        if token in out:
            raise UserError(f"{path}: token {shown(token)} names two records; each needs its own")
        out[token] = r
    return out


class Index:
    """What the import looks up per sample: keyframe sample_data by channel, annotations."""

    def __init__(self, ds: Dataset):
        t = ds.tables
        self.channel = {}
        for cs in t["calibrated_sensor"].values():
            sensor = t["sensor"][cs["sensor_token"]]
            channel = sensor.get("channel")
            if not isinstance(channel, str) or not channel or safe_name(channel, "") != channel:
                raise UserError(f"{ds.table('sensor')}: record {sensor['token']!r}: channel: expected a name such "
                                f"as CAM_FRONT (letters, digits, . _ -), got {shown(channel)}")  # fmt: skip
            if sensor.get("modality") not in ("camera", "lidar", "radar"):
                raise UserError(f"{ds.table('sensor')}: record {sensor['token']!r}: modality: expected camera, "
                                f"lidar or radar, got {shown(sensor.get('modality'))}")  # fmt: skip
            self.channel[cs["token"]] = (channel, sensor["modality"])
        self.keyframes: dict[str, dict[str, dict]] = {}
        for sd in t["sample_data"].values():
            key = sd.get("is_key_frame", True)
            if not isinstance(key, bool):
                raise UserError(f"{ds.table('sample_data')}: record {sd['token']!r}: is_key_frame: expected true or "
                                f"false, got {shown(key)}")  # fmt: skip
            if key:
                channel, _ = self.channel[sd["calibrated_sensor_token"]]
                frames = self.keyframes.setdefault(sd["sample_token"], {})
                if channel in frames:
                    raise UserError(f"{ds.table('sample_data')}: sample {sd['sample_token']!r} has two {channel} "
                                    f"keyframes ({frames[channel]['token']!r} and {sd['token']!r})")  # fmt: skip
                frames[channel] = sd
        self.annotations: dict[str, list[dict]] = {}
        for ann in t["sample_annotation"].values():
            self.annotations.setdefault(ann["sample_token"], []).append(ann)
