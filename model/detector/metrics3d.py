"""Metrics of the 3D detector: rotated BEV IoU, BEV centre distance and 3D detection AP (paper, Sec. IV).

The paper reports two APs per class (VEHICLE, HUMAN), within 50 m of the ego vehicle:
:func:`ap_bev_iou` (a match needs a bird's-eye-view IoU of at least 0.1) and
:func:`ap_centre_distance` (a match needs BEV centre distance of at most 4 m). Both are
:func:`ap_3d` with one criterion and threshold; docs/metrics.md states the definition.

3D AP. Ground truth and predictions whose box centre lies more than ``max_range`` metres from the
ego origin in BEV (``hypot(x, y)``) are left out before matching. Per class, predictions of all
frames are sorted by score and matched greedily, one frame at a time: a prediction takes the
unmatched, not ignored ground-truth box of its class in its frame with the best affinity (highest
IoU, or nearest centre) if it meets the threshold (IoU >= threshold, or distance <= threshold): a
true positive. Otherwise, if it meets the threshold with an ignored box of its class, it is dropped
(neither true nor false positive; an ignored box absorbs any number of predictions); otherwise it is
a false positive. Ignored boxes do not count as ground truth. AP is VOC's all-point interpolation
(:func:`model.priors.metrics2d.average_precision`, the one owner of the AP definition), as in the 2D
evaluation.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from model.classes import HUMAN, VEHICLE
from model.geometry import bev_polygons
from model.priors.metrics2d import curves_and_ap

#: Evaluation region: BEV distance (metres) of a box centre from the ego origin.
MAX_RANGE = 50.0
#: The paper's thresholds: BEV IoU (fraction) and centre distance (metres).
BEV_IOU_THRESHOLD = 0.1
CENTRE_DISTANCE_THRESHOLD = 4.0

# Points closer than this (metres) to a polygon's edge line count as on it; parallel edges
# (|sin| below _PARALLEL) do not intersect. Both only decide degenerate cases whose area is ~0.
_ON_EDGE = 1e-9
_PARALLEL = 1e-12


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z component of the cross product of 2D vectors ``[..., 2]``."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _convex_intersection_area(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Areas ``[K]`` (m^2) of the intersections of convex counter-clockwise quadrilaterals ``p`` and
    ``q`` [K, 4, 2].

    The intersection of two convex polygons is the convex polygon whose vertices are the corners of
    each that lie inside the other plus the crossings of their edges: 4 + 4 + 16 candidate points,
    each valid or not. Sorted by angle about their mean, the valid ones trace the polygon, and the
    shoelace formula gives its area. Fixed-size arrays keep this vectorised over all pairs, where
    clipping (Sutherland-Hodgman) would produce a different vertex count per pair.
    """
    K = len(p)
    p_edges, q_edges = np.roll(p, -1, axis=1) - p, np.roll(q, -1, axis=1) - q  # [K, 4, 2]

    def inside(points, poly, edges):
        # Signed distance of each point [K, P, 2] to the left of each edge line [K, 4, 2]; a point is
        # inside a counter-clockwise convex polygon when it lies left of (or on) every edge.
        length = np.linalg.norm(edges, axis=-1)  # [K, 4]
        side = _cross(edges[:, None, :, :], points[:, :, None, :] - poly[:, None, :, :])  # [K, P, 4]
        side = side / np.where(length > 0, length, 1.0)[:, None, :]
        return (side >= -_ON_EDGE).all(axis=-1)  # [K, P]

    # Edge crossings: p_i + t * dp_i = q_j + u * dq_j with t, u in [0, 1].
    dp, dq = p_edges[:, :, None, :], q_edges[:, None, :, :]  # [K, 4, 1, 2], [K, 1, 4, 2]
    offset = q[:, None, :, :] - p[:, :, None, :]  # [K, 4, 4, 2]
    denom = _cross(dp, dq)  # [K, 4, 4]
    scale = np.linalg.norm(dp, axis=-1) * np.linalg.norm(dq, axis=-1)
    crosses = np.abs(denom) > _PARALLEL * np.maximum(scale, 1e-300)
    safe = np.where(crosses, denom, 1.0)
    t, u = _cross(offset, dq) / safe, _cross(offset, dp) / safe
    eps = 1e-12
    crosses &= (t >= -eps) & (t <= 1 + eps) & (u >= -eps) & (u <= 1 + eps)
    crossings = p[:, :, None, :] + t[..., None] * dp  # [K, 4, 4, 2]

    points = np.concatenate([p, q, crossings.reshape(K, 16, 2)], axis=1)  # [K, 24, 2]
    valid = np.concatenate([inside(p, q, q_edges), inside(q, p, p_edges), crosses.reshape(K, 16)], axis=1)

    count = valid.sum(axis=1)  # [K]
    centre = (points * valid[..., None]).sum(axis=1) / np.maximum(count, 1)[:, None]  # [K, 2]
    rel = points - centre[:, None, :]
    angle = np.where(valid, np.arctan2(rel[..., 1], rel[..., 0]), np.inf)
    order = np.argsort(angle, axis=1)
    rel = np.take_along_axis(rel, order[..., None], axis=1)
    valid = np.take_along_axis(valid, order, axis=1)
    # Invalid slots (sorted last) repeat the first point: their shoelace terms cancel, and the
    # closing term runs from the last valid point back to the first as it should.
    rel = np.where(valid[..., None], rel, rel[:, :1, :])
    area = 0.5 * _cross(rel, np.roll(rel, -1, axis=1)).sum(axis=1)
    return np.where(count >= 3, np.abs(area), 0.0)


