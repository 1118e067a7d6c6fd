"""A nuScenes-like rig: six cameras around the roof with overlapping fields of view, and a roof
lidar. Each log jitters the mounts a little, so calibration differs from log to log."""

from __future__ import annotations

import numpy as np

from model.data.log import Camera, Rig
from model.geometry import camera_rotation, intrinsics_from_fov, make_transform

DEFAULT_WIDTH = 384
DEFAULT_HEIGHT = 224
LIDAR_HEIGHT = 1.85  # metres above the ground

# name, position in the ego frame (m), heading (deg, counter-clockwise from forward), h-FOV (deg)
CAMERA_MOUNTS: tuple[tuple[str, tuple[float, float, float], float, float], ...] = (
    ("CAM_FRONT", (1.70, 0.00, 1.55), 0.0, 70.0),
    ("CAM_FRONT_LEFT", (1.55, 0.50, 1.55), 55.0, 70.0),
    ("CAM_FRONT_RIGHT", (1.55, -0.50, 1.55), -55.0, 70.0),
    ("CAM_BACK", (-2.00, 0.00, 1.55), 180.0, 110.0),
    ("CAM_BACK_LEFT", (-0.30, 0.90, 1.55), 110.0, 70.0),
    ("CAM_BACK_RIGHT", (-0.30, -0.90, 1.55), -110.0, 70.0),
)


def make_rig(rng: np.random.Generator | None, width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT) -> Rig:
    """The six-camera rig; with ``rng``, mounts are jittered (about 1 degree, 3 cm, 2 % focal)."""
    cams = []
    for name, pos, yaw_deg, fov_deg in CAMERA_MOUNTS:
        yaw, pitch, roll = np.deg2rad(yaw_deg), np.deg2rad(1.0), 0.0
        p = np.array(pos, dtype=np.float64)
        K = intrinsics_from_fov(np.deg2rad(fov_deg), width, height)
        if rng is not None:
            yaw += np.deg2rad(rng.normal(0, 1.0))
            pitch += np.deg2rad(rng.normal(0, 0.7))
            roll += np.deg2rad(rng.normal(0, 0.4))
            p += rng.normal(0, 0.03, 3)
            scale = 1.0 + rng.normal(0, 0.02)
            K[0, 0] *= scale
            K[1, 1] *= scale
            K[:2, 2] += rng.normal(0, 1.5, 2)
        T = make_transform(camera_rotation(yaw, pitch, roll), p)
        cams.append(Camera(name=name, K=K, width=width, height=height, T_ego_cam=T))
    return Rig(cameras=tuple(cams), T_ego_lidar=make_transform(np.eye(3), np.array([0.0, 0.0, LIDAR_HEIGHT])))
