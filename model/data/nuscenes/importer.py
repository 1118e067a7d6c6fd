"""nuScenes in: a dataset in the devkit's on-disk layout becomes priorlens logs, one per scene
(:func:`import_scene`).

The tables are read as plain JSON (the devkit pins numpy<2 and is never imported here). A scene's
keyframes (samples, 2 Hz) become the log's frames:

- the rig is the scene's cameras (``calibrated_sensor``: camera to ego, intrinsics; the size from
  ``sample_data``) and the lidar mount; cameras of any count and size;
- a frame's ego pose is the ``ego_pose`` of its lidar sweep (of its first camera without lidar);
  each camera keeps its own timestamp and ``ego_pose`` (the frame's ``camera_poses``, log format
  version 2): a nuScenes camera fires up to about 50 ms from the sweep, in which the ego moves up
  to 0.7 m at 50 km/h, and every projection of the frame poses the camera at its own time;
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

from pathlib import Path

import numpy as np

from model.data.codecs import MAX_LIDAR_POINTS, decode_jpeg
from model.data.log import Camera, CameraPose, LogWriter, Rig
from model.data.nuscenes.tables import CAMERA_ORDER, LIDAR, VISIBILITY, Dataset, Index, class_of, vector
from model.errors import UserError
from model.files import read_regular
from model.geometry import (
    BOX_EDGES,
    box_corners,
    invert_transform,
    project,
    transform_points,
    yaw_of_rotation,
)

#: Box corners nearer than this (metres of camera z) are clipped before projecting.
NEAR = 0.1
#: Farthest lidar return a sweep may hold (metres; real sensors reach a few hundred).
MAX_RANGE_M = 10_000.0


def _rig(ds: Dataset, index: Index, first: dict) -> Rig:
    data = index.keyframes.get(first["token"], {})
    cameras = []
    for channel, sd in data.items():
        if index.channel[sd["calibrated_sensor_token"]][1] != "camera":
            continue
        cs = ds.tables["calibrated_sensor"][sd["calibrated_sensor_token"]]
        where = f"{ds.table('calibrated_sensor')}: record {cs['token']!r} ({channel}): camera_intrinsic"
        rows = cs.get("camera_intrinsic")
        if not isinstance(rows, list) or len(rows) != 3:
            raise UserError(f"{where}: expected a 3x3 matrix (three rows of three numbers)")
        K = np.stack([vector(row, 3, where) for row in rows])
        size = [sd.get("width"), sd.get("height")]
        if not all(isinstance(v, int) and not isinstance(v, bool) and 0 < v < 100_000 for v in size):
            raise UserError(
                f"{ds.table('sample_data')}: record {sd['token']!r}: width, height: expected an image size in "
                f"pixels, got {size}"
            )
        if not (K[0, 0] > 0 and K[1, 1] > 0 and np.array_equal(K[2], [0, 0, 1])):
            raise UserError(f"{where}: expected positive focal lengths and the last row 0 0 1")
        cameras.append(Camera(channel, K, size[0], size[1], ds.pose("calibrated_sensor", cs["token"])))
    if not cameras:
        raise UserError(f"{ds.table('sample_data')}: sample {first['token']!r} has no camera keyframes")
    rank = {name: i for i, name in enumerate(CAMERA_ORDER)}
    cameras.sort(key=lambda c: (rank.get(c.name, len(rank)), c.name))
    lidar = data.get(LIDAR)
    T_ego_lidar = ds.pose("calibrated_sensor", lidar["calibrated_sensor_token"]) if lidar else None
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


def planes_of(boxes: list[dict], flat: np.ndarray, rig: Rig) -> dict[str, list[dict]]:
    """Each camera's 2D boxes (manifest dicts) of the 3D ``boxes`` (manifest dicts, and the same
    as ``[N, 7]`` in the ego frame): the projections of those in view (:func:`boxes_2d`)."""
    corners = box_corners(flat) if len(flat) else []
    return {
        camera.name: [
            {"track_id": b["track_id"], "class": b["class"], "xyxy": [round(float(v), 3) for v in xyxy]}
            for b, c in zip(boxes, corners)
            if (xyxy := boxes_2d(c, camera)) is not None
        ]
        for camera in rig.cameras
    }


def import_scene(ds: Dataset, scene: dict, folder: str, out: Path, index: Index | None = None, progress=None) -> Path:
    """One scene as the log ``out / folder`` (``folder`` made safe by the caller, from the scene's
    name); ``progress()`` after each frame."""
    index = index or Index(ds)
    samples = ds.samples(scene)
    rig = _rig(ds, index, samples[0])
    track_ids: dict[str, int] = {}
    path = Path(out) / folder
    source = {
        "kind": "nuscenes", "version": ds.version, "scene": scene["name"], "scene_token": scene["token"],
        "sample_tokens": [sample["token"] for sample in samples],  # results files name frames by them
    }  # fmt: skip
    for sample in samples:
        t = sample.get("timestamp")
        # Microseconds since 1970; 1e17 is past the year 5000.
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 <= t < 1e17:
            raise UserError(
                f"{ds.table('sample')}: {sample['token']}: timestamp: expected microseconds since 1970, got {t!r}"
            )
    with LogWriter(path, rig, name=scene["name"], source=source) as writer:
        for i, sample in enumerate(samples):
            data = index.keyframes.get(sample["token"], {})
            missing = [c for c in rig.camera_names if c not in data]
            if missing:
                raise UserError(
                    f"{ds.table('sample_data')}: scene {scene['name']!r}: sample {sample['token']!r} has no "
                    f"keyframe of {', '.join(missing)}"
                )
            for camera in rig.cameras:
                sd = data[camera.name]
                if [sd.get("width"), sd.get("height")] != [camera.width, camera.height]:
                    raise UserError(
                        f"{ds.table('sample_data')}: record {sd['token']!r}: width, height: expected "
                        f"{camera.width}x{camera.height} as in the scene's first sample, got "
                        f"{sd.get('width')!r}, {sd.get('height')!r}"
                    )
            anchor = data.get(LIDAR) or data[rig.camera_names[0]]
            T_world_ego = ds.pose("ego_pose", anchor["ego_pose_token"])
            images = {c: camera_image(ds.file(data[c]), rig.camera(c)) for c in rig.camera_names}
            lidar = None
            if rig.T_ego_lidar is not None and LIDAR in data:
                lidar = sweep_points(ds.file(data[LIDAR]), rig.T_ego_lidar)
            boxes, flat = _boxes(ds, index.annotations.get(sample["token"], []), T_world_ego, track_ids)
            poses = {c: _camera_pose(ds, data[c], samples[0]["timestamp"]) for c in rig.camera_names}
            writer.add_frame(
                index=i,
                timestamp=(sample["timestamp"] - samples[0]["timestamp"]) / 1e6,
                T_world_ego=T_world_ego,
                boxes=boxes,
                images=None,
                jpegs=images,
                lidar=lidar,
                boxes_2d=planes_of(boxes, flat, rig.posed(T_world_ego, poses)),
                camera_poses=poses,
            )
            if progress:
                progress()
    return path


def _camera_pose(ds: Dataset, sd: dict, start_us: float) -> CameraPose:
    """A camera's own time (seconds from the scene's first sample) and ego pose."""
    t = sd.get("timestamp")
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 <= t < 1e17:
        raise UserError(
            f"{ds.table('sample_data')}: record {sd['token']!r}: timestamp: expected microseconds since 1970, got {t!r}"
        )
    return CameraPose((t - start_us) / 1e6, ds.pose("ego_pose", sd["ego_pose_token"]))


def camera_image(path: Path, camera: Camera) -> bytes:
    """The JPEG file of ``camera``, checked: a regular file that decodes, at the size
    ``sample_data`` gives."""
    data = read_regular(path)
    shape = decode_jpeg(path, data).shape[:2]
    if shape != (camera.height, camera.width):
        raise UserError(
            f"{path}: image is {shape[1]}x{shape[0]}, sample_data says {camera.width}x{camera.height} for {camera.name}"
        )
    return data


def sweep_points(path: Path, T_ego_lidar: np.ndarray) -> np.ndarray:
    """A ``.pcd.bin`` sweep (float32 x, y, z, intensity, ring in the lidar frame) as the log's
    lidar points ``[P, 4]`` in the ego frame, intensity / 255."""
    raw = np.frombuffer(read_regular(path), np.float32)
    if raw.size % 5 or raw.size // 5 > MAX_LIDAR_POINTS:
        raise UserError(f"{path}: expected float32 x, y, z, intensity, ring (at most {MAX_LIDAR_POINTS} points)")
    raw = raw.reshape(-1, 5)
    if not np.isfinite(raw[:, :4]).all() or (len(raw) and np.abs(raw[:, :3]).max() > MAX_RANGE_M):
        raise UserError(f"{path}: points that are not finite numbers within {MAX_RANGE_M:g} m of the lidar")
    xyz = transform_points(T_ego_lidar, raw[:, :3])
    return np.concatenate([xyz, np.clip(raw[:, 3:4] / 255.0, 0, 1)], 1).astype(np.float32)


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
        category = ds.tables["category"][instance["category_token"]].get("name")
        if not isinstance(category, str):
            raise UserError(f"{ds.table('category')}: record {instance['category_token']!r}: name: expected text")
        cls = class_of(category)
        if cls is None:
            continue
        track = track_ids.setdefault(ann["instance_token"], len(track_ids) + 1)
        T = T_ego_world @ ds.pose("sample_annotation", ann["token"])
        where = f"{ds.table('sample_annotation')}: record {ann['token']!r}: size"
        w, l, h = vector(ann.get("size"), 3, where).tolist()
        if not all(0 < v < 1e4 for v in (w, l, h)):
            raise UserError(f"{where}: expected three positive lengths (w, l, h) under 10 km")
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
