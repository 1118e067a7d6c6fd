"""Where a decoder's localisation error lies: along the camera ray (depth) or across it, by
distance band, and how it changes from one decoder block to the next.

For every true object within ``MAX_RANGE`` that some camera sees, the query that finds it is the
confident query (score of the object's class at least ``FOUND_SCORE`` in the last block) whose
predicted centre lies nearest to it in BEV; an object with no confident query within
``FOUND_DISTANCE`` is not found. The error of that query's centre at every block, and of its
initial reference point, is split in BEV against the ray from the camera that looks most
directly at the object: ``along`` is the signed part along the ray (positive: too far), ``across``
the part across it.

Crowding asks why an object that is well placed can still score low: the queries of its class
whose last-block centre lies within ``CROWD_RADIUS`` of it with a score of at least
``CROWD_SCORE`` are counted, and the best score among all queries within that radius is kept. The
set loss makes one query of each object positive and every other one negative, so where several
queries converge on one object (location priors give it one ray from every camera that sees it,
and twelve queries along each) the decoder learns to score all of them lower.

The objects, their truth and the APs per distance band come from the one evaluation
(:func:`model.detector.evaluation.evaluate_frames`). AP per band
(:func:`model.detector.evaluation.band_aps`) is the paper's AP at BEV IoU 0.1 on the objects of one
band: ground truth within ``BAND_MARGIN`` of the band's edges is ignored (a prediction matched to
it counts neither way), predictions more than ``BAND_MARGIN`` outside the band are left out. A
variant can win every band and still lose the AP over all distances, when its scores rank the
objects of one band below the false positives of another.
"""

from __future__ import annotations

import numpy as np
import torch
from tqdm import tqdm

from model.classes import CLASS_NAMES
from model.data.log import Log
from model.detector.evaluation import FrameEvaluation, detector_predictions, evaluate_frames
from model.detector.interface import Detector
from model.detector.metrics3d import MAX_RANGE

#: Distance bands (BEV metres from the ego origin) of the tables.
DISTANCE_BANDS: tuple[tuple[float, float], ...] = ((0.0, 10.0), (10.0, 20.0), (20.0, 30.0), (30.0, 50.0))
#: A query is confident in a class at this sigmoid score (as the smearing measure's confident).
FOUND_SCORE = 0.3
#: An object is found when a confident query of its class predicts a centre this close (metres).
FOUND_DISTANCE = 4.0
#: Crowding counts the queries of an object's class within this BEV distance (metres) of it...
CROWD_RADIUS = 2.0
#: ...that score at least this in its class.
CROWD_SCORE = 0.05
#: AP per band ignores the ground truth this close (metres) outside a band's edges.
BAND_MARGIN = 1.0


def viewing_rays(centres: np.ndarray, cam_centres: np.ndarray, cam_axes: np.ndarray) -> np.ndarray:
    """Unit BEV directions ``[M, 2]`` from the camera that looks most directly at each of the
    BEV points ``centres`` [M, 2]; ``cam_centres`` [N_cam, 2] and ``cam_axes`` [N_cam, 2] (optical
    axes in BEV, unit)."""
    d = centres[:, None, :] - cam_centres[None, :, :]  # (m, n, 2)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True).clip(1e-9)
    best = np.einsum("mnk,nk->mn", d, cam_axes).argmax(axis=1)  # (m,)
    return d[np.arange(len(centres)), best]


