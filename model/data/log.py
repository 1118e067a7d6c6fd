"""The priorlens log format, version 1: reader (validating, lazy images) and atomic writer.

A log is a directory::

    LOG/manifest.json                  rig, frames, ground truth (docs/log-format.md)
    LOG/images/<camera>/<index>.jpg    one JPEG per camera and frame
    LOG/lidar/<index>.npy              optional lidar points, ego frame
    LOG/depth/<camera>/<index>.png     optional camera z-depth, uint16, metres * depth_scale
    LOG/instances/<camera>/<index>.png optional instance ids (track ids), uint16, 0 = no object

The manifest names every file by its path relative to the log, so importers may lay files out
differently. Every problem found is raised as :class:`LogFormatError` whose message is one line
naming the file and the field.
"""

from __future__ import annotations

import io
import json
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from model.atomic import atomic_write_text, replace_directory
from model.classes import CLASS_IDS, CLASS_NAMES
from model.errors import UserError
from model.geometry import is_rotation

FORMAT_NAME = "priorlens-log"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
#: uint16 depth PNGs store ``round(z * DEPTH_SCALE)``: 1/256 m steps, up to 255.99 m.
DEPTH_SCALE = 256.0


class LogFormatError(UserError, ValueError):
    """A log that does not follow the format; the message is one line naming file and field."""


# --- records ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Camera:
    """One camera of the rig. ``K`` [3, 3] in pixels, ``T_ego_cam`` [4, 4] camera to ego."""

    name: str
    K: np.ndarray
    width: int
    height: int
    T_ego_cam: np.ndarray


@dataclass(frozen=True)
class Rig:
    """The sensors of a log. ``T_ego_lidar`` [4, 4] is the lidar mount (None without lidar)."""

    cameras: tuple[Camera, ...]
    T_ego_lidar: np.ndarray | None = None

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def camera(self, name: str) -> Camera:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(name)


@dataclass(frozen=True)
class Boxes2D:
    """2D boxes of the visible part of objects in one camera.

    ``xyxy`` [M, 4] pixels enclosing the visible pixels (pixel centres at integers, so a box over
    columns 3..5 spans 2.5..5.5); ``visible_fraction`` [M] visible pixels over the pixels of the
    unoccluded, untruncated object; ``pixels`` [M] visible pixel count.
    """

    track_ids: np.ndarray
    classes: np.ndarray
    xyxy: np.ndarray
    visible_fraction: np.ndarray
    pixels: np.ndarray

    @staticmethod
    def empty() -> Boxes2D:
        return Boxes2D(
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            np.zeros((0, 4)),
            np.zeros(0),
            np.zeros(0, np.int64),
        )

    def __len__(self) -> int:
        return len(self.track_ids)


@dataclass
class Frame:
    """One time step of a log. Images and dense ground truth are read from disk on first use.

    ``boxes`` [N, 7] ego-frame 3D boxes ``(x, y, z, l, w, h, yaw)``; ``classes`` [N] class ids;
    ``track_ids`` [N]; ``subtypes`` N names; ``visibility`` [N] best visible fraction over the
    cameras (NaN where unknown); ``lidar_points`` [N] lidar returns inside the box (-1 unknown).
    """

    log_dir: Path
    index: int
    timestamp: float
    T_world_ego: np.ndarray
    boxes: np.ndarray
    classes: np.ndarray
    track_ids: np.ndarray
    subtypes: tuple[str, ...]
    visibility: np.ndarray
    lidar_points: np.ndarray
    image_files: dict[str, str]
    lidar_file: str | None = None
    depth_files: dict[str, str] = field(default_factory=dict)
    instance_files: dict[str, str] = field(default_factory=dict)
    boxes_2d: dict[str, Boxes2D] = field(default_factory=dict)
    rig: Rig | None = None

    def image(self, camera: str) -> np.ndarray:
        """RGB image ``[H, W, 3]`` uint8 of one camera."""
        img = read_jpeg(self.log_dir / self.image_files[camera])
        _check_size(self.log_dir / self.image_files[camera], img, self.rig.camera(camera))
        return img

    def depth(self, camera: str) -> np.ndarray | None:
        """Camera z-depth ``[H, W]`` float32 metres, 0 where nothing was hit; None if not logged."""
        name = self.depth_files.get(camera)
        if name is None:
            return None
        raw = read_png16(self.log_dir / name)
        _check_size(self.log_dir / name, raw, self.rig.camera(camera))
        return raw.astype(np.float32) / DEPTH_SCALE

    def instances(self, camera: str) -> np.ndarray | None:
        """Instance ids ``[H, W]`` int64 (track ids, 0 = no object); None if not logged."""
        name = self.instance_files.get(camera)
        if name is None:
            return None
        raw = read_png16(self.log_dir / name)
        _check_size(self.log_dir / name, raw, self.rig.camera(camera))
        return raw.astype(np.int64)

    def lidar(self) -> np.ndarray | None:
        """Lidar points ``[P, 4]`` float32 (x, y, z metres in the ego frame, intensity 0..1)."""
        if self.lidar_file is None:
            return None
        return read_lidar(self.log_dir / self.lidar_file)


