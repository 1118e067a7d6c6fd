"""Reading a log: the validating parser of its manifest and the discovery of log folders. Every
problem is a :class:`LogFormatError` whose message is one line naming the file and the field."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from model.classes import CLASS_IDS, CLASS_NAMES
from model.data.codecs import (
    DEPTH_SCALE,
    FORMAT_NAME,
    FORMAT_VERSIONS,
    MANIFEST,
    LogFormatError,
    log_file,
    read_bytes,
)
from model.data.records import Boxes2D, Camera, CameraPose, Frame, Log, Rig
from model.geometry import is_rotation
from model.jsonio import parse_json

_NOT_SHOWN = object()  # ``got`` of a failure that shows no value (JSON null is a value worth showing)


_MAX_INTEGER = 2**63 - 1  # what an int64 array holds
_MAX_NUMBER = 1e300  # larger JSON integers do not fit a float


def _json_number_or_null(v: Any) -> bool:
    if v is None or isinstance(v, float):
        return True
    return isinstance(v, int) and not isinstance(v, bool) and abs(v) <= _MAX_NUMBER


class _Fields:
    """Typed access to manifest fields with one-line errors naming ``file: field``."""

    def __init__(self, file: Path):
        self.file = file

    def fail(self, where: str, expected: str, got: Any = _NOT_SHOWN) -> None:
        shown = "" if got is _NOT_SHOWN else f", got {json.dumps(got)[:80]}"
        raise LogFormatError(f"{self.file}: {where}: expected {expected}{shown}")

    def get(self, obj: dict, key: str, where: str) -> Any:
        if not isinstance(obj, dict) or key not in obj:
            self.fail(f"{where}.{key}" if where else key, "a value (field is missing)")
        return obj[key]

    def number(self, value: Any, where: str) -> float:
        # `not abs(v) <= max` also refuses NaN and infinity.
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not abs(value) <= _MAX_NUMBER:
            self.fail(where, "a finite number", value)
        return float(value)

    def integer(self, value: Any, where: str, minimum: int | None = None) -> int:
        wrong = isinstance(value, bool) or not isinstance(value, int)
        if wrong or abs(value) > _MAX_INTEGER or (minimum is not None and value < minimum):
            self.fail(where, "an integer" + (f" >= {minimum}" if minimum is not None else "") + " (64-bit)", value)
        return int(value)

    def matrix(self, value: Any, where: str, shape: tuple[int, int]) -> np.ndarray:
        rows_ok = (
            isinstance(value, list)
            and len(value) == shape[0]
            and all(isinstance(r, list) and len(r) == shape[1] for r in value)
        )
        # JSON numbers only (numpy would also take true, "1.0" or integers beyond float); null,
        # NaN and infinity pass here and are refused as not finite below.
        if not rows_ok or not all(_json_number_or_null(v) for r in value for v in r):
            self.fail(where, f"a {shape[0]}x{shape[1]} matrix of numbers", value)
        arr = np.array([[np.nan if v is None else v for v in r] for r in value], dtype=np.float64)
        if not np.all(np.isfinite(arr)):
            self.fail(where, "finite numbers (found NaN or infinity)")
        return arr

    def transform(self, value: Any, where: str) -> np.ndarray:
        T = self.matrix(value, where, (4, 4))
        if not is_rotation(T[:3, :3]):
            self.fail(where, "a rigid transform whose rotation is orthonormal with determinant +1")
        if not np.allclose(T[3], [0, 0, 0, 1]):
            self.fail(where, "last row [0, 0, 0, 1]", T[3].tolist())
        return T

    def relpath(self, value: Any, where: str) -> str:
        if not isinstance(value, str) or not value:
            self.fail(where, "a file path relative to the log", value)
        if not value.isprintable():
            self.fail(where, "a file path of printable characters (no NUL or control characters)", value)
        if value.startswith("/") or value.endswith("/") or any(part in ("", ".", "..") for part in value.split("/")):
            self.fail(where, "a path inside the log folder (relative; no '..', '.', empty parts, trailing '/')", value)
        return value


def _parse_camera(f: _Fields, raw: Any, where: str) -> Camera:
    name = f.get(raw, "name", where)
    if not isinstance(name, str) or not name:
        f.fail(f"{where}.name", "a non-empty string", name)
    width = f.integer(f.get(raw, "width", where), f"{where}.width", minimum=1)
    height = f.integer(f.get(raw, "height", where), f"{where}.height", minimum=1)
    K = f.matrix(f.get(raw, "K", where), f"{where}.K", (3, 3))
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        f.fail(f"{where}.K", "positive focal lengths and last row [0, 0, 1]", K.tolist())
    T = f.transform(f.get(raw, "T_ego_cam", where), f"{where}.T_ego_cam")
    return Camera(name=name, K=K, width=width, height=height, T_ego_cam=T)


def _parse_rig(f: _Fields, raw: Any) -> Rig:
    cams_raw = f.get(raw, "cameras", "rig")
    if not isinstance(cams_raw, list) or not cams_raw:
        f.fail("rig.cameras", "a non-empty list of cameras", cams_raw)
    cams = tuple(_parse_camera(f, c, f"rig.cameras[{i}]") for i, c in enumerate(cams_raw))
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        f.fail("rig.cameras", "unique camera names", names)
    lidar = raw.get("T_ego_lidar") if isinstance(raw, dict) else None
    T_lidar = None if lidar is None else f.transform(lidar, "rig.T_ego_lidar")
    return Rig(cameras=cams, T_ego_lidar=T_lidar)


def _parse_box(f: _Fields, raw: Any, where: str) -> tuple:
    track = f.integer(f.get(raw, "track_id", where), f"{where}.track_id", minimum=1)
    cls = f.get(raw, "class", where)
    if not isinstance(cls, str) or cls not in CLASS_IDS:
        f.fail(f"{where}.class", f"one of {list(CLASS_NAMES)}", cls)
    center = f.get(raw, "center", where)
    if not isinstance(center, list) or len(center) != 3:
        f.fail(f"{where}.center", "three numbers [x, y, z] in metres", center)
    c = [f.number(v, f"{where}.center") for v in center]
    size = f.get(raw, "size", where)
    if not isinstance(size, list) or len(size) != 3:
        f.fail(f"{where}.size", "three numbers [l, w, h] in metres", size)
    s = [f.number(v, f"{where}.size") for v in size]
    if min(s) <= 0:
        f.fail(f"{where}.size", "positive [l, w, h]", size)
    yaw = f.number(f.get(raw, "yaw", where), f"{where}.yaw")
    subtype = raw.get("subtype", CLASS_NAMES[CLASS_IDS[cls]])
    vis = raw.get("visibility")
    vis = float("nan") if vis is None else f.number(vis, f"{where}.visibility")
    npts = raw.get("lidar_points")
    npts = -1 if npts is None else f.integer(npts, f"{where}.lidar_points", minimum=0)
    return (c + s + [yaw], CLASS_IDS[cls], track, str(subtype), vis, npts)


def _parse_boxes_2d(f: _Fields, raw: Any, where: str, width: int, height: int) -> Boxes2D:
    if not isinstance(raw, list):
        f.fail(where, "a list of 2D boxes", raw)
    if not raw:
        return Boxes2D.empty()
    tracks, classes, xyxy, frac, pix = [], [], [], [], []
    for j, b in enumerate(raw):
        w = f"{where}[{j}]"
        tracks.append(f.integer(f.get(b, "track_id", w), f"{w}.track_id", minimum=1))
        cls = f.get(b, "class", w)
        if not isinstance(cls, str) or cls not in CLASS_IDS:
            f.fail(f"{w}.class", f"one of {list(CLASS_NAMES)}", cls)
        classes.append(CLASS_IDS[cls])
        box = f.get(b, "xyxy", w)
        if not isinstance(box, list) or len(box) != 4:
            f.fail(f"{w}.xyxy", "four numbers [x0, y0, x1, y1] in pixels", box)
        x0, y0, x1, y1 = (f.number(v, f"{w}.xyxy") for v in box)
        if not (x1 > x0 and y1 > y0):
            f.fail(f"{w}.xyxy", "x1 > x0 and y1 > y0", box)
        if x0 < -0.5 - 1e-6 or y0 < -0.5 - 1e-6 or x1 > width - 0.5 + 1e-6 or y1 > height - 0.5 + 1e-6:
            f.fail(f"{w}.xyxy", f"a box inside the {width}x{height} image (-0.5 .. size - 0.5)", box)
        xyxy.append([x0, y0, x1, y1])
        vf = b.get("visible_fraction")
        frac.append(float("nan") if vf is None else f.number(vf, f"{w}.visible_fraction"))
        pix.append(f.integer(b.get("pixels", 0), f"{w}.pixels", minimum=0))
    return Boxes2D(
        np.array(tracks, np.int64),
        np.array(classes, np.int64),
        np.array(xyxy, np.float64),
        np.array(frac, np.float64),
        np.array(pix, np.int64),
    )


def _per_camera_files(f: _Fields, raw: Any, where: str, rig: Rig) -> dict[str, str]:
    if not isinstance(raw, dict):
        f.fail(where, "an object mapping camera name to file", raw)
    for cam in raw:
        if cam not in rig.camera_names:
            f.fail(f"{where}.{cam}", f"a camera of the rig {list(rig.camera_names)}", cam)
    return {cam: f.relpath(p, f"{where}.{cam}") for cam, p in raw.items()}


def _parse_camera_poses(f: _Fields, raw: Any, where: str, rig: Rig, version: int) -> dict[str, CameraPose]:
    """A frame's ``camera_poses`` (version 2): camera -> its own timestamp and ego pose."""
    if raw is None:
        return {}
    if version < 2:
        f.fail(where, "no camera_poses in a version 1 log (they need version 2)")
    if not isinstance(raw, dict):
        f.fail(where, "an object mapping camera name to {timestamp, T_world_ego}", raw)
    poses = {}
    for cam, pose in raw.items():
        if cam not in rig.camera_names:
            f.fail(f"{where}.{cam}", f"a camera of the rig {list(rig.camera_names)}", cam)
        ts = f.number(f.get(pose, "timestamp", f"{where}.{cam}"), f"{where}.{cam}.timestamp")
        T = f.transform(f.get(pose, "T_world_ego", f"{where}.{cam}"), f"{where}.{cam}.T_world_ego")
        poses[cam] = CameraPose(ts, T)
    return poses


