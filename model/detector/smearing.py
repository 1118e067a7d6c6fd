"""The smearing measure (docs/metrics.md): predictions that lie on a camera ray through a true
object but away from it, the paper's Fig. 3(a) in a number. Per frame, from arrays: the
evaluation sums it over frames and the failure index marks each prediction with it.
"""

from __future__ import annotations

import numpy as np

from model.detector.metrics3d import MAX_RANGE
from model.geometry import bev_polygons

#: Score above which a prediction is "confident" for the smearing measure.
SMEAR_SCORE = 0.3
#: A confident prediction smears when it lies within this bearing of a true object, seen from a
#: camera, but farther than SMEAR_DISTANCE from every true object of its class.
SMEAR_BEARING = np.deg2rad(2.0)
SMEAR_DISTANCE = 4.0


def smearing_count(
    pred: dict, gt_boxes: np.ndarray, gt_classes: np.ndarray, camera_centres: np.ndarray
) -> tuple[int, int]:
    """Confident predictions that lie on a camera ray through a true object but away from it.

    Returns ``(smeared, confident)`` counts within ``MAX_RANGE``: a confident prediction (score >=
    SMEAR_SCORE) smears when, from some camera centre ``[N_cam, 3]``, its BEV bearing is within
    SMEAR_BEARING of a true object's while its centre is more than SMEAR_DISTANCE from every true
    object of its class.
    """
    keep = (pred["scores"] >= SMEAR_SCORE) & (np.hypot(pred["boxes"][:, 0], pred["boxes"][:, 1]) <= MAX_RANGE)
    boxes, classes = pred["boxes"][keep], pred["classes"][keep]
    if not len(boxes) or not len(gt_boxes):
        return 0, int(len(boxes))
    smeared = 0
    for box, cls in zip(boxes, classes):
        same = gt_boxes[gt_classes == cls]
        if len(same) and np.hypot(*(same[:, :2] - box[:2]).T).min() <= SMEAR_DISTANCE:
            continue  # it sits on an object of its class
        for c in camera_centres[:, :2]:
            bearing_pred = np.arctan2(*(box[:2] - c)[::-1])
            bearing_gt = np.arctan2(gt_boxes[:, 1] - c[1], gt_boxes[:, 0] - c[0])
            diff = np.abs((bearing_gt - bearing_pred + np.pi) % (2 * np.pi) - np.pi)
            if (diff <= SMEAR_BEARING).any():
                smeared += 1
                break
    return smeared, int(len(boxes))


def smearing_queries(centres: np.ndarray, gt_boxes: np.ndarray, camera_centres: np.ndarray) -> np.ndarray:
    """The paper's Fig. 3(a) in a number: which queries of the last block smear.

    Every query counts, with no score cut and no post-processing. A query smears when, seen from
    some camera centre ``[N_cam, 3]``, its predicted BEV centre (``centres`` [Q, 3], ego frame,
    metres) lies inside the bearing interval that a true object's footprint covers (widened by
    SMEAR_BEARING), that is on a camera ray through the object, while it is more than
    SMEAR_DISTANCE from every true object (``gt_boxes`` [M, 7]). Only queries within MAX_RANGE
    count. Returns the mask ``[Q]``.
    """
    centres = np.asarray(centres, dtype=np.float64)
    near = np.hypot(centres[:, 0], centres[:, 1]) <= MAX_RANGE
    if not len(gt_boxes) or not near.any():
        return np.zeros(len(centres), dtype=bool)
    far = np.hypot(centres[:, None, 0] - gt_boxes[None, :, 0], centres[:, None, 1] - gt_boxes[None, :, 1])
    candidates = near & (far > SMEAR_DISTANCE).all(axis=1)  # (q,)
    corners = bev_polygons(gt_boxes)  # (m, 4, 2)
    on_ray = np.zeros(len(centres), dtype=bool)
    for c in camera_centres[:, :2]:
        centre_bearing = np.arctan2(gt_boxes[:, 1] - c[1], gt_boxes[:, 0] - c[0])  # (m,)
        corner_bearing = np.arctan2(corners[..., 1] - c[1], corners[..., 0] - c[0])  # (m, 4)
        half_width = np.abs(_angle_diff(corner_bearing, centre_bearing[:, None])).max(axis=1) + SMEAR_BEARING
        bearing = np.arctan2(centres[:, 1] - c[1], centres[:, 0] - c[0])  # (q,)
        on_ray |= (np.abs(_angle_diff(bearing[:, None], centre_bearing[None, :])) <= half_width[None, :]).any(axis=1)
    return candidates & on_ray


def _angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a - b`` wrapped to [-pi, pi)."""
    return (a - b + np.pi) % (2 * np.pi) - np.pi