@dataclass
class Log:
    """A validated log: its rig, its frames, and the source metadata of the manifest."""

    path: Path
    name: str
    rig: Rig
    frames: list[Frame]
    source: dict[str, Any]

    def __len__(self) -> int:
        return len(self.frames)

    def validate_files(self, progress=None) -> None:
        """Open every file the manifest names and check it decodes with the rig's size.

        ``progress`` optionally wraps the list of frames (e.g. ``tqdm``). An error names the file,
        the problem and the manifest field that names the file.
        """
        frames = progress(self.frames) if progress else self.frames
        for i, fr in enumerate(frames):
            for cam in self.rig.camera_names:
                _named_by(f"frames[{i}].images.{cam}", fr.image, cam)
                _named_by(f"frames[{i}].depth.{cam}", fr.depth, cam)
                _named_by(f"frames[{i}].instances.{cam}", fr.instances, cam)
            _named_by(f"frames[{i}].lidar", fr.lidar)


def _named_by(where: str, read, *args) -> None:
    """Call ``read(*args)``; add the manifest field ``where`` to a :class:`LogFormatError`."""
    try:
        read(*args)
    except LogFormatError as e:
        raise LogFormatError(f"{e} (named by {MANIFEST} {where})") from None


# --- file readers -------------------------------------------------------------------------------


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise LogFormatError(f"{path}: file is missing") from None
    except OSError as e:
        raise LogFormatError(f"{path}: cannot be read ({e.strerror})") from None


def read_jpeg(path: Path) -> np.ndarray:
    """Decode a JPEG to RGB ``[H, W, 3]`` uint8; a truncated or corrupt file is an error."""
    data = _read_bytes(path)
    if len(data) < 4 or data[:2] != b"\xff\xd8":
        raise LogFormatError(f"{path}: not a JPEG (no start-of-image marker)")
    if data.rstrip(b"\x00")[-2:] != b"\xff\xd9":
        raise LogFormatError(f"{path}: truncated JPEG (no end-of-image marker)")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise LogFormatError(f"{path}: JPEG does not decode")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_png16(path: Path) -> np.ndarray:
    """Decode a single-channel 16-bit PNG to ``[H, W]`` uint16."""
    data = _read_bytes(path)
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise LogFormatError(f"{path}: not a PNG")
    if b"IEND" not in data[-12:]:
        raise LogFormatError(f"{path}: truncated PNG (no IEND chunk)")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise LogFormatError(f"{path}: PNG does not decode")
    if img.ndim != 2 or img.dtype != np.uint16:
        raise LogFormatError(f"{path}: expected a single-channel 16-bit PNG, got {img.dtype} {img.shape}")
    return img