def _parse_frame(f: _Fields, raw: Any, i: int, rig: Rig, log_dir: Path, version: int) -> Frame:
    where = f"frames[{i}]"
    index = f.integer(f.get(raw, "index", where), f"{where}.index", minimum=0)
    ts = f.number(f.get(raw, "timestamp", where), f"{where}.timestamp")
    T = f.transform(f.get(raw, "T_world_ego", where), f"{where}.T_world_ego")
    images = _per_camera_files(f, f.get(raw, "images", where), f"{where}.images", rig)
    missing = [c for c in rig.camera_names if c not in images]
    if missing:
        f.fail(f"{where}.images", f"an image for every camera (missing {missing})")
    boxes_raw = f.get(raw, "boxes", where)
    if not isinstance(boxes_raw, list):
        f.fail(f"{where}.boxes", "a list of boxes", boxes_raw)
    parsed = [_parse_box(f, b, f"{where}.boxes[{j}]") for j, b in enumerate(boxes_raw)]
    lidar = raw.get("lidar")
    boxes_2d = {}
    boxes_2d_raw = raw.get("boxes_2d") or {}
    if not isinstance(boxes_2d_raw, dict):
        f.fail(f"{where}.boxes_2d", "an object mapping camera name to a list of 2D boxes", boxes_2d_raw)
    for cam, lst in boxes_2d_raw.items():
        if cam not in rig.camera_names:
            f.fail(f"{where}.boxes_2d.{cam}", f"a camera of the rig {list(rig.camera_names)}", cam)
        c = rig.camera(cam)
        boxes_2d[cam] = _parse_boxes_2d(f, lst, f"{where}.boxes_2d.{cam}", c.width, c.height)
    poses = _parse_camera_poses(f, raw.get("camera_poses"), f"{where}.camera_poses", rig, version)
    return Frame(
        log_dir=log_dir,
        index=index,
        timestamp=ts,
        T_world_ego=T,
        boxes=np.array([p[0] for p in parsed], np.float64).reshape(-1, 7),
        classes=np.array([p[1] for p in parsed], np.int64),
        track_ids=np.array([p[2] for p in parsed], np.int64),
        subtypes=tuple(p[3] for p in parsed),
        visibility=np.array([p[4] for p in parsed], np.float64),
        lidar_points=np.array([p[5] for p in parsed], np.int64),
        image_files=images,
        lidar_file=None if lidar is None else f.relpath(lidar, f"{where}.lidar"),
        depth_files=_per_camera_files(f, raw.get("depth", {}), f"{where}.depth", rig),
        instance_files=_per_camera_files(f, raw.get("instances", {}), f"{where}.instances", rig),
        boxes_2d=boxes_2d,
        rig=rig.posed(T, poses),
        camera_poses=poses,
        mount_rig=rig,
    )


