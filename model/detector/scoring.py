"""The one evaluation of frames: which of a frame's boxes are ground truth, and the APs of a set
of frames' predictions against them.

Every figure of detection quality goes through here (``priorlens eval`` of a checkpoint or a
results file, the inspector's *Evaluate this log*, the report), so they cannot disagree on what
counts:

- the paper's truth: the boxes some camera sees (:func:`seen_by_a_camera`), scored by AP at BEV
  IoU 0.1 and at 4 m centre distance within 50 m (:func:`model.detector.metrics3d.paper_aps`);
- the benchmark's truth: the boxes with lidar returns inside, as nuScenes' ``filter_eval_boxes``
  keeps them (:func:`nuscenes_truth`), scored by nuScenes' AP
  (:func:`model.detector.metrics3d.nuscenes_aps`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from model.detector.metrics3d import nuscenes_aps, paper_aps

#: A frame's predictions: boxes ``[N, 7]`` (ego frame), scores ``[N]``, class ids ``[N]``.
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


@dataclass
class Scoring:
    """Frames' predictions and truths, gathered one frame at a time (:meth:`add`), then scored
    once (:meth:`aps`). Frames without predictions add empty ones: a miss still counts."""

    predictions: list[Predictions] = field(default_factory=list)
    truths: list[FrameTruth] = field(default_factory=list)
    frames: list = field(default_factory=list)

    def add(self, frame, predictions: Predictions, truth: FrameTruth | None = None) -> FrameTruth:
        """Add one frame's predictions; ``truth`` when the caller already has the frame's (one
        truth for several variants); returns it."""
        truth = truth or frame_truth(frame)
        self.predictions.append(tuple(predictions))
        self.truths.append(truth)
        self.frames.append(frame)
        return truth

    def breakdown(self) -> dict[str, dict[str, np.ndarray]]:
        """What each kind of error costs, by distance band: :func:`model.detector.error_breakdown.delta_aps`
        of these frames, ``{split: {"ap" or kind: [C]}}`` (the failure index's figures)."""
        from model.detector.error_breakdown import delta_aps

        return delta_aps(list(zip(self.frames, self.truths, self.predictions)), split=None)

    def aps(self) -> dict[str, dict]:
        """``ap_bev_iou_0.1`` and ``ap_centre_4m`` (:func:`ap_3d`'s dicts: ``ap`` [C], PR curves)
        and ``ap_nuscenes`` (``ap`` [C], ``by_distance``)."""
        paper = [(t.boxes, t.classes) for t in self.truths]
        benchmark = [t.benchmark for t in self.truths]
        return paper_aps(self.predictions, paper) | {"ap_nuscenes": nuscenes_aps(self.predictions, benchmark)}
