"""What went wrong on one frame, object by object and prediction by prediction: the rows of the
failure index (docs/failures.md). Pure: a frame, its truth and a detector's predictions in,
columns of numpy arrays out.

Objects are the frame's truth (:func:`model.detector.truth.frame_truth`, the boxes some camera
sees) within 50 m. An object is *found* at BEV IoU 0.1 when the AP's greedy matching
(:func:`model.detector.metrics3d.frame_outcomes`, every prediction, best score first) gives it a
prediction, and at 4 m when the same matching by centre distance does. Its error along and across
its camera ray is that of the nearest prediction of its class: the offset of the prediction's BEV
centre from the object's, split into the part along the ray from the camera that sees it best (the
one whose 2D box of it is largest; the ego origin without 2D boxes) and the part across it.

Predictions are the detector's kept pairs. A prediction that matches no object is a false
positive of one kind, in TIDE's order of explanations (Bolya et al. 2020), as BEV and our 0.1
IoU have them:

- ``duplicate``: BEV IoU >= 0.1 with an object of its class that a better prediction found;
- ``class``: BEV IoU >= 0.1 with an object of another class;
- ``localisation``: an object of its class within 4 m of its centre, at IoU under 0.1;
- ``background``: none of these.
"""

from __future__ import annotations

import numpy as np

from model.detector.metrics3d import BEV_IOU_THRESHOLD, MAX_RANGE, bev_iou, centre_distance, frame_outcomes
from model.detector.smearing import smearing_queries
from model.detector.truth import FrameTruth, Predictions, seen_by_a_camera
from model.geometry import pixel_rays

#: Upper edges of the distance bands (metres, BEV from the ego origin) the index names.
BAND_EDGES = (20.0, 30.0, 40.0, 50.0)
BANDS = ("0-20", "20-30", "30-40", "40-50")
#: The centre distance of the 4 m AP, and of a localisation error.
NEAR_M = 4.0
FP_KINDS = ("duplicate", "class", "localisation", "background")
#: The kind of failure of a missed object, beside the false positives' kinds.
MISSED = "missed"
#: Query origins (model.detector.trace FROM_*), as the index spells them.
ORIGIN_NAMES = ("learned", "ray", "lidar", "pixel")


def band_of(distance: np.ndarray) -> np.ndarray:
    """The index into :data:`BANDS` of each BEV distance ``[N]`` (metres; past 50 m the last)."""
    return np.minimum(np.searchsorted(BAND_EDGES, distance, side="left"), len(BANDS) - 1)


def _greedy_by_distance(pred: Predictions, truth: FrameTruth) -> np.ndarray:
    """``gt_match`` ``[M]`` of the 4 m AP's matching (best score first, same class, nearest free
    centre within 4 m; -1 unmatched)."""
    boxes, scores, classes = (np.asarray(x) for x in pred)
    gt_match = np.full(len(truth.boxes), -1, np.int64)
    if not len(boxes) or not len(truth.boxes):
        return gt_match
    dist = centre_distance(boxes.reshape(-1, 7), truth.boxes)
    for i in np.argsort(-scores, kind="stable"):
        ok = (gt_match == -1) & (truth.classes == classes[i]) & (dist[i] <= NEAR_M)
        if ok.any():
            gt_match[int(np.argmin(np.where(ok, dist[i], np.inf)))] = i
    return gt_match


def object_rays(frame, truth: FrameTruth) -> tuple[np.ndarray, list[str]]:
    """Per object: the BEV origin ``[M, 2]`` of the ray it is seen along (the centre of the camera
    whose 2D box of it is largest, else the ego origin) and the names of the cameras with a 2D box
    of it, comma-separated."""
    origins = np.zeros((len(truth.boxes), 2))
    cameras = [""] * len(truth.boxes)
    seen = np.flatnonzero(seen_by_a_camera(frame))  # truth rows -> frame rows (frame_truth's order)
    track_of_row = frame.track_ids[seen] if len(seen) == len(truth.boxes) else np.full(len(truth.boxes), -1)
    best = np.zeros(len(truth.boxes))
    for camera in frame.rig.cameras:
        planes = frame.boxes_2d.get(camera.name)
        if planes is None or not len(planes.track_ids):
            continue
        area = (planes.xyxy[:, 2] - planes.xyxy[:, 0]) * (planes.xyxy[:, 3] - planes.xyxy[:, 1])
        for track, a in zip(planes.track_ids, area):
            for j in np.flatnonzero(track_of_row == track):
                cameras[j] = f"{cameras[j]},{camera.name}" if cameras[j] else camera.name
                if a > best[j]:
                    best[j], origins[j] = a, camera.T_ego_cam[:2, 3]
    return origins, cameras


