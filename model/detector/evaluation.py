"""Evaluating a trained decoder: the paper's two APs, precision-recall curves, the smearing
measure and the coverage of the reference points (docs/metrics.md defines all four).
"""

from __future__ import annotations

import numpy as np
import torch
from tqdm import tqdm

from model.classes import CLASS_NAMES
from model.data.log import Log
from model.detector.interface import Detector, camera_tensors, run_on_frame
from model.detector.metrics3d import MAX_RANGE
from model.detector.scoring import Scoring
from model.detector.trace import FROM_RAY, QueryOrigins
from model.geometry import bev_polygons

#: Predictions kept per frame (best scores over queries and classes, as DETR3D does).
MAX_PREDICTIONS = 100
#: Post-processing: greedy BEV non-maximum suppression by centre distance. A (query, class) pair
#: is dropped when a better-scoring pair of its class has its centre within this many metres
#: (VEHICLE, HUMAN). Queries of several rays through one object (one ray per camera that sees it,
#: several steps per ray) can all converge on it; the decoder alone leaves some of those
#: duplicates confident. The radii are below the closest two objects of a class stand (two parked
#: cars side by side, two people shoulder to shoulder) and were chosen on the validation preset
#: (docs/metrics.md).
NMS_RADIUS = (2.0, 0.7)
#: Post-processing, before the suppression: along one 2D detection's ray (the queries of the
#: location priors, one ray per detection), every query but the best-scoring one of each class
#: has its score multiplied by this factor. One 2D box shows one object, so the others on its ray
#: are most likely the same object at a wrong depth (the smearing the BEV suppression cannot
#: reach: they lie metres apart). Chosen on the validation preset (docs/metrics.md).
RAY_RESCORE = 0.7
#: How many of the best pairs suppression looks at before it keeps MAX_PREDICTIONS.
NMS_CANDIDATES = 400
#: Score above which a prediction is "confident" for the smearing measure.
SMEAR_SCORE = 0.3
#: A confident prediction smears when it lies within this bearing of a true object, seen from a
#: camera, but farther than SMEAR_DISTANCE from every true object of its class.
SMEAR_BEARING = np.deg2rad(2.0)
SMEAR_DISTANCE = 4.0


def postprocess(
    logits: torch.Tensor,
    boxes: torch.Tensor,
    origins: QueryOrigins | None,
    k: int = MAX_PREDICTIONS,
    nms: bool = True,
) -> dict[str, np.ndarray]:
    """The ``k`` best (query, class) pairs of the last block (``logits`` [Q, C], ``boxes`` [Q, 7],
    the queries' ``origins``) after duplicate suppression (``nms``): see :func:`top_predictions`."""
    return top_predictions(torch.sigmoid(logits), boxes, origins, k, nms)