def bev_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotated bird's-eye-view IoU ``[N, M]`` of boxes ``a`` [N, 7] and ``b`` [M, 7] (ego frame,
    :data:`model.geometry.BOX_FIELDS`): footprint intersection area over union area; z and h do not
    enter. Pairs with an empty union (zero-area footprints) have IoU 0."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 7)
    area_a, area_b = a[:, 3] * a[:, 4], b[:, 3] * b[:, 4]  # [N], [M]
    inter = np.zeros((len(a), len(b)))
    # Only pairs whose circumscribed circles overlap can intersect; most pairs of a frame do not.
    radius_a, radius_b = 0.5 * np.hypot(a[:, 3], a[:, 4]), 0.5 * np.hypot(b[:, 3], b[:, 4])
    near = centre_distance(a, b) <= radius_a[:, None] + radius_b[None, :]  # [N, M]
    i, j = np.nonzero(near)
    if len(i):
        inter[i, j] = _convex_intersection_area(bev_polygons(a)[i], bev_polygons(b)[j])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def centre_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """BEV distance ``[N, M]`` (metres) between the centres of boxes ``a`` [N, 7] and ``b`` [M, 7]."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 7)
    return np.linalg.norm(a[:, None, :2] - b[None, :, :2], axis=-1)


def _match_frame(affinity: np.ndarray, scores: np.ndarray, gt_ignore: np.ndarray, min_affinity: float):
    """Greedy matching of one frame and class: ``affinity`` [N, M] (higher is better), ``scores``
    [N], ``gt_ignore`` [M]. Returns the scores [K] and true-positive flags [K] of the predictions
    that are not dropped, and the indices [K] of those and of the ground truth each matched (-1:
    none)."""
    order = np.argsort(-scores, kind="stable")
    matched = np.zeros(affinity.shape[1], bool)
    is_tp = np.zeros(len(order), bool)
    dropped = np.zeros(len(order), bool)
    match = np.full(len(order), -1)
    for k, row in enumerate(affinity[order]):
        free = np.where(matched | gt_ignore, -np.inf, row)
        if len(free) and free.max() >= min_affinity:
            match[k] = free.argmax()
            matched[match[k]] = is_tp[k] = True
        else:
            dropped[k] = (row[gt_ignore] >= min_affinity).any()
    return scores[order][~dropped], is_tp[~dropped], order[~dropped], match[~dropped]


def _in_range(boxes: np.ndarray, max_range: float) -> np.ndarray:
    """[N] bool: box centres within ``max_range`` metres of the ego origin in BEV."""
    return np.hypot(boxes[:, 0], boxes[:, 1]) <= max_range


class FrameMatch(NamedTuple):
    """One frame and class as the AP counts it: the ``scores`` [K] and true-positive flags ``tp``
    [K] of the predictions not dropped, best score first (stable); ``num_gt`` the ground truth in
    range and not ignored; ``distance`` [K] each prediction's BEV distance, or its object's where it
    is a true positive; ``gt_distance`` [num_gt] the distances of the ground truth counted."""

    scores: np.ndarray
    tp: np.ndarray
    num_gt: int
    distance: np.ndarray
    gt_distance: np.ndarray


def frame_matches(
    prediction: tuple[np.ndarray, np.ndarray, np.ndarray],
    gt: tuple[np.ndarray, ...],
    criterion: str,
    threshold: float,
    classes: Sequence[int] = (VEHICLE, HUMAN),
    max_range: float = MAX_RANGE,
) -> list[FrameMatch]:
    """One frame's part of :func:`ap_3d` (its arguments, for one frame): a :class:`FrameMatch`
    per class of ``classes``. :func:`ap_3d` of many frames is
    :func:`model.priors.metrics2d.curves_and_ap` of these, frame after frame."""
    if criterion == "iou":
        affinity_fn, min_affinity = bev_iou, threshold
    elif criterion == "distance":
        # Nearest centre first: the affinity is the negated distance.
        affinity_fn, min_affinity = (lambda a, b: -centre_distance(a, b)), -threshold
    else:
        raise ValueError(f"criterion must be 'iou' or 'distance', not {criterion!r}")
    boxes, pred_scores, pred_classes = prediction
    gt_boxes, gt_classes = np.asarray(gt[0], np.float64).reshape(-1, 7), np.asarray(gt[1]).reshape(-1)
    gt_ignore = np.asarray(gt[2], bool).reshape(-1) if len(gt) > 2 else np.zeros(len(gt_boxes), bool)
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    pred_scores = np.asarray(pred_scores, np.float64).reshape(-1)
    pred_classes = np.asarray(pred_classes).reshape(-1)
    keep, gt_keep = _in_range(boxes, max_range), _in_range(gt_boxes, max_range)
    out = []
    for c in classes:
        p, g = keep & (pred_classes == int(c)), gt_keep & (gt_classes == int(c))
        affinity = affinity_fn(boxes[p], gt_boxes[g])  # [N_c, M_c]
        s, tp, kept, match = _match_frame(affinity, pred_scores[p], gt_ignore[g], min_affinity)
        pred_d, gt_d = np.hypot(*boxes[p][:, :2].T), np.hypot(*gt_boxes[g][:, :2].T)
        distance = np.where(tp, gt_d[np.maximum(match, 0)] if len(gt_d) else 0.0, pred_d[kept])
        out.append(FrameMatch(s, tp, int(np.count_nonzero(~gt_ignore[g])), distance, gt_d[~gt_ignore[g]]))
    return out


def ap_3d(
    predictions: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    ground_truth: Sequence[tuple[np.ndarray, ...]],
    criterion: str,
    threshold: float,
    classes: Sequence[int] = (VEHICLE, HUMAN),
    max_range: float = MAX_RANGE,
) -> dict:
    """3D detection AP over many frames (module docstring).

    ``predictions``: per frame ``(boxes [N, 7], scores [N], classes [N])``; ``ground_truth``: per
    frame ``(boxes [M, 7], classes [M])`` or ``(boxes [M, 7], classes [M], ignore [M] bool)``; boxes
    in the ego frame, numpy arrays or CPU tensors. ``criterion`` is ``"iou"`` (BEV IoU >=
    ``threshold``) or ``"distance"`` (BEV centre distance <= ``threshold`` metres).

    Returns, indexed like ``classes`` (by class id for the default): ``ap`` [C] (NaN for a class
    without ground truth), ``recall``, ``precision`` and ``scores`` (C arrays [K], the PR curve in
    order of decreasing score), ``num_gt`` [C] (in range, not ignored) and ``num_tp`` [C]; and
    ``mean_ap`` over the classes with ground truth, and ``classes``.
    """
    if criterion not in ("iou", "distance"):
        raise ValueError(f"criterion must be 'iou' or 'distance', not {criterion!r}")
    classes = tuple(int(c) for c in classes)
    C = len(classes)
    scores = [[] for _ in range(C)]
    tps = [[] for _ in range(C)]
    num_gt = np.zeros(C, np.int64)
    for pred, gt in zip(predictions, ground_truth, strict=True):
        for ci, m in enumerate(frame_matches(pred, gt, criterion, threshold, classes, max_range)):
            scores[ci].append(m.scores)
            tps[ci].append(m.tp)
            num_gt[ci] += m.num_gt
    return curves_and_ap(scores, tps, num_gt) | {"classes": classes}


def ap_bev_iou(
    predictions: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    ground_truth: Sequence[tuple[np.ndarray, ...]],
    threshold: float = BEV_IOU_THRESHOLD,
    classes: Sequence[int] = (VEHICLE, HUMAN),
    max_range: float = MAX_RANGE,
) -> dict:
    """The paper's AP at BEV IoU 0.1 within 50 m: :func:`ap_3d` with ``criterion="iou"``."""
    return ap_3d(predictions, ground_truth, "iou", threshold, classes, max_range)