def read_lidar(path: Path) -> np.ndarray:
    """Load lidar points ``[P, 4]`` float32 from a ``.npy`` (float16 or float32, no pickles)."""
    data = _read_bytes(path)
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, EOFError) as e:
        raise LogFormatError(f"{path}: not a numeric .npy array ({e})") from None
    if not isinstance(arr, np.ndarray):  # an .npz archive
        raise LogFormatError(f"{path}: expected a .npy array, got an .npz archive")
    if arr.ndim != 2 or arr.shape[1] not in (3, 4) or arr.dtype not in (np.float16, np.float32):
        raise LogFormatError(f"{path}: expected float16/float32 points [P, 3 or 4], got {arr.dtype} {arr.shape}")
    arr = arr.astype(np.float32)
    if arr.shape[1] == 3:
        arr = np.concatenate([arr, np.ones((len(arr), 1), np.float32)], axis=1)
    if not np.all(np.isfinite(arr)):
        raise LogFormatError(f"{path}: lidar points contain NaN or infinite values")
    return arr


def _check_size(path: Path, img: np.ndarray, cam: Camera) -> None:
    if img.shape[0] != cam.height or img.shape[1] != cam.width:
        raise LogFormatError(
            f"{path}: image is {img.shape[1]}x{img.shape[0]} but rig camera {cam.name} is {cam.width}x{cam.height}"
        )


# --- manifest parsing ---------------------------------------------------------------------------


_NOT_SHOWN = object()  # ``got`` of a failure that shows no value (JSON null is a value worth showing)


_MAX_INTEGER = 2**63 - 1  # what an int64 array holds
_MAX_NUMBER = 1e300  # larger JSON integers do not fit a float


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
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.shape != shape:
            self.fail(where, f"a {shape[0]}x{shape[1]} matrix of numbers", value)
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
        p = Path(value)
        if p.is_absolute() or ".." in p.parts:
            self.fail(where, "a path inside the log folder", value)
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


