"""Scene builders: pure functions from log arrays to drawable arrays (no viser here).

Everything is drawn in the ego frame of the current frame, ego origin at the scene origin, so the
view follows the vehicle. Colours are RGB uint8.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from inspector.colours import CLASS_COLORS, EGO_COLOR, HIGHLIGHT_COLOR, HIGHLIGHT_NEAR_COLOR, UNKNOWN_COLOR
from model.classes import CLASS_NAMES
from model.data.log import Camera
from model.geometry import BOX_EDGES, box_corners, quaternion_wxyz

#: Nominal ego vehicle box (x, y, z, l, w, h, yaw) in metres: the rig does not record its size.
EGO_BOX = np.array([0.0, 0.0, 0.8, 4.6, 1.9, 1.6, 0.0])

#: Heights (metres, ego z) mapped to the two ends of the lidar colour map.
LIDAR_HEIGHT_RANGE = (-0.5, 3.0)


def class_colors(classes: np.ndarray) -> np.ndarray:
    """Colours ``[N, 3]`` uint8 of class ids ``[N]``; unknown ids are grey."""
    classes = np.asarray(classes, dtype=np.int64)
    known = (classes >= 0) & (classes < len(CLASS_COLORS))
    out = np.tile(UNKNOWN_COLOR, (len(classes), 1))
    out[known] = CLASS_COLORS[classes[known]]
    return out


def box_line_segments(boxes: np.ndarray, colors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 12 edges of each box, ordered as :data:`model.geometry.BOX_EDGES`.

    ``boxes`` [N, 7] ego frame, ``colors`` [N, 3] uint8. Returns segment endpoints
    ``[N * 12, 2, 3]`` float32 (metres) and their colours ``[N * 12, 2, 3]`` uint8.
    """
    corners = box_corners(np.asarray(boxes).reshape(-1, 7))  # [N, 8, 3]
    segments = corners[:, BOX_EDGES].reshape(-1, 2, 3)  # [N * 12, 2, 3]
    seg_colors = np.repeat(np.asarray(colors, dtype=np.uint8).reshape(-1, 1, 3), 12, axis=0)  # [N * 12, 1, 3]
    return segments.astype(np.float32), np.repeat(seg_colors, 2, axis=1)