def read_log(path: str | Path) -> Log:
    """Read and validate a log's manifest. Images and dense files are read lazily, on access.

    Raises :class:`LogFormatError` with one line naming the file and field on any problem.
    """
    log_dir = Path(path)
    manifest = log_dir / MANIFEST
    if not log_dir.is_dir():
        raise LogFormatError(f"{log_dir}: not a log folder (expected a folder with {MANIFEST})")
    if not manifest.is_file():
        raise LogFormatError(f"{manifest}: manifest is missing (not a priorlens log?)")
    raw = parse_json(read_bytes(log_file(log_dir, MANIFEST)), manifest, LogFormatError)  # not a link out
    f = _Fields(manifest)
    if not isinstance(raw, dict):
        f.fail("(top level)", "a JSON object")
    if raw.get("format") != FORMAT_NAME:
        f.fail("format", f'"{FORMAT_NAME}"', raw.get("format"))
    version = raw.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version not in FORMAT_VERSIONS:
        read = " or ".join(map(str, FORMAT_VERSIONS))
        f.fail("version", f"schema version {read} (this priorlens reads these only)", version)
    # The format fixes the depth encoding; a log that says otherwise would be read wrongly.
    if raw.get("depth_scale", DEPTH_SCALE) != DEPTH_SCALE:
        f.fail(
            "depth_scale", f"{DEPTH_SCALE:g} (the format stores depth as metres * {DEPTH_SCALE:g})", raw["depth_scale"]
        )
    rig = _parse_rig(f, f.get(raw, "rig", ""))
    frames_raw = f.get(raw, "frames", "")
    if not isinstance(frames_raw, list) or not frames_raw:
        f.fail("frames", "a non-empty list of frames", frames_raw)
    frames = [_parse_frame(f, fr, i, rig, log_dir, version) for i, fr in enumerate(frames_raw)]
    indices = [fr.index for fr in frames]
    if indices != sorted(set(indices)):
        f.fail("frames[].index", "strictly increasing frame indices")
    if rig.T_ego_lidar is None and any(fr.lidar_file is not None for fr in frames):
        f.fail("rig.T_ego_lidar", "the lidar mount (frames have lidar sweeps)")
    name = raw.get("name", log_dir.name)
    if not isinstance(name, str) or not name:
        f.fail("name", "a non-empty string", name)
    source = raw.get("source", {})
    if not isinstance(source, dict):
        f.fail("source", "an object (free-form provenance)", source)
    return Log(path=log_dir, name=name, rig=rig, frames=frames, source=source)


def find_logs(paths: list[str]) -> list[Path]:
    """Log folders named by ``paths``: each is a log (holds the manifest) or a folder of logs.

    Hidden sub-folders are skipped: ``LogWriter`` stages unfinished logs in ``.NAME.*.staging``.
    """
    found = []
    for arg in paths:
        path = Path(arg)
        if (path / MANIFEST).is_file():
            found.append(path)
            continue
        if not path.is_dir():
            raise LogFormatError(f"{path}: no such folder")
        inner = [p for p in sorted(path.iterdir()) if not p.name.startswith(".") and (p / MANIFEST).is_file()]
        if not inner:
            raise LogFormatError(f"{path}: no log found (a log is a folder with {MANIFEST}, or a folder of such)")
        found.extend(inner)
    return found


def open_logs(paths: list[str]) -> list[Log]:
    """The logs named by ``paths`` (see :func:`find_logs`), manifests validated."""
    return [read_log(p) for p in find_logs(paths)]
