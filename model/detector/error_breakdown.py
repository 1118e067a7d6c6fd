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

The breakdown is split by class and by distance band. A band's AP counts the objects whose BEV
centre distance lies in it, the true positives of those objects (matched as the AP over every
distance matches them, so a band never rematches a prediction to another object) and the false
positives whose own centre lies in it. It is computed in two steps, so that a build spread
over processes or machines gives the same figures as one: :func:`frame_ap_rows` turns one frame
into its matched predictions and object counts under each fix and split (the failure index's
``matches`` table), and :func:`breakdown_from_groups` turns those rows of every frame, ordered as
:func:`model.detector.metrics3d.ap_3d` orders them, into the APs.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from model.detector.failures import BANDS, FP_KINDS, NEAR_M, band_of, frame_failures
from model.detector.metrics3d import BEV_IOU_THRESHOLD, MAX_RANGE, bev_iou, centre_distance, frame_matches
from model.detector.truth import FrameTruth, Predictions
from model.priors.metrics2d import average_precision

KINDS = (*FP_KINDS, "miss")
#: The oracle's fixes: none (the AP itself), each kind alone, every kind at once.
FIXES = ("none", *KINDS, "all")
#: The splits of the breakdown: every distance, then each band.
SPLITS = ("all", *BANDS)
CLASSES = (0, 1)  # vehicle, human: the classes the APs score
#: The kinds as tables and charts show them, the costliest first in most runs.
SHOWN_KINDS = ("miss", "localisation", "background", "duplicate", "class")
#: Each band's middle (m): where a chart of the bands puts it.
BAND_MIDDLES = {"0-20": 10.0, "20-30": 25.0, "30-40": 35.0, "40-50": 45.0}


def _fixed(truth: FrameTruth, pred: Predictions, objects: dict, rows: dict, kinds: set[str], pairs=None) -> tuple:
    """One frame's predictions and truth with the errors of ``kinds`` fixed; ``objects`` and
    ``rows`` are the frame's :func:`frame_failures` rows of ``pred``; ``pairs`` the BEV IoU and
    centre distances ``[N, M]`` of its predictions and truth, where the caller has them."""
    boxes, scores, classes = (np.array(x, copy=True) for x in pred)
    boxes = boxes.reshape(-1, 7).astype(np.float64)
    scores, classes = scores.reshape(-1).astype(np.float64), classes.reshape(-1).astype(np.int64)
    gt, gt_cls = truth.boxes, truth.classes
    keep = np.ones(len(boxes), bool)
    found = np.asarray(objects["found_iou"], bool).copy()
    if len(boxes) and len(gt):
        iou, dist = pairs if pairs is not None else (bev_iou(boxes, gt), centre_distance(boxes, gt))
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


def frame_ap_rows(truth: FrameTruth, pred: Predictions, objects: dict, rows: dict) -> dict[str, np.ndarray]:
    """One frame's share of the breakdown: for each fix of :data:`FIXES`, split of :data:`SPLITS`
    and class, one row per prediction the AP at BEV IoU 0.1 scores (``score``, ``tp``; ``seq`` its
    place in the frame's best-first order) and one row of the objects it counts (``seq`` -1,
    ``num_gt``). ``objects``/``rows``: the frame's :func:`frame_failures` rows of ``pred``."""
    out = {k: [] for k in ("fix", "split", "class", "seq", "score", "tp", "num_gt")}

    def add(fix, split, c, seq, score, tp, num_gt):
        n = len(seq)
        for key, value in (("fix", fix), ("split", split), ("class", c)):
            out[key].append(np.full(n, value, dtype=object if key != "class" else np.int64))
        out["seq"].append(seq)
        out["score"].append(score)
        out["tp"].append(tp)
        out["num_gt"].append(num_gt)

    boxes, gt = np.asarray(pred[0], np.float64).reshape(-1, 7), truth.boxes
    pairs = (bev_iou(boxes, gt), centre_distance(boxes, gt)) if len(boxes) and len(gt) else None
    for fix in FIXES:  # each fix starts from the frame as it is
        kinds = set() if fix == "none" else set(KINDS) if fix == "all" else {fix}
        fixed_pred, fixed_gt = _fixed(truth, pred, objects, rows, kinds, pairs)
        matched = frame_matches(fixed_pred, fixed_gt, "iou", BEV_IOU_THRESHOLD, CLASSES, MAX_RANGE)
        for c, m in zip(CLASSES, matched):
            band, gt_band = band_of(m.distance), band_of(m.gt_distance)
            for split in SPLITS:
                p = np.ones(len(band), bool) if split == "all" else band == BANDS.index(split)
                num_gt = m.num_gt if split == "all" else int(np.count_nonzero(gt_band == BANDS.index(split)))
                k = int(p.sum())
                add(fix, split, c, np.flatnonzero(p), m.scores[p], np.asarray(m.tp, bool)[p], np.zeros(k, np.int64))
                add(fix, split, c, np.array([-1]), np.array([np.nan]), np.array([False]), np.array([num_gt]))
    return {k: np.concatenate(v) for k, v in out.items()}


