"""Post-processing of a detector's last block: the best (query, class) pairs of a frame after
rescoring along the rays of the location priors and BEV duplicate suppression (docs/metrics.md).

What the evaluation, the inspector and the exporters call a frame's predictions comes from here,
and training reads the suppression radii when its loss spares the queries they remove.
"""

from __future__ import annotations

import numpy as np
import torch

from model.detector.trace import FROM_RAY, QueryOrigins

#: Predictions kept per frame (best scores over queries and classes, as DETR3D does).
MAX_PREDICTIONS = 100
#: Greedy BEV non-maximum suppression by centre distance. A (query, class) pair
#: is dropped when a better-scoring pair of its class has its centre within this many metres
#: (VEHICLE, HUMAN). Queries of several rays through one object (one ray per camera that sees it,
#: several steps per ray) can all converge on it; the decoder alone leaves some of those
#: duplicates confident. The radii are below the closest two objects of a class stand (two parked
#: cars side by side, two people shoulder to shoulder) and were chosen on the validation preset
#: (docs/metrics.md).
NMS_RADIUS = (2.0, 0.7)
#: Before the suppression: along one 2D detection's ray (the queries of the
#: location priors, one ray per detection), every query but the best-scoring one of each class
#: has its score multiplied by this factor. One 2D box shows one object, so the others on its ray
#: are most likely the same object at a wrong depth (the smearing the BEV suppression cannot
#: reach: they lie metres apart). Chosen on the validation preset (docs/metrics.md).
RAY_RESCORE = 0.7
#: How many of the best pairs suppression looks at before it keeps MAX_PREDICTIONS.
NMS_CANDIDATES = 400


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
