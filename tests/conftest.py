"""Shared fixtures: a tiny, hand-made log written with the real LogWriter."""

from __future__ import annotations

import numpy as np
import pytest

from model.data.log import Camera, LogWriter, Rig
from model.geometry import camera_rotation, intrinsics_from_fov, make_transform


def tiny_rig(width: int = 64, height: int = 48) -> Rig:
    """Two cameras, front and back, 90 degree field of view."""
    cams = []
    for name, yaw, x in (("CAM_FRONT", 0.0, 1.5), ("CAM_BACK", np.pi, -1.5)):
        T = make_transform(camera_rotation(yaw), np.array([x, 0.0, 1.5]))
        cams.append(Camera(name, intrinsics_from_fov(np.pi / 2, width, height), width, height, T))
    return Rig(cameras=tuple(cams), T_ego_lidar=make_transform(np.eye(3), np.array([0.0, 0.0, 1.9])))


def write_tiny_log(path, frames: int = 3, dense: bool = True, lidar: bool = True):
    """Write a small valid log: one car driving ahead of the ego vehicle, one person behind."""
    rig = tiny_rig()
    rng = np.random.default_rng(0)
    with LogWriter(path, rig, name=path.name, source={"kind": "test"}) as w:
        for i in range(frames):
            boxes = [
                {"track_id": 1, "class": "vehicle", "subtype": "car", "center": [10.0 + i, 0.5, 0.75],
                 "size": [4.5, 1.8, 1.5], "yaw": 0.1, "visibility": 0.9, "lidar_points": 40},
                {"track_id": 2, "class": "human", "subtype": "pedestrian", "center": [-8.0, -2.0, 0.85],
                 "size": [0.5, 0.6, 1.7], "yaw": 1.2, "visibility": 0.5, "lidar_points": 5},
            ]  # fmt: skip
            images = {c.name: rng.integers(0, 255, (c.height, c.width, 3), dtype=np.uint8) for c in rig.cameras}
            depth = {c.name: np.full((c.height, c.width), 12.5, np.float32) for c in rig.cameras} if dense else None
            inst = {c.name: np.zeros((c.height, c.width), np.uint16) for c in rig.cameras} if dense else None
            boxes_2d = {
                "CAM_FRONT": [{"track_id": 1, "class": "vehicle", "xyxy": [20.5, 18.5, 40.5, 30.5],
                               "visible_fraction": 0.9, "pixels": 200}],
                "CAM_BACK": [],
            }  # fmt: skip
            pts = np.concatenate([rng.uniform(-20, 20, (100, 2)), rng.uniform(0, 3, (100, 1)), rng.random((100, 1))], 1)
            pts = pts.astype(np.float32) if lidar else None
            w.add_frame(i, 0.5 * i, make_transform(np.eye(3), np.array([float(i), 0, 0])), boxes, images,
                        lidar=pts, depth=depth, instances=inst, boxes_2d=boxes_2d)  # fmt: skip
    return path


@pytest.fixture
def tiny_log(tmp_path):
    """Path of a freshly written 3-frame log with dense ground truth and lidar."""
    return write_tiny_log(tmp_path / "tiny")