def breakdown_from_groups(groups: Iterable[tuple[str, str, int, np.ndarray, int]]) -> dict:
    """The breakdown of ``groups``: (fix, split, class, the true-positive flags of every frame's
    predictions in the order :func:`model.detector.metrics3d.ap_3d` ranks them (score descending,
    ties in frame order, then by ``seq``), the count of objects). Returns ``{split: {"ap": [C],
    kind: [C] (its dAP), "all": [C]}}``, NaN for a class without objects."""
    ap = {}
    for fix, split, c, tp, num_gt in groups:
        tp = np.asarray(tp, bool)
        recall = np.cumsum(tp) / max(num_gt, 1)
        precision = np.cumsum(tp) / np.arange(1, len(tp) + 1)
        ap[(fix, split, int(c))] = average_precision(recall, precision) if num_gt else np.nan
    out = {}
    for split in SPLITS:
        base = np.array([ap.get(("none", split, c), np.nan) for c in CLASSES])
        out[split] = {"ap": base} | {
            fix: np.array([ap.get((fix, split, c), np.nan) for c in CLASSES]) - base for fix in FIXES[1:]
        }
    return out


def ordered_groups(rows: dict[str, np.ndarray], order: np.ndarray) -> list[tuple[str, str, int, np.ndarray, int]]:
    """:func:`breakdown_from_groups`' input from :func:`frame_ap_rows` rows of many frames
    concatenated, ``order`` [R] each row's frame's place in the evaluation (in memory; the failure
    index does the same in DuckDB)."""
    groups = []
    is_gt = rows["seq"] < 0
    key = np.array([f"{f}|{s}|{c}" for f, s, c in zip(rows["fix"], rows["split"], rows["class"])])
    for k in dict.fromkeys(key.tolist()):
        fix, split, c = k.split("|")
        mine = key == k
        p = mine & ~is_gt
        ranked = np.lexsort((rows["seq"][p], order[p], -rows["score"][p]))
        groups.append((fix, split, int(c), rows["tp"][p][ranked], int(rows["num_gt"][mine & is_gt].sum())))
    return groups


def delta_aps(frames: list[tuple[object, FrameTruth, Predictions]], split: str | None = "all") -> dict:
    """``ap`` [C] (vehicle, human: the AP at BEV IoU 0.1) and each kind's dAP [C] (:data:`KINDS`)
    over ``frames``, a list of ``(frame, truth, predictions)``; ``all``: the AP gained by fixing
    every kind at once. ``split`` a band of :data:`BANDS` for that band alone; None: every split,
    ``{split: ...}``."""
    parts = []
    for frame, truth, pred in frames:
        objects, rows = frame_failures(frame, truth, pred)
        parts.append(frame_ap_rows(truth, pred, objects, rows))
    out = breakdown_of(parts)
    return out if split is None else out[split]


