"""mmdetection3d info files in: the ``.pkl`` files that DETR3D, PETR, BEVFormer and StreamPETR train
from become priorlens logs (:func:`import_info`).

Two versions of the format are read (:func:`read_info` tells them apart by their top level):

- **v1.x** (mmdetection3d 1.x, ``info_version`` 1.1): ``{"metainfo", "data_list"}``. A sample holds
  ``ego2global`` (4x4, the ego at the lidar sweep), ``lidar_points.lidar2ego`` and ``lidar_path``,
  per camera ``img_path``, ``cam2img`` (3x3), ``cam2ego`` (4x4), ``timestamp`` (seconds) and
  ``lidar2cam`` (4x4, computed with the camera's own ego pose), and ``instances`` whose
  ``bbox_3d`` is ``[x, y, z, l, w, h, yaw]`` in the LIDAR_TOP frame, ``(x, y, z)`` the box's
  gravity centre, ``yaw`` counter-clockwise about the lidar's z from its x; ``bbox_label_3d``
  indexes ``metainfo.categories`` (-1: outside the ten classes).
- **0.17** (mmdetection3d 0.17 and its forks): ``{"infos", "metadata"}``. A sample holds
  ``lidar2ego_*`` and ``ego2global_*`` translations and quaternions (w, x, y, z), ``lidar_path``,
  per camera ``data_path``, ``cam_intrinsic``, ``sensor2ego_*``, ``timestamp`` (microseconds) and
  ``ego2global_*`` (the camera's own ego pose), and ``gt_boxes`` ``[N, 7]`` of
  ``[x, y, z, w, l, h, r]`` in the LIDAR_TOP frame: the gravity centre, nuScenes' size order and
  SECOND's angle ``r = -yaw - pi/2``; ``gt_names`` the detection classes.

Both become our conventions: boxes in the ego frame ``(x, y, z, l, w, h, yaw)``, the classes of
:data:`model.data.nuscenes.results.RESULT_CLASSES` (car, truck, bus, trailer and construction
vehicle are vehicles, pedestrian is human; the rest is left out). Each camera keeps its own time
and ego pose (the frame's ``camera_poses``: v1.x derives it from ``lidar2cam`` and ``cam2ego``,
0.17 gives it), so that our projections are those of the detectors that train from the file.
Samples are grouped into logs by
``scene_token`` where the file has one, else the whole file is one log, ordered by timestamp.
Tracks are not in the files: a frame's boxes are numbered in their order.

An info file is someone else's pickle: it is read with :func:`model.safe_pickle.load_pickle`
(allow-list, nothing runs). Every field is checked; every file it names must lie inside
``--data-root`` (a path's part from ``samples/`` or ``sweeps/`` on is taken, as mmdetection3d's
configs join it to their data root; absolute paths elsewhere, ``..`` and links out are refused).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np

from model.data.log import Camera, CameraPose, LogWriter, Rig
from model.data.nuscenes.importer import camera_image, planes_of, sweep_points
from model.data.nuscenes.results import RESULT_CLASSES
from model.data.nuscenes.tables import CAMERA_ORDER
from model.errors import UserError, shown
from model.files import inside
from model.geometry import make_transform, rotation_from_wxyz, transform_points
from model.naming import unique_names
from model.safe_pickle import load_pickle

#: The versions :func:`read_info` reads, by the key of their sample list.
VERSIONS = {"data_list": "v1.x", "infos": "0.17"}
#: Most samples one info file may hold (v1.0-trainval's train split has 28,130).
MAX_SAMPLES = 1_000_000
#: Most boxes one sample may hold.
MAX_BOXES = 10_000


@dataclass
class InfoCamera:
    name: str
    K: np.ndarray  # [3, 3] pixels
    T_ego_cam: np.ndarray  # [4, 4] camera to ego
    image: str  # the file name as the info file gives it
    timestamp: float | None = None  # seconds: when the camera fired
    T_world_ego: np.ndarray | None = None  # [4, 4] the ego pose at that time


@dataclass
class InfoSample:
    """One sample of an info file, in our conventions (boxes still in the lidar frame)."""

    token: str
    timestamp: float  # seconds
    scene: str | None
    T_world_ego: np.ndarray  # [4, 4]
    T_ego_lidar: np.ndarray  # [4, 4]
    lidar: str | None
    cameras: list[InfoCamera]
    boxes: np.ndarray  # [N, 7] x, y, z, l, w, h, yaw in the lidar frame, metres and radians
    names: list[str]  # [N] detection class names
    lidar_points: np.ndarray  # [N] int, -1 where unknown


class _Fields:
    """Checked access to one sample's fields; errors name the file, the sample and the field."""

    def __init__(self, path: Path, where: str):
        self.path, self.where = path, where

    def fail(self, field: str, expected: str, got=None) -> None:
        said = "" if got is None else f", got {shown(got)}"
        raise UserError(f"{self.path}: {self.where}.{field}: expected {expected}{said}")

    def get(self, record, key: str, field: str | None = None):
        if not isinstance(record, dict) or key not in record:
            self.fail(field or key, "a field here (missing)")
        return record[key]

    def text(self, value, field: str, optional: bool = False) -> str | None:
        if optional and value is None:
            return None
        if not isinstance(value, str) or not value or not value.isprintable() or len(value) > 4096:
            self.fail(field, "printable text", value)
        return value

    def array(self, value, shape: tuple[int, ...], field: str, limit: float = 1e7) -> np.ndarray:
        """``value`` (nested lists or a numeric numpy array) as float64 of ``shape``: finite
        numbers only, no booleans or text, each under ``limit`` in size."""
        if isinstance(value, np.ndarray):
            ok = value.dtype.kind in "iuf" and value.shape == shape
            arr = value.astype(np.float64) if ok else None
        else:
            flat, stack, ok = [], [value], True
            while stack and ok:
                v = stack.pop()
                if isinstance(v, list | tuple):
                    stack.extend(reversed(v))
                elif isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool | np.bool_):
                    flat.append(float(v))
                else:
                    ok = False
            arr = np.array(flat, np.float64) if ok and len(flat) == math.prod(shape) else None
            ok = arr is not None and _shape_of(value) == shape
            arr = arr.reshape(shape) if ok else None
        if arr is None or not np.isfinite(arr).all() or (arr.size and np.abs(arr).max() >= limit):
            size = "x".join(map(str, shape)) + " " if shape else "a "
            self.fail(field, f"{size}finite number{'s' if shape else ''} under {limit:g}", value)
        return arr

    def transform(self, value, field: str) -> np.ndarray:
        T = self.array(value, (4, 4), field)
        R = T[:3, :3]
        if (
            not np.allclose(R @ R.T, np.eye(3), atol=1e-4)
            or np.linalg.det(R) < 0
            or not np.allclose(T[3], [0, 0, 0, 1])
        ):
            self.fail(field, "a rigid transform (orthonormal rotation, last row 0 0 0 1)")
        return T

    def pose(self, record, translation: str, rotation: str) -> np.ndarray:
        t = self.array(self.get(record, translation), (3,), translation)
        q = self.array(self.get(record, rotation), (4,), rotation)
        if not 1e-6 < np.abs(q).max():
            self.fail(rotation, "a quaternion (w, x, y, z) of non-zero norm", q.tolist())
        return make_transform(rotation_from_wxyz(q), t)

    def intrinsics(self, value, field: str) -> np.ndarray:
        K = self.array(value, (4, 4), field)[:3, :3] if _shape_of(value) == (4, 4) else self.array(value, (3, 3), field)
        if not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1])):
            self.fail(field, "intrinsics with positive focal lengths and the last row 0 0 1")
        return K