def box_heading_segments(boxes: np.ndarray, colors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One segment per box from the centre of its top face to the middle of its top front edge.

    ``boxes`` [N, 7], ``colors`` [N, 3]. Returns ``[N, 2, 3]`` float32 and ``[N, 2, 3]`` uint8.
    """
    corners = box_corners(np.asarray(boxes).reshape(-1, 7))  # [N, 8, 3]
    top_centre = corners[:, 4:8].mean(axis=1)  # [N, 3]
    front_middle = corners[:, 4:6].mean(axis=1)  # corners 4, 5: top front-left, front-right
    segments = np.stack([top_centre, front_middle], axis=1)
    seg_colors = np.repeat(np.asarray(colors, dtype=np.uint8).reshape(-1, 1, 3), 2, axis=1)
    return segments.astype(np.float32), seg_colors


def object_segments(boxes: np.ndarray, colors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edges then heading lines of boxes ``[N, 7]``: ``[N * 13, 2, 3]`` float32 and uint8 colours."""
    edges, edge_colors = box_line_segments(boxes, colors)
    heads, head_colors = box_heading_segments(boxes, colors)
    return np.concatenate([edges, heads]), np.concatenate([edge_colors, head_colors])


def ground_truth_segments(boxes: np.ndarray, classes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth boxes ``[N, 7]`` with class ids ``[N]`` as one segment set coloured by class."""
    return object_segments(boxes, class_colors(classes))


def ego_segments() -> tuple[np.ndarray, np.ndarray]:
    """The nominal ego vehicle (:data:`EGO_BOX`) with its heading: ``[13, 2, 3]`` and colours."""
    return object_segments(EGO_BOX[None], EGO_COLOR[None])


@dataclass(frozen=True)
class Highlight:
    """What a Failures-tab pick marks in every view: ``boxes``, each (x, y, z, l, w, h, yaw) in the
    ego frame (metres, radians), the failing one first (a missed object, or a false positive), then
    the object a false positive is near; ``names`` says each in words. Frozen and made of tuples, so
    that it can be part of what a drawing is keyed by (:class:`inspector.scene_slots.SlotKey`)."""

    boxes: tuple[tuple[float, ...], ...]
    names: tuple[str, ...]

    def array(self) -> np.ndarray:
        """The boxes ``[K, 7]``."""
        return np.array(self.boxes, np.float64).reshape(-1, 7)

    def colors(self) -> np.ndarray:
        """Their colours ``[K, 3]`` uint8: :data:`HIGHLIGHT_COLOR` the first, the paler one the others."""
        return np.array([HIGHLIGHT_COLOR] + [HIGHLIGHT_NEAR_COLOR] * (len(self.boxes) - 1), np.uint8).reshape(-1, 3)


def highlight_of(boxes: list[np.ndarray], names: list[str]) -> Highlight | None:
    """A :class:`Highlight` of boxes ``[7]`` and their names (None for none)."""
    if not boxes:
        return None
    return Highlight(tuple(tuple(float(v) for v in np.asarray(b).reshape(7)) for b in boxes), tuple(names))


def lidar_colors(points: np.ndarray) -> np.ndarray:
    """Colours ``[P, 3]`` uint8 of lidar points ``[P, >=3]`` (ego frame) by height, turbo map."""
    lo, hi = LIDAR_HEIGHT_RANGE
    z = np.asarray(points, dtype=np.float64).reshape(len(points), -1)[:, 2]
    level = np.round(255.0 * np.clip((z - lo) / (hi - lo), 0.0, 1.0)).astype(np.uint8)  # [P]
    bgr = cv2.applyColorMap(level[:, None], cv2.COLORMAP_TURBO)  # [P, 1, 3]
    return np.ascontiguousarray(bgr[:, 0, ::-1])


def camera_frustum_pose(camera: Camera) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Pose and shape of a camera for viser's frustum, in the ego frame.

    viser's frustum follows OpenCV (looks along +z, x right, y down) like our camera frame, so its
    rotation is ``T_ego_cam``'s. Returns ``wxyz`` [4], ``position`` [3] metres, the vertical field
    of view (radians) and the aspect ratio tan(half horizontal fov) / tan(half vertical fov), which
    is width / height for square pixels. Assumes the principal point at the image centre.
    """
    fx, fy = camera.K[0, 0], camera.K[1, 1]
    fov_y = 2.0 * np.arctan(0.5 * camera.height / fy)
    aspect = (camera.width / fx) / (camera.height / fy)
    return quaternion_wxyz(camera.T_ego_cam[:3, :3]), camera.T_ego_cam[:3, 3].copy(), float(fov_y), float(aspect)


def frustum_image(rgb: np.ndarray, max_width: int = 320) -> np.ndarray:
    """Downscale an RGB image ``[H, W, 3]`` uint8 to at most ``max_width`` pixels wide."""
    height, width = rgb.shape[:2]
    if width <= max_width:
        return rgb
    size = (max_width, max(1, round(height * max_width / width)))
    return cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)


def frame_summary(position: int, last: int, index: int, timestamp: float, classes: np.ndarray) -> str:
    """Markdown for the info panel: slider ``position`` of ``last``, the log's frame ``index``, the
    timestamp (seconds) and the number of ground-truth objects per class."""
    counts = np.bincount(np.asarray(classes, dtype=np.int64), minlength=len(CLASS_NAMES))
    objects = " · ".join(f"{name}: {counts[i]}" for i, name in enumerate(CLASS_NAMES))
    return f"**Frame {position}** / {last} · index {index} · t = {timestamp:.2f} s\n\nObjects: {objects}"


#: Mosaic layout of the usual six-camera rig, as a driver would lay the views out: front row
#: left to right, back row as seen looking back. Other rigs keep their own order.
MOSAIC_ORDER = ("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT")


def mosaic_order(names: tuple[str, ...]) -> list[int]:
    """Indices into ``names`` in mosaic order (:data:`MOSAIC_ORDER` when the rig has those)."""
    if set(names) == set(MOSAIC_ORDER):
        return [names.index(n) for n in MOSAIC_ORDER]
    return list(range(len(names)))
