"""Metrics of the 2D priors: 2D detection AP, semantic mIoU and depth error.

2D AP. Per class, predictions of all images are sorted by score and matched greedily, one image at
a time: a prediction takes the unmatched, not ignored ground-truth box of its class with the highest
IoU if that IoU is >= ``iou_threshold`` (a true positive). Otherwise, if its IoU with an ignored box
of its class is >= ``iou_threshold``, it is dropped (neither true nor false positive; an ignored box
absorbs any number of predictions); otherwise it is a false positive. Ignored boxes do not count as
ground truth, so missing them costs nothing. AP is VOC's all-point interpolation: the area under the
precision envelope (precision made non-increasing in recall) of the precision-recall curve.

Ignore rule (:func:`ignore_mask`): a ground-truth 2D box is ignored when its height is below
``min_height`` pixels (8) or less than ``min_visible`` (20 %) of the object is visible; an unknown
visible fraction (NaN) does not make a box ignored.

Boxes are xyxy pixels with pixel centres at integers (``model.data.log.Boxes2D``), so a box's area
is ``(x1 - x0) * (y1 - y0)`` with no ``+ 1``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from model.data.log import Boxes2D
from model.priors.interface import MAX_DEPTH, NUM_SEMANTIC


def ignore_mask(boxes_2d: Boxes2D, min_height: float = 8.0, min_visible: float = 0.2) -> np.ndarray:
    """[M] bool: True for boxes that evaluation ignores (module docstring)."""
    height = boxes_2d.xyxy[:, 3] - boxes_2d.xyxy[:, 1]
    return (height < min_height) | (boxes_2d.visible_fraction < min_visible)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU [N, M] of boxes ``a`` [N, 4] and ``b`` [M, 4], xyxy pixels."""
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=-1)
    area_a = np.prod(a[:, 2:] - a[:, :2], axis=-1)
    area_b = np.prod(b[:, 2:] - b[:, :2], axis=-1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def _match_image(boxes, scores, gt_boxes, gt_ignore, iou_threshold):
    """Greedy matching of one image and class. Returns the scores [K] and true-positive flags [K]
    of the predictions that are not dropped."""
    order = np.argsort(-scores, kind="stable")
    iou = box_iou(boxes[order], gt_boxes)  # (N, M)
    matched = np.zeros(len(gt_boxes), bool)
    is_tp = np.zeros(len(order), bool)
    dropped = np.zeros(len(order), bool)
    for i, row in enumerate(iou):
        free = np.where(matched | gt_ignore, -1.0, row)
        if len(free) and free.max() >= iou_threshold:
            matched[free.argmax()] = is_tp[i] = True
        else:
            dropped[i] = (row[gt_ignore] >= iou_threshold).any()
    return scores[order][~dropped], is_tp[~dropped]


def average_precision(recall: np.ndarray, precision: np.ndarray) -> float:
    """VOC all-point AP: area under the precision envelope of a PR curve, ``recall`` and
    ``precision`` [K] in order of decreasing score."""
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[0.0], precision, [0.0]])
    envelope = np.maximum.accumulate(mpre[::-1])[::-1]
    return float(np.sum((mrec[1:] - mrec[:-1]) * envelope[1:]))


def ap_2d(
    predictions: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    ground_truth: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    iou_threshold: float = 0.5,
    num_classes: int = 2,
) -> dict:
    """2D detection AP over many images (module docstring).

    ``predictions``: per image ``(boxes [N, 4] pixels, scores [N], classes [N])``;
    ``ground_truth``: per image ``(boxes [M, 4] pixels, classes [M], ignore [M] bool)``; numpy
    arrays or CPU tensors. Returns, indexed by class id: ``ap`` [C] (NaN for a class without ground
    truth), ``recall``, ``precision`` and ``scores`` (C arrays [K], the PR curve in order of
    decreasing score), ``num_gt`` [C] (not ignored) and ``num_tp`` [C]; and ``mean_ap`` over the
    classes with ground truth.
    """
    scores = [[] for _ in range(num_classes)]
    tps = [[] for _ in range(num_classes)]
    num_gt = np.zeros(num_classes, np.int64)
    for (boxes, pred_scores, pred_classes), (gt_boxes, gt_classes, gt_ignore) in zip(
        predictions, ground_truth, strict=True
    ):
        boxes, gt_boxes = np.asarray(boxes, np.float64).reshape(-1, 4), np.asarray(gt_boxes, np.float64).reshape(-1, 4)
        pred_scores, pred_classes = np.asarray(pred_scores, np.float64), np.asarray(pred_classes)
        gt_classes, gt_ignore = np.asarray(gt_classes), np.asarray(gt_ignore, bool)
        for c in range(num_classes):
            p, g = pred_classes == c, gt_classes == c
            num_gt[c] += np.count_nonzero(~gt_ignore[g])
            s, tp = _match_image(boxes[p], pred_scores[p], gt_boxes[g], gt_ignore[g], iou_threshold)
            scores[c].append(s)
            tps[c].append(tp)

    return curves_and_ap(scores, tps, num_gt)


