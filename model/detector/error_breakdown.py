"""How much AP each kind of error costs: TIDE's dAP (Bolya et al., *TIDE: A General Toolbox for
Identifying Object Detection Errors*, ECCV 2020) for the paper's AP at BEV IoU 0.1.

For each kind, the errors of that kind alone are fixed by an oracle and the AP computed again; the
kind's dAP is the AP gained. The fixes, as TIDE makes them, on the rows of
:func:`model.detector.failures.frame_failures`:

- ``localisation``: the false positive takes the box of the object of its class it is near (the
  nearest within 4 m); were that object found already, the prediction would be a duplicate, so it
  is dropped instead;
- ``class``: the false positive takes the class of the object it overlaps (IoU >= 0.1), dropped
  likewise when that object is found;
- ``duplicate``, ``background``: those false positives are dropped;
- ``miss``: the objects no prediction found and no false positive explains (none of its class within
  4 m, none of another class overlapping it) leave the ground truth.

The kinds are fixed one at a time, so their dAPs do not sum to ``1 - AP`` (TIDE: errors interact),
but fixing every kind at once does give an AP of 1 (tested). Each kind's dAP is >= 0.
"""

from __future__ import annotations

import numpy as np

from model.detector.failures import FP_KINDS, NEAR_M, frame_failures
from model.detector.metrics3d import BEV_IOU_THRESHOLD, ap_bev_iou, bev_iou, centre_distance
from model.detector.scoring import FrameTruth, Predictions

KINDS = (*FP_KINDS, "miss")


def _fixed(frame, truth: FrameTruth, pred: Predictions, kinds: set[str]) -> tuple[Predictions, tuple]:
    """One frame's predictions and truth with the errors of ``kinds`` fixed."""
    boxes, scores, classes = (np.array(x, copy=True) for x in pred)
    boxes = boxes.reshape(-1, 7).astype(np.float64)
    gt, gt_cls = truth.boxes, truth.classes
    objects, rows = frame_failures(frame, truth, (boxes, scores, classes))
    keep = np.ones(len(boxes), bool)
    found = objects["found_iou"].copy()
    if len(boxes) and len(gt):
        iou, dist = bev_iou(boxes, gt), centre_distance(boxes, gt)
    for i in np.argsort(-scores, kind="stable"):  # better predictions claim their object first
        kind = rows["fp_kind"][i]
        if kind not in kinds:
            continue
        if kind in ("duplicate", "background"):
            keep[i] = False
        elif kind == "localisation":
            j = int(np.argmin(np.where(gt_cls == classes[i], dist[i], np.inf)))
            if found[j]:
                keep[i] = False
            else:
                boxes[i], found[j] = gt[j], True
        elif kind == "class":
            j = int(np.argmax(np.where(gt_cls != classes[i], iou[i], -np.inf)))
            if found[j] or iou[i, j] < BEV_IOU_THRESHOLD:
                keep[i] = False
            else:
                classes[i], found[j] = gt_cls[j], True
    gt_keep = np.ones(len(gt), bool)
    if "miss" in kinds and len(gt):
        # A miss that a false positive left unfixed explains stays (that FP is its error).
        left = keep & np.isin(rows["fp_kind"], [k for k in ("localisation", "class") if k not in kinds])
        b, c = boxes[left], classes[left]
        explained = np.zeros(len(gt), bool)
        if len(b):
            explained = ((c[:, None] == gt_cls[None]) & (centre_distance(b, gt) <= NEAR_M)).any(0)
            explained |= ((c[:, None] != gt_cls[None]) & (bev_iou(b, gt) >= BEV_IOU_THRESHOLD)).any(0)
        gt_keep = found | explained
    return (boxes[keep], scores[keep], classes[keep]), (gt[gt_keep], gt_cls[gt_keep])


def delta_aps(frames: list[tuple[object, FrameTruth, Predictions]]) -> dict[str, np.ndarray]:
    """``ap`` [C] (vehicle, human: the AP at BEV IoU 0.1) and each kind's dAP [C] (:data:`KINDS`)
    over ``frames``, a list of ``(frame, truth, predictions)``; ``all``: the AP gained by fixing
    every kind at once."""
    preds = [p for _, _, p in frames]
    truths = [(t.boxes, t.classes) for _, t, _ in frames]
    base = ap_bev_iou(preds, truths)["ap"]
    out = {"ap": base}
    for kinds in [{k} for k in KINDS] + [set(KINDS)]:
        fixed = [_fixed(frame, truth, pred, kinds) for frame, truth, pred in frames]
        ap = ap_bev_iou([f[0] for f in fixed], [f[1] for f in fixed])["ap"]
        out["all" if len(kinds) > 1 else next(iter(kinds))] = ap - base
    return out