def _shape_of(value) -> tuple[int, ...] | None:
    """The shape of nested lists (None where they are ragged)."""
    if isinstance(value, np.ndarray):
        return value.shape
    if not isinstance(value, list | tuple):
        return ()
    inner = {_shape_of(v) for v in value}
    if len(inner) > 1 or None in inner:
        return None
    return (len(value), *(inner.pop() if inner else ()))


def read_info(path: str | Path) -> tuple[str, list[InfoSample]]:
    """The version (``v1.x`` or ``0.17``) and the samples of the info file ``path``."""
    path = Path(path)
    doc = load_pickle(path)
    key = next((k for k in VERSIONS if isinstance(doc, dict) and k in doc), None)
    if key is None:
        raise UserError(f"{path}: expected an mmdetection3d info file (a dict with data_list or infos)")
    samples = doc[key]
    if not isinstance(samples, list) or not 0 < len(samples) <= MAX_SAMPLES:
        raise UserError(f"{path}: {key}: expected a list of 1 to {MAX_SAMPLES} samples")
    if key == "data_list":
        meta = doc.get("metainfo", {})
        categories = meta.get("categories") if isinstance(meta, dict) else None
        if not isinstance(categories, dict) or not all(
            isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool) for k, v in categories.items()
        ):
            raise UserError(f"{path}: metainfo.categories: expected a dict of class name -> label")
        names = {v: k for k, v in categories.items()}
        out = [_sample_v1(path, i, s, names) for i, s in enumerate(samples)]
    else:
        out = [_sample_017(path, i, s) for i, s in enumerate(samples)]
    tokens = [s.token for s in out]
    if len(set(tokens)) != len(tokens):
        raise UserError(f"{path}: {key}: two samples have the same token ({_first_repeat(tokens)!r})")
    return VERSIONS[key], out


