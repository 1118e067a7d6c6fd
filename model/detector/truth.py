"""What a frame's predictions are scored against: which of its boxes are ground truth.

The evaluation (:func:`model.detector.evaluation.evaluate_frames`), the failure index and the
inspector's views all take a frame's truth from here, so they cannot disagree on what counts:

- the paper's truth: the boxes some camera sees (:func:`seen_by_a_camera`), scored by AP at BEV
  IoU 0.1 and at 4 m centre distance within 50 m (:func:`model.detector.metrics3d.paper_aps`);
- the benchmark's truth: the boxes with lidar returns inside, as nuScenes' ``filter_eval_boxes``
  keeps them (:func:`nuscenes_truth`), scored by nuScenes' AP
  (:func:`model.detector.metrics3d.nuscenes_aps`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: A frame's predictions as they are scored: boxes ``[N, 7]`` (ego frame), scores ``[N]``, class
#: ids ``[N]``.
Predictions = tuple[np.ndarray, np.ndarray, np.ndarray]


def seen_by_a_camera(frame) -> np.ndarray:
    """Mask ``[N]`` of the frame's boxes that some camera sees (an unknown visibility counts as
    seen): the objects a camera-only detector is asked to find."""
    return ~(frame.visibility <= 0)


def nuscenes_truth(frame) -> tuple[np.ndarray, np.ndarray]:
    """``(boxes [M, 7], classes [M])``: the frame's boxes nuScenes' detection benchmark evaluates,
    those with lidar returns inside (the devkit's ``filter_eval_boxes``; we have no radar). A
    frame whose boxes lack the count keeps the boxes a camera sees."""
    keep = np.where(frame.lidar_points >= 0, frame.lidar_points > 0, seen_by_a_camera(frame))
    return frame.boxes[keep], frame.classes[keep]


@dataclass
class FrameTruth:
    """What a frame's predictions are scored against."""

    boxes: np.ndarray  # [M, 7] ego frame: the boxes some camera sees
    classes: np.ndarray  # [M]
    benchmark: tuple[np.ndarray, np.ndarray]  # nuScenes' boxes [K, 7] and classes [K]


def frame_truth(frame) -> FrameTruth:
    seen = seen_by_a_camera(frame)
    return FrameTruth(frame.boxes[seen], frame.classes[seen], nuscenes_truth(frame))