def ap_centre_distance(
    predictions: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    ground_truth: Sequence[tuple[np.ndarray, ...]],
    threshold: float = CENTRE_DISTANCE_THRESHOLD,
    classes: Sequence[int] = (VEHICLE, HUMAN),
    max_range: float = MAX_RANGE,
) -> dict:
    """The paper's AP at 4 m BEV centre distance within 50 m: :func:`ap_3d` with
    ``criterion="distance"``."""
    return ap_3d(predictions, ground_truth, "distance", threshold, classes, max_range)


#: nuScenes' centre-distance thresholds (metres), and the recall and precision below which its AP
#: counts nothing.
NUSCENES_DISTANCES = (0.5, 1.0, 2.0, 4.0)
NUSCENES_MIN_RECALL = NUSCENES_MIN_PRECISION = 0.1
#: nuScenes' evaluation range per class (``detection_cvpr_2019``: 50 m for car, truck, bus,
#: trailer and construction vehicle, 40 m for pedestrian): ground truth and predictions beyond it
#: are left out.
NUSCENES_RANGES = {VEHICLE: 50.0, HUMAN: 40.0}


def nuscenes_ap_of_curve(recall: np.ndarray, precision: np.ndarray) -> float:
    """nuScenes' AP of one PR curve (in score order): the precision on 101 recall points (0 past
    the last recall), the points above 10 % recall, less 10 % precision, clipped at 0, their mean
    over 0.9 (the devkit's ``accumulate`` and ``calc_ap``)."""
    if not len(recall):
        return 0.0
    points = np.interp(np.linspace(0, 1, 101), recall, precision, right=0)
    kept = points[round(100 * NUSCENES_MIN_RECALL) + 1 :] - NUSCENES_MIN_PRECISION
    return float(np.clip(kept, 0, None).mean() / (1 - NUSCENES_MIN_PRECISION))


