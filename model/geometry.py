"""Frames, transforms, projection, boxes and rotations: the one owner of priorlens' conventions.

Conventions (see DESIGN.md):

- Ego and world frames: right-handed, metres, x forward, y left, z up; the ego origin lies on the
  ground under the vehicle centre. A frame carries ``T_world_ego`` (4x4).
- Camera frame: OpenCV, x right, y down, z forward. A camera has ``K`` (3x3) and ``T_ego_cam``
  (4x4, camera to ego). Pixel coordinates ``(u, v)`` are continuous with integer values at pixel
  centres: pixel ``(row, col)`` is centred on ``u = col, v = row``.
- ``T_a_b`` maps points from frame ``b`` into frame ``a``: ``p_a = T_a_b @ p_b``.
- 3D box: ``(x, y, z, l, w, h, yaw)`` in the ego frame; ``(x, y, z)`` is the geometric centre, ``l``
  lies along the heading, ``yaw`` is counter-clockwise about +z from +x, wrapped to [-pi, pi).
- Quaternions: viser takes wxyz, Rerun takes xyzw; :func:`quaternion_wxyz` and
  :func:`quaternion_xyzw` are the only converters.

All functions take and return numpy arrays; leading batch dimensions are written ``...``.
"""

from __future__ import annotations

import numpy as np

#: Column order of a 3D box array ``[..., 7]``.
BOX_FIELDS: tuple[str, ...] = ("x", "y", "z", "l", "w", "h", "yaw")

#: Signs of the 8 box corners along (length, width, height), in this order: the bottom face
#: front-left, front-right, back-right, back-left, then the top face in the same order.
#: "Front" is +l/2 along the heading, "left" is +w/2 to its left.
BOX_CORNER_SIGNS = np.array(
    [
        [1, 1, -1],
        [1, -1, -1],
        [-1, -1, -1],
        [-1, 1, -1],
        [1, 1, 1],
        [1, -1, 1],
        [-1, -1, 1],
        [-1, 1, 1],
    ],
    dtype=np.float64,
)

#: The 12 edges of a box as pairs of corner indices: bottom ring, top ring, then the pillars.
BOX_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]],
    dtype=np.int64,
)


# --- rotations and rigid transforms -------------------------------------------------------------