#: A ray passes near an object when it comes within the object's BEV half-diagonal plus this (m).
RAY_NEAR_M = 0.5


def prior_rays(frame, detections) -> np.ndarray:
    """The camera rays through the centroids of the 2D prior boxes ``detections`` (one
    :class:`model.priors.interface.Detections2D` per camera of the rig, as the decoder saw them),
    in BEV: ``[R, 4]`` (origin x, y; unit direction x, y)."""
    rays = []
    for camera, det in zip(frame.rig.cameras, detections):
        if not len(det):
            continue
        b = np.asarray(det.boxes, np.float64).reshape(-1, 4)
        centroids = np.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2], 1)
        origin, direction = pixel_rays(centroids, camera.K, camera.T_ego_cam)
        d = direction[:, :2] / np.maximum(np.linalg.norm(direction[:, :2], axis=1, keepdims=True), 1e-9)
        rays.append(np.concatenate([np.broadcast_to(origin[:2], d.shape), d], 1))
    return np.concatenate(rays) if rays else np.zeros((0, 4))


def ray_distances(boxes: np.ndarray, rays: np.ndarray | None) -> np.ndarray:
    """Per box ``[M, 7]``: the BEV distance from its centre to the nearest of ``rays`` ``[R, 4]``
    that points towards it (NaN without rays: a detector without priors, or a results file)."""
    if rays is None or not len(boxes):
        return np.full(len(boxes), np.nan)
    if not len(rays):
        return np.full(len(boxes), np.inf)
    offset = boxes[:, None, :2] - rays[None, :, :2]  # [M, R, 2]
    along = (offset * rays[None, :, 2:]).sum(-1)
    across = np.abs(offset[..., 0] * rays[None, :, 3] - offset[..., 1] * rays[None, :, 2])
    return np.where(along > 0, across, np.inf).min(1)