def nuscenes_aps(
    predictions: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    ground_truth: Sequence[tuple[np.ndarray, ...]],
    classes: Sequence[int] = (VEHICLE, HUMAN),
) -> dict:
    """nuScenes' detection AP per class: the mean over :data:`NUSCENES_DISTANCES` of
    :func:`nuscenes_ap_of_curve` on centre-distance matching within the class's
    :data:`NUSCENES_RANGES`; ``ground_truth`` the boxes the benchmark evaluates
    (:func:`model.detector.truth.nuscenes_truth`). ``ap`` [C] (NaN without ground truth) and
    ``by_distance`` {metres: [C]}."""
    by_distance = {}
    for d in NUSCENES_DISTANCES:
        row = []
        for c in classes:
            r = ap_centre_distance(predictions, ground_truth, d, (c,), NUSCENES_RANGES.get(int(c), MAX_RANGE))
            row.append(nuscenes_ap_of_curve(r["recall"][0], r["precision"][0]) if r["num_gt"][0] else np.nan)
        by_distance[d] = np.array(row)
    return {"ap": np.mean(list(by_distance.values()), axis=0), "by_distance": by_distance}


def paper_aps(
    predictions: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], ground_truth: Sequence[tuple[np.ndarray, ...]]
) -> dict[str, dict]:
    """Both of the paper's APs over a set of frames: ``ap_bev_iou_0.1`` and ``ap_centre_4m``, each
    as :func:`ap_3d` returns it."""
    return {
        "ap_bev_iou_0.1": ap_bev_iou(predictions, ground_truth),
        "ap_centre_4m": ap_centre_distance(predictions, ground_truth),
    }


def frame_outcomes(
    boxes: np.ndarray,
    scores: np.ndarray,
    classes: np.ndarray,
    gt_boxes: np.ndarray,
    gt_classes: np.ndarray,
    min_score: float,
    threshold: float = BEV_IOU_THRESHOLD,
    max_range: float = MAX_RANGE,
) -> dict[str, np.ndarray]:
    """True and false positives and misses of one frame at a score threshold, matched as the AP
    does (greedy by score, one ground-truth box per prediction, same class, BEV IoU >= ``threshold``,
    within ``max_range``).

    Returns ``pred_match`` [N] (index of the matched ground-truth box, -1 for a false positive, -2
    for a prediction below ``min_score`` or out of range) and ``gt_match`` [M] (index of the
    matching prediction, -1 for a miss, -2 for a box out of range).
    """
    boxes, gt_boxes = np.asarray(boxes, np.float64).reshape(-1, 7), np.asarray(gt_boxes, np.float64).reshape(-1, 7)
    scores, classes, gt_classes = np.asarray(scores).reshape(-1), np.asarray(classes), np.asarray(gt_classes)
    pred_match = np.full(len(boxes), -2, np.int64)
    gt_match = np.where(_in_range(gt_boxes, max_range), -1, -2).astype(np.int64)
    live = np.flatnonzero((scores >= min_score) & _in_range(boxes, max_range))
    iou = bev_iou(boxes[live], gt_boxes)  # [K, M]
    for k in np.argsort(-scores[live], kind="stable"):
        i = live[k]
        ok = (gt_match == -1) & (gt_classes == classes[i]) & (iou[k] >= threshold)
        if ok.any():
            j = int(np.argmax(np.where(ok, iou[k], -np.inf)))
            pred_match[i], gt_match[j] = j, i
        else:
            pred_match[i] = -1
    return {"pred_match": pred_match, "gt_match": gt_match}