def _parse_frame(f: _Fields, raw: Any, i: int, rig: Rig, log_dir: Path) -> Frame:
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
        rig=rig,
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
    try:
        raw = json.loads(_read_bytes(manifest).decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise LogFormatError(f"{manifest}: not valid JSON ({e})") from None
    f = _Fields(manifest)
    if not isinstance(raw, dict):
        f.fail("(top level)", "a JSON object")
    if raw.get("format") != FORMAT_NAME:
        f.fail("format", f'"{FORMAT_NAME}"', raw.get("format"))
    version = raw.get("version")
    if version != FORMAT_VERSION:
        f.fail("version", f"schema version {FORMAT_VERSION} (this priorlens reads version 1 only)", version)
    # Version 1 fixes the depth encoding; a log that says otherwise would be read wrongly.
    if raw.get("depth_scale", DEPTH_SCALE) != DEPTH_SCALE:
        f.fail(
            "depth_scale", f"{DEPTH_SCALE:g} (version 1 stores depth as metres * {DEPTH_SCALE:g})", raw["depth_scale"]
        )
    rig = _parse_rig(f, f.get(raw, "rig", ""))
    frames_raw = f.get(raw, "frames", "")
    if not isinstance(frames_raw, list) or not frames_raw:
        f.fail("frames", "a non-empty list of frames", frames_raw)
    frames = [_parse_frame(f, fr, i, rig, log_dir) for i, fr in enumerate(frames_raw)]
    indices = [fr.index for fr in frames]
    if indices != sorted(set(indices)):
        f.fail("frames[].index", "strictly increasing frame indices")
    name = raw.get("name", log_dir.name)
    return Log(path=log_dir, name=str(name), rig=rig, frames=frames, source=raw.get("source", {}))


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


# --- writer -------------------------------------------------------------------------------------


def _num(x: float, digits: int = 6) -> float:
    return round(float(x), digits)


def _mat(m: np.ndarray) -> list:
    return [[_num(v, 9) for v in row] for row in np.asarray(m)]


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.tobytes()


def encode_png16(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img.astype(np.uint16), [cv2.IMWRITE_PNG_COMPRESSION, 6])
    assert ok
    return buf.tobytes()


class LogWriter:
    """Write a log into a staging folder; :meth:`close` moves it into place in one rename.

    Until ``close`` succeeds, nothing at ``path`` changes: an interrupted write leaves the old log
    (if any) untouched.
    """

    def __init__(self, path: str | Path, rig: Rig, name: str, source: dict | None = None, jpeg_quality: int = 90):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rig = rig
        self.name = name
        self.source = source or {}
        self.jpeg_quality = jpeg_quality
        self.staging = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".staging", dir=self.path.parent))
        self.frames: list[dict] = []

    def _write(self, rel: str, data: bytes) -> str:
        out = self.staging / rel
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(data)
        return rel

    def add_frame(
        self,
        index: int,
        timestamp: float,
        T_world_ego: np.ndarray,
        boxes: list[dict],
        images: dict[str, np.ndarray],
        lidar: np.ndarray | None = None,
        depth: dict[str, np.ndarray] | None = None,
        instances: dict[str, np.ndarray] | None = None,
        boxes_2d: dict[str, list[dict]] | None = None,
    ) -> None:
        """Add one frame. ``boxes`` are dicts as in the manifest (track_id, class, center, size,
        yaw, ...); ``images`` RGB uint8 per camera; ``lidar`` [P, 3|4] ego frame; ``depth`` z-depth
        metres per camera; ``instances`` track ids per camera; ``boxes_2d`` manifest dicts."""
        stem = f"{index:06d}"
        rec: dict[str, Any] = {
            "index": int(index),
            "timestamp": _num(timestamp),
            "T_world_ego": _mat(T_world_ego),
            "images": {
                cam: self._write(f"images/{cam}/{stem}.jpg", encode_jpeg(images[cam], self.jpeg_quality))
                for cam in self.rig.camera_names
            },
        }
        if lidar is not None:
            buf = _npy_bytes(np.asarray(lidar))
            rec["lidar"] = self._write(f"lidar/{stem}.npy", buf)
        if depth:
            rec["depth"] = {
                cam: self._write(
                    f"depth/{cam}/{stem}.png",
                    encode_png16(np.clip(np.round(d * DEPTH_SCALE), 0, 65535)),
                )
                for cam, d in depth.items()
            }
        if instances:
            rec["instances"] = {
                cam: self._write(f"instances/{cam}/{stem}.png", encode_png16(ids)) for cam, ids in instances.items()
            }
        rec["boxes"] = boxes
        if boxes_2d is not None:
            rec["boxes_2d"] = boxes_2d
        self.frames.append(rec)

    def manifest(self) -> dict:
        cams = [
            {
                "name": c.name,
                "width": int(c.width),
                "height": int(c.height),
                "K": _mat(c.K),
                "T_ego_cam": _mat(c.T_ego_cam),
            }
            for c in self.rig.cameras
        ]
        rig: dict[str, Any] = {"cameras": cams}
        if self.rig.T_ego_lidar is not None:
            rig["T_ego_lidar"] = _mat(self.rig.T_ego_lidar)
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "name": self.name,
            "source": self.source,
            "depth_scale": DEPTH_SCALE,
            "rig": rig,
            "frames": self.frames,
        }

    def close(self) -> Path:
        """Write the manifest and move the finished log to ``path`` (replacing an old one)."""
        try:
            atomic_write_text(self.staging / MANIFEST, json.dumps(self.manifest(), separators=(",", ":")) + "\n")
            replace_directory(self.staging, self.path)
        except BaseException:
            self.abort()
            raise
        return self.path

    def abort(self) -> None:
        shutil.rmtree(self.staging, ignore_errors=True)

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def _npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


__all__ = [
    "Boxes2D",
    "Camera",
    "Frame",
    "Log",
    "LogFormatError",
    "LogWriter",
    "Rig",
    "find_logs",
    "open_logs",
    "read_log",
]