def top_predictions(
    scores: torch.Tensor,
    boxes: torch.Tensor,
    origins: QueryOrigins | None,
    k: int = MAX_PREDICTIONS,
    nms: bool = True,
) -> dict[str, np.ndarray]:
    """The ``k`` best (query, class) pairs by sigmoid score (``scores`` [Q, C], ``boxes`` [Q, 7]).
    With ``nms``, the scores are first rescored along each ray (:func:`rescore_rays`, from the
    queries' ``origins``; None: no ray queries), then :data:`NMS_RADIUS` suppression runs among
    the best :data:`NMS_CANDIDATES`. Returns ``boxes`` [k, 7], ``scores`` [k], ``classes`` [k],
    ``queries`` [k] (index of the query each came from), in order of decreasing score."""
    scores = scores.detach()
    if nms and origins is not None:
        scores = rescore_rays(scores, origins)
    flat = scores.flatten()  # (q * c,)
    top, idx = flat.topk(min(max(k, NMS_CANDIDATES) if nms else k, len(flat)))
    num_classes = scores.shape[1]
    query, classes = (idx // num_classes).numpy(), (idx % num_classes).numpy()
    picked = boxes.detach()[query].numpy().astype(np.float64)
    keep = suppress_duplicates(picked[:, :2], classes, NMS_RADIUS)[:k] if nms else np.arange(len(query))
    return {"boxes": picked[keep], "scores": top.numpy()[keep], "classes": classes[keep], "queries": query[keep]}


def rescore_rays(scores: torch.Tensor, origins: QueryOrigins, factor: float = RAY_RESCORE) -> torch.Tensor:
    """``scores`` [Q, C] with every ray query's score times ``factor`` where another query of the
    same ray (the same camera and 2D detection in ``origins``) scores higher for that class; the
    best of each ray and every query not from a ray keep theirs."""
    ray = (origins.kind == FROM_RAY).to(scores.device)
    if factor == 1.0 or not bool(ray.any()):
        return scores
    camera, detection = origins.camera.to(scores.device)[ray], origins.detection.to(scores.device)[ray]
    _, group = torch.unique(camera * (int(detection.max()) + 1) + detection, return_inverse=True)  # (r,)
    s = scores[ray]  # (r, c)
    best = torch.full((int(group.max()) + 1, s.shape[1]), -torch.inf, dtype=s.dtype, device=s.device)
    best = best.scatter_reduce(0, group[:, None].expand_as(s), s, reduce="amax")
    out = scores.clone()
    out[ray] = torch.where(s < best[group], s * factor, s)
    return out


def suppress_duplicates(centres: np.ndarray, classes: np.ndarray, radius: tuple[float, ...]) -> np.ndarray:
    """Indices of the predictions greedy BEV suppression keeps, in their order: ``centres`` [N, 2]
    (x, y metres) and ``classes`` [N] sorted by decreasing score; one goes when a kept one of its
    class lies within ``radius[class]`` metres of it (classes beyond ``radius`` are all kept)."""
    centres, classes = np.asarray(centres, np.float64).reshape(-1, 2), np.asarray(classes).reshape(-1)
    dropped = np.zeros(len(centres), bool)
    for c in np.unique(classes):
        idx = np.flatnonzero(classes == c)  # still in score order
        p = centres[idx]
        d2 = np.square(p[:, None, 0] - p[None, :, 0]) + np.square(p[:, None, 1] - p[None, :, 1])
        r = radius[int(c)] if 0 <= int(c) < len(radius) else 0.0  # a class without a radius: kept
        close = np.triu(d2 < r**2, 1)  # i suppresses only the worse j > i
        gone = np.zeros(len(idx), bool)
        for i in np.flatnonzero(close.any(axis=1)):  # most have no close neighbour
            if not gone[i]:
                gone |= close[i]
        dropped[idx] = gone
    return np.flatnonzero(~dropped)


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


def coverage_distances(reference: np.ndarray, gt_boxes: np.ndarray) -> np.ndarray:
    """BEV distance ``[M]`` (metres) from each true object to its nearest reference point [Q, 3]."""
    if not len(gt_boxes):
        return np.zeros(0)
    if not len(reference):
        return np.full(len(gt_boxes), np.inf)
    d = np.hypot(gt_boxes[:, None, 0] - reference[None, :, 0], gt_boxes[:, None, 1] - reference[None, :, 1])
    return d.min(axis=1)


def _finite(value) -> float | None:
    """A figure for JSON: NaN (a class without ground truth in that band) as None."""
    return float(value) if np.isfinite(value) else None


def evaluate_detector(model: Detector, logs: list[Log], priors_of, progress: bool = False, on_trace=None) -> dict:
    """Figures of a decoder on every frame of ``logs``; ``priors_of(frame)`` gives its priors.
    ``on_trace(frame, trace)``, when given, receives each frame's full :class:`DecoderTrace`
    (sampling locations and weights too)."""
    scoring, dumps = Scoring(), []
    smeared = confident = 0
    smeared_queries = queries = 0
    coverage = {name: [] for name in CLASS_NAMES}
    frames = [fr for log in logs for fr in log.frames]
    cams_of: dict[int, dict] = {}
    for frame in tqdm(frames, unit="frame", desc="eval", disable=not progress, leave=False):
        if id(frame.rig) not in cams_of:
            cams_of[id(frame.rig)] = camera_tensors(frame.rig)
        cams = cams_of[id(frame.rig)]
        outputs, trace = run_on_frame(model, frame, priors_of(frame), trace="full" if on_trace else True, cameras=cams)
        if on_trace:
            on_trace(frame, trace)
        pred = postprocess(outputs[-1]["logits"], outputs[-1]["boxes"], trace.origins)
        truth = scoring.add(frame, (pred["boxes"], pred["scores"], pred["classes"]))
        gt_boxes, gt_classes = truth.boxes, truth.classes
        centres = cams["T_ego_cam"][:, :3, 3].numpy()
        s, c = smearing_count(pred, gt_boxes, gt_classes, centres)
        smeared, confident = smeared + s, confident + c
        smear = smearing_queries(outputs[-1]["boxes"][:, :3].numpy(), gt_boxes, centres)
        smeared_queries, queries = smeared_queries + int(smear.sum()), queries + len(smear)
        near = np.hypot(gt_boxes[:, 0], gt_boxes[:, 1]) <= MAX_RANGE
        dist = coverage_distances(trace.initial_reference.numpy(), gt_boxes[near])
        for cls, d in zip(gt_classes[near], dist):
            coverage[CLASS_NAMES[int(cls)]].append(float(d))
        dumps.append(
            {
                "log": frame.log_dir.name,
                "frame": frame.index,
                "predictions": {k: v.tolist() for k, v in pred.items() if k != "queries"},
                "ground_truth": {"boxes": gt_boxes.tolist(), "classes": gt_classes.tolist()},
            }
        )
    num_gt = sum(int((np.hypot(t.boxes[:, 0], t.boxes[:, 1]) <= MAX_RANGE).sum()) for t in scoring.truths)
    aps = scoring.aps()
    ap_iou, ap_dist = aps["ap_bev_iou_0.1"], aps["ap_centre_4m"]
    return {
        "frames": len(frames),
        "ap_bev_iou_0.1": {n: float(ap_iou["ap"][c]) for c, n in enumerate(CLASS_NAMES)},
        "ap_centre_4m": {n: float(ap_dist["ap"][c]) for c, n in enumerate(CLASS_NAMES)},
        "ap_nuscenes": {n: float(v) for n, v in zip(CLASS_NAMES, aps["ap_nuscenes"]["ap"])},
        # each kind of error's dAP at BEV IoU 0.1, by distance band (model/detector/error_breakdown.py)
        "error_breakdown": {
            split: {k: {n: _finite(v[c]) for c, n in enumerate(CLASS_NAMES)} for k, v in by_kind.items()}
            for split, by_kind in scoring.breakdown().items()
        },
        "pr_bev_iou_0.1": {
            n: {"recall": ap_iou["recall"][c].tolist(), "precision": ap_iou["precision"][c].tolist()}
            for c, n in enumerate(CLASS_NAMES)
        },
        "smearing": {
            "smeared": smeared,
            "confident": confident,
            "per_object": smeared / max(num_gt, 1),
        },
        "smearing_queries": {
            "smeared": smeared_queries,
            "queries": queries,
            "per_object": smeared_queries / max(num_gt, 1),
            "fraction": smeared_queries / max(queries, 1),
        },
        "coverage_m": {
            n: {
                "median": float(np.median(v)) if v else float("nan"),
                "within_2m": float(np.mean(np.array(v) <= 2.0)) if v else float("nan"),
                "within_4m": float(np.mean(np.array(v) <= 4.0)) if v else float("nan"),
            }
            for n, v in coverage.items()
        },
        "predictions": dumps,
    }