def wrap_yaw(yaw: np.ndarray | float) -> np.ndarray:
    """Wrap angles (radians) to [-pi, pi)."""
    out = (np.asarray(yaw, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi
    # The modulo rounds up to exactly 2 pi for angles a hair below -pi (e.g. nextafter(-pi, -inf)).
    return out - 2.0 * np.pi * (out >= np.pi)


def rotation_z(yaw: np.ndarray | float) -> np.ndarray:
    """Rotation matrices ``[..., 3, 3]`` of a counter-clockwise turn by ``yaw`` (radians) about +z."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros(yaw.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1] = c, -s
    out[..., 1, 0], out[..., 1, 1] = s, c
    out[..., 2, 2] = 1.0
    return out


def yaw_of_rotation(R: np.ndarray) -> np.ndarray:
    """Heading (radians, [-pi, pi)) of the x axis of rotations ``[..., 3, 3]`` in the xy plane."""
    R = np.asarray(R, dtype=np.float64)
    return wrap_yaw(np.arctan2(R[..., 1, 0], R[..., 0, 0]))


def is_rotation(R: np.ndarray, tol: float = 1e-4) -> bool:
    """True when ``R`` (3x3) is orthonormal with determinant +1 within ``tol``."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)) or np.abs(R).max() > 1.0 + tol:
        return False  # entries of a rotation lie in [-1, 1]
    return bool(np.abs(R.T @ R - np.eye(3)).max() < tol and abs(np.linalg.det(R) - 1.0) < tol)


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 rigid transform from a rotation ``[3, 3]`` and a translation ``[3]`` (metres)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``[..., 4, 4]`` (uses R^T rather than a general inverse)."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to points ``[..., 3]``; returns ``[..., 3]``."""
    points = np.asarray(points, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


def _rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of a rotation ``[3, 3]`` with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0.0 else -q


def quaternion_wxyz(R: np.ndarray) -> np.ndarray:
    """Quaternion in viser's order ``(w, x, y, z)`` of a rotation ``[3, 3]``."""
    return _rotation_to_quaternion(R)


def quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """Quaternion in Rerun's order ``(x, y, z, w)`` of a rotation ``[3, 3]``."""
    return np.roll(_rotation_to_quaternion(R), -1)


def yaw_quaternions_xyzw(yaws: np.ndarray) -> np.ndarray:
    """Quaternions ``[N, 4]`` in Rerun's order ``(x, y, z, w)``, w >= 0, of rotations about +z by
    ``yaws`` ``[N]`` radians: :func:`quaternion_xyzw` of :func:`rotation_z`, for many at once."""
    half = 0.5 * np.asarray(yaws, dtype=np.float64).reshape(-1)
    q = np.zeros((len(half), 4))
    q[:, 2], q[:, 3] = np.sin(half), np.cos(half)
    return np.where(q[:, 3:] < 0.0, -q, q)


def rotation_from_wxyz(q: np.ndarray) -> np.ndarray:
    """Rotation ``[3, 3]`` of a quaternion ``(w, x, y, z)`` (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


# --- cameras ------------------------------------------------------------------------------------


def intrinsics_from_fov(hfov: float, width: int, height: int) -> np.ndarray:
    """Pinhole ``K`` [3, 3] with square pixels, horizontal field of view ``hfov`` (radians) and the
    principal point at the image centre (pixel-centre convention: ``c = (size - 1) / 2``)."""
    f = 0.5 * width / np.tan(0.5 * hfov)
    return np.array([[f, 0.0, 0.5 * (width - 1)], [0.0, f, 0.5 * (height - 1)], [0.0, 0.0, 1.0]])


def camera_rotation(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """``R_ego_cam`` [3, 3] of an OpenCV camera looking along heading ``yaw`` (radians, about +z from
    +x), tilted down by ``pitch`` and rolled by ``roll`` about its optical axis."""
    # A camera with yaw = pitch = roll = 0 looks along ego +x: z_cam = x_ego, x_cam = -y_ego,
    # y_cam = -z_ego.
    base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    # Pitch about the camera x axis (positive looks down), roll about the camera z axis.
    pitch_cam = np.array([[1.0, 0.0, 0.0], [0.0, cp, sp], [0.0, -sp, cp]])
    roll_cam = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return rotation_z(yaw) @ base @ pitch_cam @ roll_cam


def project(points_cam: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points ``[..., 3]`` with ``K``.

    Returns pixel coordinates ``[..., 2]`` and z-depth ``[...]`` (metres). Points with
    ``depth <= 0`` lie behind the camera; their pixels are meaningless and the caller masks them.
    """
    points_cam = np.asarray(points_cam, dtype=np.float64)
    depth = points_cam[..., 2]
    safe = np.where(np.abs(depth) < 1e-9, 1e-9, depth)
    uvw = points_cam @ np.asarray(K, dtype=np.float64).T
    return uvw[..., :2] / safe[..., None], depth


def unproject(uv: np.ndarray, depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame points ``[..., 3]`` at pixels ``uv`` [..., 2] and z-depths ``depth`` [...]."""
    uv = np.asarray(uv, dtype=np.float64)
    depth = np.asarray(depth, dtype=np.float64)
    ones = np.ones(uv.shape[:-1] + (1,))
    rays = np.concatenate([uv, ones], axis=-1) @ np.linalg.inv(K).T  # z component is 1
    return rays * depth[..., None]


def project_ego_points(points_ego: np.ndarray, K: np.ndarray, T_ego_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``[..., 2]`` and z-depths ``[...]`` of ego-frame points ``[..., 3]`` in one camera."""
    return project(transform_points(invert_transform(T_ego_cam), points_ego), K)


def pixel_rays(uv: np.ndarray, K: np.ndarray, T_ego_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rays through pixels ``uv`` [..., 2], in the ego frame.

    Returns the origin ``[3]`` (the camera centre) and directions ``[..., 3]`` scaled so that the
    camera z component is 1: the point ``origin + d * direction`` has z-depth ``d`` metres.
    """
    rays_cam = unproject(uv, np.ones(np.shape(uv)[:-1]), K)
    return T_ego_cam[:3, 3].copy(), rays_cam @ T_ego_cam[:3, :3].T


def points_in_image(uv: np.ndarray, depth: np.ndarray, width: int, height: int) -> np.ndarray:
    """Mask ``[...]`` of projections in front of the camera whose pixel centre lies in the image."""
    u, v = uv[..., 0], uv[..., 1]
    return (depth > 0) & (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)


# --- boxes --------------------------------------------------------------------------------------


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """Corners ``[..., 8, 3]`` of boxes ``[..., 7]``, ordered as :data:`BOX_CORNER_SIGNS`."""
    boxes = np.asarray(boxes, dtype=np.float64)
    half = 0.5 * boxes[..., None, 3:6] * BOX_CORNER_SIGNS  # [..., 8, 3] in the box frame
    R = rotation_z(boxes[..., 6])  # [..., 3, 3]
    return np.einsum("...ij,...kj->...ki", R, half) + boxes[..., None, :3]


def bev_polygons(boxes: np.ndarray) -> np.ndarray:
    """Bird's-eye-view footprints ``[..., 4, 2]`` (x, y) of boxes ``[..., 7]``, counter-clockwise,
    starting at the front-left corner."""
    # Bottom corners 0..3 run front-left, front-right, back-right, back-left: clockwise seen from
    # above, so reverse them after the first to turn counter-clockwise.
    return box_corners(boxes)[..., [0, 3, 2, 1], :2]


def transform_boxes(T: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Boxes ``[..., 7]`` carried by a rigid transform whose rotation is about z alone (ego to
    world, ego at one time to another); returns ``[..., 7]`` with the yaw wrapped."""
    boxes = np.asarray(boxes, dtype=np.float64)
    out = boxes.copy()
    out[..., :3] = transform_points(T, boxes[..., :3])
    out[..., 6] = wrap_yaw(boxes[..., 6] + yaw_of_rotation(T[:3, :3]))
    return out