def split_error(pred: np.ndarray, truth: np.ndarray, ray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(along, across)`` metres of BEV errors ``pred - truth`` (``[..., 2]``) against unit rays
    ``[..., 2]``: ``along`` signed (positive: farther than the object), ``across`` unsigned."""
    e = pred - truth
    along = (e * ray).sum(-1)
    across = np.abs(e[..., 0] * ray[..., 1] - e[..., 1] * ray[..., 0])
    return along, across


def frame_errors(outputs: list[dict], initial: np.ndarray, gt_boxes: np.ndarray, gt_classes: np.ndarray, cams: dict):
    """Per true object ``[M]`` of one frame: whether it was found, and the along / across errors
    ``[M, 1 + L]`` of the finding query's initial reference point and of its centre after each of
    the L blocks (NaN where not found). ``outputs`` as the decoder returns them for one frame,
    ``initial`` [Q, 3] the initial reference points."""
    m, n_layers = len(gt_boxes), len(outputs)
    along, across = np.full((m, 1 + n_layers), np.nan), np.full((m, 1 + n_layers), np.nan)
    found = np.zeros(m, dtype=bool)
    if not m or not len(initial):
        return found, along, across
    scores = torch.sigmoid(outputs[-1]["logits"]).numpy()  # (q, c)
    centres = np.stack([initial[:, :2]] + [o["boxes"][:, :2].numpy() for o in outputs])  # (1 + l, q, 2)
    T = cams["T_ego_cam"].numpy()
    rays = viewing_rays(gt_boxes[:, :2], T[:, :2, 3], _unit(T[:, :2, 2]))  # (m, 2)
    for k in range(m):
        confident = scores[:, int(gt_classes[k])] >= FOUND_SCORE
        if not confident.any():
            continue
        dist = np.linalg.norm(centres[-1] - gt_boxes[k, :2], axis=1)
        dist[~confident] = np.inf
        q = int(dist.argmin())
        if dist[q] > FOUND_DISTANCE:
            continue
        found[k] = True
        along[k], across[k] = split_error(centres[:, q], gt_boxes[k, :2], rays[k])
    return found, along, across


def frame_crowding(outputs: list[dict], gt_boxes: np.ndarray, gt_classes: np.ndarray):
    """Per true object ``[M]`` of one frame: ``crowd``, the number of queries of its class whose
    last-block centre lies within CROWD_RADIUS of it and scores at least CROWD_SCORE, and
    ``best``, the best score of its class among all queries within CROWD_RADIUS (0 with none)."""
    m = len(gt_boxes)
    crowd, best = np.zeros(m, dtype=np.int64), np.zeros(m)
    if not m or not len(outputs[-1]["boxes"]):
        return crowd, best
    scores = torch.sigmoid(outputs[-1]["logits"]).numpy()  # (q, c)
    centres = outputs[-1]["boxes"][:, :2].numpy()
    near = np.linalg.norm(centres[:, None, :] - gt_boxes[None, :, :2], axis=-1) <= CROWD_RADIUS  # (q, m)
    mine = scores[:, gt_classes.astype(np.int64)]  # (q, m): each query's score in each object's class
    crowd = (near & (mine >= CROWD_SCORE)).sum(axis=0)
    best = np.where(near, mine, 0.0).max(axis=0)
    return crowd, best


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True).clip(1e-9)


def localisation_errors(model: Detector, logs: list[Log], priors_of, progress: bool = False) -> dict:
    """Along- and across-ray errors of a decoder over every frame of ``logs``.

    Returns ``records``: per true object within ``MAX_RANGE`` (the evaluation's truth) its class
    id, BEV distance (m), whether it was found, and ``along`` / ``across`` ``[1 + L]`` (initial
    reference point, then each block); and the summary of :func:`summarise`, with each band's AP.
    """
    records = []

    def on_frame(scored: dict[str, FrameEvaluation]) -> None:
        found = scored["decoder"]
        run = found.predictions.run
        boxes, classes = found.truth.boxes, found.truth.classes
        near = np.hypot(boxes[:, 0], boxes[:, 1]) <= MAX_RANGE
        boxes, classes = boxes[near], classes[near]
        hit, along, across = frame_errors(run.outputs, run.trace.initial_reference.numpy(), boxes, classes, run.cameras)
        crowd, best = frame_crowding(run.outputs, boxes, classes)
        for k in range(len(boxes)):
            records.append(
                {
                    "class": int(classes[k]),
                    "distance": float(np.hypot(*boxes[k, :2])),
                    "found": bool(hit[k]),
                    "along": along[k],
                    "across": across[k],
                    "crowd": int(crowd[k]),
                    "best_score": float(best[k]),
                }
            )

    frames = [fr for log in logs for fr in log.frames]
    with tqdm(total=len(frames), desc="diagnose", disable=not progress, leave=False) as bar:
        evaluation = evaluate_frames(
            frames, {"decoder": detector_predictions(model, priors_of)}, on_frame, lambda done, total: bar.update()
        )
    summary = summarise(records, model.num_layers)
    for band, aps in enumerate(evaluation["decoder"].band_aps(DISTANCE_BANDS, BAND_MARGIN)):
        for c, name in enumerate(CLASS_NAMES):
            summary[name]["bands"][band]["ap"] = float(aps[c])
    return {"records": records, "summary": summary}


def summarise(records: list[dict], num_layers: int) -> dict:
    """Per class: per distance band the number of objects, the fraction found, the median |along|
    and across error (m) of the last block, and (for records that have them) the mean crowd and
    median best score of :func:`frame_crowding`; per layer (initial reference, blocks 1..L) the
    median |along| and across over all found objects."""
    out = {}
    for c, name in enumerate(CLASS_NAMES):
        mine = [r for r in records if r["class"] == c]
        bands = []
        for lo, hi in DISTANCE_BANDS:
            band = [r for r in mine if lo <= r["distance"] < hi]
            got = [r for r in band if r["found"]]
            bands.append(
                {
                    "band": [lo, hi],
                    "objects": len(band),
                    "found": len(got) / len(band) if band else float("nan"),
                    "along_m": _median([abs(r["along"][-1]) for r in got]),
                    "across_m": _median([r["across"][-1] for r in got]),
                    "crowd": _mean([r["crowd"] for r in band if "crowd" in r]),
                    "best_score": _median([r["best_score"] for r in band if "best_score" in r]),
                }
            )
        got = [r for r in mine if r["found"]]
        layers = [
            {
                "layer": layer,
                "along_m": _median([abs(r["along"][layer]) for r in got]),
                "across_m": _median([r["across"][layer] for r in got]),
            }
            for layer in range(num_layers + 1)
        ]
        out[name] = {"bands": bands, "layers": layers}
    return out


def _median(values: list[float]) -> float:
    return float(np.median(values)) if values else float("nan")


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else float("nan")