def _first_repeat(items: list[str]) -> str:
    seen = set()
    return next(x for x in items if x in seen or seen.add(x))


def _sample_v1(path: Path, i: int, s, names: dict[int, str]) -> InfoSample:
    f = _Fields(path, f"data_list[{i}]")
    lidar = f.get(s, "lidar_points")
    cameras = []
    images = f.get(s, "images")
    if not isinstance(images, dict) or not images:
        f.fail("images", "a dict of camera name -> camera")
    for name, cam in images.items():
        if not isinstance(cam, dict) or cam.get("img_path") is None:
            continue  # mmdetection3d leaves cameras without an image as empty entries
        where = f"images.{name}"
        f.text(name, where)
        K = f.intrinsics(f.get(cam, "cam2img", f"{where}.cam2img"), f"{where}.cam2img")
        T = f.transform(f.get(cam, "cam2ego", f"{where}.cam2ego"), f"{where}.cam2ego")
        camera = InfoCamera(name, K, T, f.text(cam["img_path"], f"{where}.img_path"))
        if "lidar2cam" in cam and "timestamp" in cam:  # the camera at its own time
            lidar2cam = f.transform(cam["lidar2cam"], f"{where}.lidar2cam")
            camera.timestamp = float(f.array(cam["timestamp"], (), f"{where}.timestamp", limit=1e11))
            lidar2ego = f.transform(f.get(lidar, "lidar2ego", "lidar_points.lidar2ego"), "lidar_points.lidar2ego")
            ego2global = f.transform(f.get(s, "ego2global"), "ego2global")
            # lidar2cam = inv(cam2ego) @ inv(ego2global(cam)) @ ego2global @ lidar2ego
            camera.T_world_ego = ego2global @ lidar2ego @ np.linalg.inv(lidar2cam) @ np.linalg.inv(T)
        cameras.append(camera)
    instances = f.get(s, "instances")
    if not isinstance(instances, list) or len(instances) > MAX_BOXES:
        f.fail("instances", f"a list of at most {MAX_BOXES} boxes", type(instances).__name__)
    boxes, classes, points = [], [], []
    for k, inst in enumerate(instances):
        where = f"instances[{k}]"
        label = f.get(inst, "bbox_label_3d", f"{where}.bbox_label_3d")
        if isinstance(label, bool) or not isinstance(label, int | np.integer) or (label != -1 and label not in names):
            f.fail(f"{where}.bbox_label_3d", f"-1 or a label of metainfo.categories {sorted(names)}", label)
        boxes.append(f.array(f.get(inst, "bbox_3d", f"{where}.bbox_3d"), (7,), f"{where}.bbox_3d"))
        classes.append(names.get(int(label), "ignore"))
        points.append(_count(f, inst.get("num_lidar_pts", -1), f"{where}.num_lidar_pts"))
    timestamp = f.array(f.get(s, "timestamp"), (), "timestamp", limit=1e11)  # seconds
    return InfoSample(
        token=f.text(f.get(s, "token"), "token"),
        timestamp=float(timestamp),
        scene=f.text(s.get("scene_token"), "scene_token", optional=True),
        T_world_ego=f.transform(f.get(s, "ego2global"), "ego2global"),
        T_ego_lidar=f.transform(f.get(lidar, "lidar2ego", "lidar_points.lidar2ego"), "lidar_points.lidar2ego"),
        lidar=f.text(lidar.get("lidar_path"), "lidar_points.lidar_path", optional=True),
        cameras=cameras,
        boxes=np.asarray(boxes, np.float64).reshape(-1, 7),
        names=classes,
        lidar_points=np.asarray(points, np.int64),
    )