def frame_failures(
    frame, truth: FrameTruth, pred: Predictions, queries=None, origins=None, rays=None
) -> tuple[dict, dict]:
    """The object rows and the prediction rows of one frame (column name -> array, docs/failures.md).

    ``pred``: the kept predictions (boxes ``[N, 7]``, scores ``[N]``, classes ``[N]``);
    ``queries`` ``[N]`` the query of each (or None, a results file's); ``origins`` the decoder's
    :class:`QueryOrigins` (or None); ``rays`` the location priors' rays (:func:`prior_rays`; None:
    none to speak of)."""
    boxes, scores, classes = (np.asarray(x) for x in pred)
    boxes = boxes.reshape(-1, 7).astype(np.float64)
    scores, classes = scores.reshape(-1).astype(np.float64), classes.reshape(-1).astype(np.int64)
    gt, gt_cls = truth.boxes.astype(np.float64), truth.classes.astype(np.int64)
    outcome = frame_outcomes(boxes, scores, classes, gt, gt_cls, min_score=0.0)
    near4 = _greedy_by_distance((boxes, scores, classes), truth)
    iou = bev_iou(boxes, gt) if len(boxes) and len(gt) else np.zeros((len(boxes), len(gt)))
    dist = centre_distance(boxes, gt) if len(boxes) and len(gt) else np.zeros((len(boxes), len(gt)))
    same = classes[:, None] == gt_cls[None, :]  # [N, M]

    # --- objects ---
    gt_range = np.hypot(gt[:, 0], gt[:, 1])
    in_range = gt_range <= MAX_RANGE
    ray_origin, cameras = object_rays(frame, truth)
    d_same = np.where(same, dist, np.inf)  # [N, M]
    nearest = d_same.argmin(0) if len(boxes) else np.zeros(len(gt), np.int64)
    has_near = np.isfinite(d_same.min(0)) if len(boxes) else np.zeros(len(gt), bool)
    along = np.full(len(gt), np.nan)
    across = np.full(len(gt), np.nan)
    size_err = np.full(len(gt), np.nan)
    yaw_err = np.full(len(gt), np.nan)
    for j in np.flatnonzero(has_near):
        b = boxes[nearest[j]]
        ray = gt[j, :2] - ray_origin[j]
        u = ray / max(np.linalg.norm(ray), 1e-9)
        offset = b[:2] - gt[j, :2]
        along[j] = float(offset @ u)  # > 0: placed beyond the object, seen from its camera
        across[j] = float(abs(offset[0] * u[1] - offset[1] * u[0]))
        size_err[j] = float(np.abs(b[3:6] - gt[j, 3:6]).mean())
        yaw_err[j] = float(abs((b[6] - gt[j, 6] + np.pi) % (2 * np.pi) - np.pi))
    near_scores = np.where(same & (dist <= NEAR_M), scores[:, None], -np.inf)  # [N, M]
    best_near = near_scores.max(0) if len(boxes) else np.full(len(gt), -np.inf)
    matched = outcome["gt_match"]
    seen = np.flatnonzero(seen_by_a_camera(frame))  # truth rows -> frame rows
    same_rows = len(seen) == len(gt)
    ray_distance = ray_distances(gt, rays)
    objects = {
        "row": np.arange(len(gt), dtype=np.int64),
        "class": gt_cls,
        "distance": gt_range,
        "band": band_of(gt_range),
        "in_range": in_range,
        "visibility": np.asarray(frame.visibility, np.float64)[seen] if same_rows else np.full(len(gt), np.nan),
        "lidar_points": np.asarray(frame.lidar_points, np.int64)[seen] if same_rows else np.full(len(gt), -1),
        "cameras": np.array(cameras, dtype=object),
        "ray_distance_m": ray_distance,
        "ray_near": ray_distance <= 0.5 * np.hypot(gt[:, 3], gt[:, 4]) + RAY_NEAR_M,
        "found_iou": matched >= 0,
        "found_4m": near4 >= 0,
        "prediction": matched,  # -1: missed at IoU 0.1
        "prediction_score": np.where(matched >= 0, scores[np.maximum(matched, 0)] if len(scores) else np.nan, np.nan),
        "query": _query_of(matched, queries),
        "nearest_prediction": np.where(has_near, nearest, -1),  # the nearest box of its class (-1: none)
        "nearest_query": _query_of(np.where(has_near, nearest, -1), queries),
        "nearest_distance": np.where(has_near, d_same.min(0) if len(boxes) else np.nan, np.nan),
        "error_along_m": along,
        "error_across_m": across,
        "size_error_m": size_err,
        "yaw_error_rad": yaw_err,
        "best_score_4m": np.where(np.isfinite(best_near), best_near, 0.0)
        if best_near is not None
        else np.zeros(len(gt)),
    }

    # --- predictions ---
    tp = outcome["pred_match"] >= 0
    kind = np.full(len(boxes), "", dtype=object)
    taken = matched >= 0
    for i in np.flatnonzero(~tp):
        if (same[i] & (iou[i] >= BEV_IOU_THRESHOLD) & taken).any():
            kind[i] = "duplicate"
        elif (~same[i] & (iou[i] >= BEV_IOU_THRESHOLD)).any():
            kind[i] = "class"
        elif (same[i] & (dist[i] <= NEAR_M)).any():
            kind[i] = "localisation"
        else:
            kind[i] = "background"
    centres = boxes[:, :3]
    cams = np.stack([c.T_ego_cam[:3, 3] for c in frame.rig.cameras]) if frame.rig.cameras else np.zeros((0, 3))
    smeared = smearing_queries(centres, gt, cams) if len(boxes) else np.zeros(0, bool)
    origin_kind, origin_camera, origin_step = _origins(queries, origins, frame.rig.camera_names, len(boxes))
    pred_range = np.hypot(boxes[:, 0], boxes[:, 1])
    predictions = {
        "row": np.arange(len(boxes), dtype=np.int64),
        "class": classes,
        "score": scores,
        "distance": pred_range,
        "band": band_of(pred_range),
        "in_range": pred_range <= MAX_RANGE,
        "tp": tp,
        "object": outcome["pred_match"],  # the truth row it found; -1 a false positive; -2 beyond 50 m
        "fp_kind": kind,
        "query": queries.astype(np.int64) if queries is not None else np.full(len(boxes), -1, np.int64),
        "origin": origin_kind,
        "origin_camera": origin_camera,
        "origin_step": origin_step,
        "smeared": smeared,
    }
    return objects, predictions


def _query_of(index: np.ndarray, queries) -> np.ndarray:
    if queries is None or not len(queries):
        return np.full(len(index), -1, np.int64)
    queries = np.asarray(queries, np.int64)
    return np.where(index >= 0, queries[np.maximum(index, 0)], -1)


def _origins(queries, origins, camera_names, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each prediction's query origin: its kind's name, its camera's name, its step along the ray
    ("" and -1 where there is none, and all of them for a detector without queries)."""
    kind = np.full(n, "", dtype=object)
    camera = np.full(n, "", dtype=object)
    step = np.full(n, -1, np.int64)
    if queries is None or origins is None:
        return kind, camera, step
    q = np.asarray(queries, np.int64)
    k = origins.kind.numpy()[q]
    kind[:] = [ORIGIN_NAMES[int(v)] if 0 <= v < len(ORIGIN_NAMES) else "" for v in k]
    cam = origins.camera.numpy()[q]
    camera[:] = [camera_names[int(c)] if 0 <= c < len(camera_names) else "" for c in cam]
    step[:] = origins.step.numpy()[q]
    return kind, camera, step
