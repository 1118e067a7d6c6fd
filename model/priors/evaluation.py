"""Evaluating a prior source: 2D AP at IoU 0.5 per class, semantic mIoU, depth absolute relative
error, over the frames of some logs (``priorlens eval-backbone``)."""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from model.classes import CLASS_NAMES, SEMANTIC_CHANNELS
from model.data.log import Log
from model.priors.metrics2d import DepthError, SemanticConfusion, ap_2d, ignore_mask
from model.priors.sources import backbone_priors
from model.priors.targets import frame_dense_targets
from model.priors.training import frame_images

#: Evaluation keeps many low-score detections so the PR curve reaches high recall.
EVAL_MAX_DETECTIONS = 100
EVAL_MIN_SCORE = 0.02


def sample_frames(logs: list[Log], max_frames: int = 0) -> list:
    """All frames of ``logs``, or ``max_frames`` of them spread evenly over the logs."""
    frames = [fr for log in logs for fr in log.frames]
    if max_frames and len(frames) > max_frames:
        frames = [frames[i] for i in np.linspace(0, len(frames) - 1, max_frames).round().astype(int)]
    return frames


def evaluate_priors(model, logs: list[Log], max_frames: int = 0, progress: bool = False) -> dict:
    """Figures of a backbone on the frames of ``logs`` (all cameras): ``ap`` per class name at IoU
    0.5, ``miou`` and per-channel ``iou``, ``depth_abs_rel`` and ``depth_rmse_m``, with counts."""
    predictions, truths = [], []
    confusion, depth_error = SemanticConfusion(), DepthError()
    frames = sample_frames(logs, max_frames)
    for frame in tqdm(frames, unit="frame", desc="eval-backbone", disable=not progress, leave=False):
        cams = frame.rig.camera_names
        priors = backbone_priors(model, frame_images(frame, cams), EVAL_MAX_DETECTIONS, EVAL_MIN_SCORE)
        semantic, depth = frame_dense_targets(frame, cams)
        confusion.update(priors.semantic, semantic)
        depth_error.update(priors.depth, depth)
        for cam, det in zip(cams, priors.detections):
            gt = frame.boxes_2d[cam]
            predictions.append((det.boxes.numpy(), det.scores.numpy(), det.classes.numpy()))
            truths.append((gt.xyxy, gt.classes, ignore_mask(gt)))
    ap = ap_2d(predictions, truths, iou_threshold=0.5, num_classes=len(CLASS_NAMES))
    iou = confusion.per_class_iou()
    return {
        "frames": len(frames),
        "ap": {name: float(ap["ap"][c]) for c, name in enumerate(CLASS_NAMES)},
        "num_gt": {name: int(ap["num_gt"][c]) for c, name in enumerate(CLASS_NAMES)},
        "miou": confusion.miou(),
        "iou": {name: float(iou[c]) for c, name in enumerate(SEMANTIC_CHANNELS)},
        "depth_abs_rel": depth_error.abs_rel(),
        "depth_rmse_m": depth_error.rmse(),
        "pr_curves": {
            name: {"recall": ap["recall"][c].tolist()[::10], "precision": ap["precision"][c].tolist()[::10]}
            for c, name in enumerate(CLASS_NAMES)
        },
    }