def _sample_017(path: Path, i: int, s) -> InfoSample:
    f = _Fields(path, f"infos[{i}]")
    cams = f.get(s, "cams")
    if not isinstance(cams, dict) or not cams:
        f.fail("cams", "a dict of camera name -> camera")
    cameras = []
    for name, cam in cams.items():
        where = f"cams.{name}"
        f.text(name, where)
        K = f.intrinsics(f.get(cam, "cam_intrinsic", f"{where}.cam_intrinsic"), f"{where}.cam_intrinsic")
        fc = _Fields(path, f"infos[{i}].{where}")
        T = fc.pose(cam, "sensor2ego_translation", "sensor2ego_rotation")
        camera = InfoCamera(name, K, T, f.text(f.get(cam, "data_path", f"{where}.data_path"), where))
        if "ego2global_translation" in cam and "timestamp" in cam:  # the camera at its own time
            camera.T_world_ego = fc.pose(cam, "ego2global_translation", "ego2global_rotation")
            camera.timestamp = float(fc.array(cam["timestamp"], (), "timestamp", limit=1e17)) / 1e6
        cameras.append(camera)
    gt = s.get("gt_boxes", np.zeros((0, 7)))
    n = _shape_of(gt)[0] if _shape_of(gt) and len(_shape_of(gt)) == 2 else -1
    if not 0 <= n <= MAX_BOXES:
        f.fail("gt_boxes", f"an N x 7 array (N at most {MAX_BOXES})", _shape_of(gt))
    raw = f.array(gt, (n, 7), "gt_boxes")
    # [x, y, z, w, l, h, r] with r = -yaw - pi/2 (SECOND's angle) -> [x, y, z, l, w, h, yaw]
    boxes = np.concatenate([raw[:, :3], raw[:, [4, 3, 5]], -raw[:, 6:7] - np.pi / 2], 1)
    names = s.get("gt_names", [])
    names = names.tolist() if isinstance(names, np.ndarray) else names
    if not isinstance(names, list) or len(names) != n or not all(isinstance(x, str) for x in names):
        f.fail("gt_names", f"{n} class names, one a box", shown(names))
    points = s.get("num_lidar_pts")
    counts = (
        np.full(n, -1, np.int64)
        if points is None
        else np.array([_count(f, v, "num_lidar_pts") for v in _as_list(f, points, n, "num_lidar_pts")], np.int64)
    )
    stamp = f.array(f.get(s, "timestamp"), (), "timestamp", limit=1e17)  # microseconds
    return InfoSample(
        token=f.text(f.get(s, "token"), "token"),
        timestamp=float(stamp) / 1e6,  # microseconds
        scene=f.text(s.get("scene_token"), "scene_token", optional=True),
        T_world_ego=f.pose(s, "ego2global_translation", "ego2global_rotation"),
        T_ego_lidar=f.pose(s, "lidar2ego_translation", "lidar2ego_rotation"),
        lidar=f.text(s.get("lidar_path"), "lidar_path", optional=True),
        cameras=cameras,
        boxes=boxes,
        names=names,
        lidar_points=counts,
    )


def _as_list(f: _Fields, value, n: int, field: str) -> list:
    value = value.tolist() if isinstance(value, np.ndarray) else value
    if not isinstance(value, list) or len(value) != n:
        f.fail(field, f"{n} values, one a box", shown(value))
    return value


def _count(f: _Fields, value, field: str) -> int:
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer) or not -1 <= value < 2**62:
        f.fail(field, "an integer count", value)
    return int(value)


def data_file(root: Path, name: str, where: str) -> Path:
    """The file an info file names, inside ``root``: the part of ``name`` from its last
    ``samples/`` or ``sweeps/`` folder on (mmdetection3d's configs join that to their data root),
    or ``name`` itself, or ``samples/<folder>/<name>`` for the bare names of v1.x files."""
    parts = PurePosixPath(name).parts
    tail = max((k for k, p in enumerate(parts) if p in ("samples", "sweeps")), default=None)
    candidates = ["/".join(parts[tail:])] if tail is not None else [name]
    if len(parts) == 1 and "__" in name:  # v1.x: log__CHANNEL__stamp.ext, under samples/CHANNEL/
        candidates.append(f"samples/{name.split('__')[1]}/{name}")
    for candidate in candidates:
        if (root / candidate).exists() or (root / candidate).is_symlink():
            return inside(root, candidate, where)
    return inside(root, candidates[0], where)  # the one-line error: missing, or not inside


def import_info(info: str | Path, data_root: str | Path, out: Path, progress=None) -> list[Path]:
    """The logs of the info file ``info`` (images and sweeps under ``data_root``), written into
    ``out``: one a scene (or one for the whole file). Returns their folders."""
    info, root = Path(info), Path(data_root)
    if not root.is_dir():
        raise UserError(f"--data-root: {root} is not a folder")
    version, samples = read_info(info)
    groups: dict[str, list[InfoSample]] = {}
    for s in samples:
        groups.setdefault(s.scene or info.stem, []).append(s)
    names = list(groups)
    folders = unique_names(names, f"{info}: scene_token")
    written = []
    for name, folder in zip(names, folders):
        group = sorted(groups[name], key=lambda s: s.timestamp)
        written.append(_write_log(info, version, root, name, group, Path(out) / folder, progress))
    return written