def curves_and_ap(scores: list[list[np.ndarray]], tps: list[list[np.ndarray]], num_gt: np.ndarray) -> dict:
    """PR curves and AP per class from the matched predictions of many images: ``scores[c]`` and
    ``tps[c]`` hold one array per image (scores, and whether each was a true positive); ``num_gt``
    [C] counts the ground truth that is not ignored. Shared by the 2D and 3D evaluations."""
    num_classes = len(num_gt)
    ap, curves = np.full(num_classes, np.nan), {"recall": [], "precision": [], "scores": []}
    num_tp = np.zeros(num_classes, np.int64)
    for c in range(num_classes):
        s = np.concatenate(scores[c]) if scores[c] else np.zeros(0)
        order = np.argsort(-s, kind="stable")
        tp = np.concatenate(tps[c])[order] if tps[c] else np.zeros(0, bool)
        tp_cum, fp_cum = np.cumsum(tp), np.cumsum(~tp)
        recall = tp_cum / max(num_gt[c], 1)
        precision = tp_cum / np.maximum(tp_cum + fp_cum, 1)
        if num_gt[c]:
            ap[c] = average_precision(recall, precision)
        curves["recall"].append(recall)
        curves["precision"].append(precision)
        curves["scores"].append(s[order])
        num_tp[c] = tp.sum()
    mean_ap = float(np.nanmean(ap)) if num_gt.any() else float("nan")
    return {"ap": ap, "mean_ap": mean_ap, **curves, "num_gt": num_gt, "num_tp": num_tp}


class SemanticConfusion:
    """Confusion matrix of semantic maps, accumulated over batches: ``matrix[t, p]`` counts cells of
    target channel ``t`` predicted as ``p``."""

    def __init__(self, num_classes: int = NUM_SEMANTIC):
        self.num_classes = num_classes
        self.matrix = torch.zeros(num_classes, num_classes, dtype=torch.int64)

    def update(self, pred: torch.Tensor, target: torch.Tensor) -> None:
        """``pred`` [B, C, h, w] scores (probabilities or logits) or [B, h, w] labels; ``target``
        [B, C, h, w] soft maps or [B, h, w] labels. A cell's class is the argmax over C."""
        pred = pred.argmax(1) if pred.dim() == 4 else pred
        target = target.argmax(1) if target.dim() == 4 else target
        C = self.num_classes
        idx = target.reshape(-1).long() * C + pred.reshape(-1).long()
        self.matrix += torch.bincount(idx.cpu(), minlength=C * C).reshape(C, C)

    def per_class_iou(self) -> np.ndarray:
        """[C] IoU per channel, TP / (TP + FP + FN); NaN for a channel absent from target and
        prediction."""
        m = self.matrix.double().numpy()
        tp = np.diag(m)
        union = m.sum(0) + m.sum(1) - tp
        return np.divide(tp, union, out=np.full_like(tp, np.nan), where=union > 0)

    def miou(self) -> float:
        """Mean IoU over the channels that occur."""
        iou = self.per_class_iou()
        return float(np.nanmean(iou)) if not np.isnan(iou).all() else float("nan")


class DepthError:
    """Depth-map error, accumulated over batches, on cells whose true depth is in
    (``min_depth``, ``max_depth``) metres: cells of sky (target 1), beyond ``max_depth`` (clipped to
    1) and at the camera are left out."""

    def __init__(self, max_depth: float = MAX_DEPTH, min_depth: float = 0.5):
        self.max_depth, self.min_depth = max_depth, min_depth
        self.abs_rel_sum = 0.0
        self.sq_err_sum = 0.0
        self.count = 0

    def update(self, pred: torch.Tensor, target: torch.Tensor) -> None:
        """``pred``, ``target`` [B, 1, h, w] depth / ``max_depth`` in [0, 1]."""
        d_pred = pred.detach().double() * self.max_depth
        d_true = target.detach().double() * self.max_depth
        valid = (d_true > self.min_depth) & (target < 1)
        err = (d_pred - d_true)[valid]
        self.abs_rel_sum += float((err.abs() / d_true[valid]).sum())
        self.sq_err_sum += float((err**2).sum())
        self.count += int(valid.sum())

    def abs_rel(self) -> float:
        """Mean ``|d_pred - d_true| / d_true`` over valid cells."""
        return self.abs_rel_sum / self.count if self.count else float("nan")

    def rmse(self) -> float:
        """Root mean square depth error over valid cells, metres."""
        return (self.sq_err_sum / self.count) ** 0.5 if self.count else float("nan")