def breakdown_of(matches: list[dict[str, np.ndarray]]) -> dict:
    """The breakdown ``{split: {"ap" or kind: [C]}}`` (:func:`breakdown_from_groups`) of frames'
    :func:`frame_ap_rows`, ``matches``, in the evaluation's order (NaN throughout without
    frames)."""
    if not matches:
        return {s: {k: np.full(len(CLASSES), np.nan) for k in ("ap", *FIXES[1:])} for s in SPLITS}
    rows = {key: np.concatenate([m[key] for m in matches]) for key in matches[0]}
    order = np.concatenate([np.full(len(m["seq"]), k) for k, m in enumerate(matches)])
    return breakdown_from_groups(ordered_groups(rows, order))


def _ap_of(tp: np.ndarray, num_gt: int) -> float:
    """The AP of true-positive flags [K] in rank order and ``num_gt`` objects (NaN: none)."""
    if num_gt <= 0:
        return float("nan")
    hits = np.cumsum(tp)
    return average_precision(hits / num_gt, hits / np.arange(1, len(tp) + 1))


def frame_ap_gains(none: dict[str, np.ndarray], fixed: dict[str, np.ndarray]) -> dict[int, float]:
    """Per frame, the AP gained when that frame's errors, every kind, are fixed and no other
    frame's: the AP of the ranking with the frame's rows under fix ``none`` replaced by its rows
    under fix ``all`` (and its objects counted as that fix counts them), minus the AP.

    ``none``/``fixed``: one class's :func:`frame_ap_rows` rows under the two fixes (split
    ``all``), the predictions' rows ranked as the AP ranks them: ``frame`` an int64 frame key in
    the evaluation's order, ``score``, ``seq``, ``tp``; and ``gt_frame``/``gt_count`` the frames'
    object counts. Each frame costs one pass over the ranking: about a millisecond per 100,000
    predictions."""
    neg, key, tp = -none["score"], none["frame"], np.asarray(none["tp"], bool)
    total = {k: 0 for k in np.unique(np.concatenate([none["gt_frame"], fixed["gt_frame"]]))}
    count_none, count_all = dict(total), dict(total)
    for k, n in zip(none["gt_frame"], none["gt_count"]):
        count_none[k] += int(n)
    for k, n in zip(fixed["gt_frame"], fixed["gt_count"]):
        count_all[k] += int(n)
    num_gt = sum(count_none.values())
    base = _ap_of(tp, num_gt)
    rows_of = _rows_by_frame(key)
    fixed_rows = _rows_by_frame(fixed["frame"])
    gains = {}
    for f in set(rows_of) | set(fixed_rows) | set(total):
        mine = rows_of.get(f, np.zeros(0, np.int64))
        theirs = fixed_rows.get(f, np.zeros(0, np.int64))
        same_rows = len(mine) == len(theirs) and bool(np.all(tp[mine])) and bool(np.all(fixed["tp"][theirs]))
        if same_rows and count_none.get(f, 0) == count_all.get(f, 0):
            gains[int(f)] = 0.0  # nothing to fix on this frame
            continue
        s = -fixed["score"][theirs]
        before = np.searchsorted(neg, s, "left")  # rows ranked above on score alone
        pos = before - np.searchsorted(neg[mine], s, "left")  # ... less this frame's own
        ties = np.searchsorted(neg, s, "right") - before
        for i in np.flatnonzero(ties):  # equal scores: the earlier frames rank first
            block = key[before[i] : before[i] + ties[i]]
            pos[i] += int(np.searchsorted(block, f, "left"))
        ranked = np.insert(np.delete(tp, mine), pos, np.asarray(fixed["tp"][theirs], bool))
        n = num_gt - count_none.get(f, 0) + count_all.get(f, 0)
        gains[int(f)] = _ap_of(ranked, n) - base
    return gains


def _rows_by_frame(key: np.ndarray) -> dict[int, np.ndarray]:
    """Frame key -> the rows of ``key`` [R] that hold it, in order."""
    order = np.argsort(key, kind="stable")
    values, starts = np.unique(key[order], return_index=True)
    return {int(v): rows for v, rows in zip(values, np.split(order, starts[1:]))}