def _write_log(info: Path, version: str, root: Path, name: str, samples: list[InfoSample], path: Path, progress):
    first = samples[0]
    order = {c: k for k, c in enumerate(CAMERA_ORDER)}
    cameras_first = sorted(first.cameras, key=lambda c: (order.get(c.name, len(order)), c.name))
    images0 = {c.name: data_file(root, c.image, f"{info}: {first.token}: {c.name} image") for c in cameras_first}
    from model.data.codecs import read_jpeg

    sizes = {c: read_jpeg(p).shape[:2] for c, p in images0.items()}
    rig = Rig(
        tuple(Camera(c.name, c.K, sizes[c.name][1], sizes[c.name][0], c.T_ego_cam) for c in cameras_first),
        first.T_ego_lidar if first.lidar else None,
    )
    source = {"kind": "mmdet3d", "info_version": version, "info": info.name, "scene": name,
              "sample_tokens": [s.token for s in samples]}  # fmt: skip
    with LogWriter(path, rig, name=name, source=source) as writer:
        for k, s in enumerate(samples):
            where = f"{info}: sample {s.token!r}"
            _same_rig(where, s, rig)
            jpegs = {}
            for cam in s.cameras:
                file = data_file(root, cam.image, f"{where}: {cam.name} image")
                jpegs[cam.name] = camera_image(file, rig.camera(cam.name))
            lidar = sweep_points(data_file(root, s.lidar, f"{where}: lidar"), s.T_ego_lidar) if s.lidar else None
            boxes, flat = _boxes(s)
            poses = {
                c.name: CameraPose(c.timestamp - first.timestamp, c.T_world_ego)
                for c in s.cameras
                if c.T_world_ego is not None
            }
            writer.add_frame(
                index=k,
                timestamp=s.timestamp - first.timestamp,
                T_world_ego=s.T_world_ego,
                boxes=boxes,
                images=None,
                jpegs=jpegs,
                lidar=lidar,
                boxes_2d=planes_of(boxes, flat, rig.posed(s.T_world_ego, poses)),
                camera_poses=poses,
            )
            if progress:
                progress()
    return path


def _same_rig(where: str, s: InfoSample, rig: Rig) -> None:
    """A log has one rig: every sample of it has the same cameras, mounts and intrinsics."""
    names = sorted(c.name for c in s.cameras)
    if names != sorted(rig.camera_names):
        raise UserError(f"{where}: cameras {names}, the log's first sample has {sorted(rig.camera_names)}")
    for c in s.cameras:
        mount = rig.camera(c.name)
        if not (np.allclose(c.K, mount.K, atol=1e-6) and np.allclose(c.T_ego_cam, mount.T_ego_cam, atol=1e-6)):
            raise UserError(f"{where}: {c.name}: a calibration other than the log's first sample's")


def _boxes(s: InfoSample) -> tuple[list[dict], np.ndarray]:
    """The sample's boxes of our classes in the ego frame: manifest dicts and ``[N, 7]``."""
    out, flat = [], []
    R = s.T_ego_lidar[:3, :3]
    for k, (box, name) in enumerate(zip(s.boxes, s.names)):
        cls = RESULT_CLASSES.get(name)
        if cls is None:
            continue
        x, y, z, l, w, h, yaw = box.tolist()
        if not all(0 < v < 1e4 for v in (l, w, h)):
            raise UserError(f"sample {s.token!r}: box {k}: expected positive sizes under 10 km, got {l, w, h}")
        centre = transform_points(s.T_ego_lidar, np.array([[x, y, z]]))[0]
        heading = R @ np.array([math.cos(yaw), math.sin(yaw), 0.0])
        yaw_ego = math.atan2(heading[1], heading[0])
        record = {"track_id": len(out) + 1, "class": cls, "subtype": name,
                  "center": [round(float(v), 6) for v in centre], "size": [round(l, 6), round(w, 6), round(h, 6)],
                  "yaw": round(yaw_ego, 6)}  # fmt: skip
        if s.lidar_points[k] >= 0:
            record["lidar_points"] = int(s.lidar_points[k])
        out.append(record)
        flat.append([*centre, l, w, h, yaw_ego])
    return out, np.asarray(flat, float).reshape(-1, 7)
