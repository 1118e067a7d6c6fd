"""Scene builders for the decoder: pure functions from a :class:`DecoderTrace` (and the rig) to
drawable arrays in the ego frame (no viser here).

Reference points are coloured by where their query came from: each camera ray (camera + 2D box)
has its own colour, learned slots are grey, lidar points light cyan. Predicted boxes take their
class colour, faded towards grey as their score falls.
"""

from __future__ import annotations

import cv2
import numpy as np

from inspector.colours import FADED, LEARNED_COLOR, LIDAR_QUERY_COLOR, RAY_PALETTE
from inspector.scene import class_colors, object_segments
from model.detector.trace import FROM_LIDAR, FROM_RAY, DecoderTrace, QueryOrigins


def ray_ids(origins: QueryOrigins) -> np.ndarray:
    """One id ``[Q]`` per source ray (camera * 100000 + detection), -1 for queries not on a ray."""
    kind, camera, detection = origins.kind.numpy(), origins.camera.numpy(), origins.detection.numpy()
    on_ray = (kind == FROM_RAY) & (camera >= 0)
    return np.where(on_ray, camera * 100000 + detection, -1)


def ray_color(ray_id: np.ndarray) -> np.ndarray:
    """Palette colour ``[N, 3]`` of ray ids ``[N]`` (a ray keeps its colour across frames)."""
    ray_id = np.asarray(ray_id, dtype=np.int64)
    return RAY_PALETTE[(ray_id // 100000 * 7 + ray_id % 100000) % len(RAY_PALETTE)]


def query_colors(origins: QueryOrigins) -> np.ndarray:
    """Colour ``[Q, 3]`` uint8 of each query by its source (module docstring)."""
    ids = ray_ids(origins)
    kind = origins.kind.numpy()
    out = np.tile(LEARNED_COLOR, (len(ids), 1))
    out[kind == FROM_LIDAR] = LIDAR_QUERY_COLOR
    on_ray = ids >= 0
    out[on_ray] = ray_color(ids[on_ray])
    return out


def reference_points(trace: DecoderTrace, layer: int) -> tuple[np.ndarray, np.ndarray]:
    """The points ``[Q, 3]`` float32 (metres, ego) block ``layer`` sampled at, and their colours."""
    points = trace.layers[layer].reference.numpy().astype(np.float32)
    return points, query_colors(trace.origins)


def source_rays(trace: DecoderTrace, T_ego_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The camera rays the location priors were placed on: one segment per ray from its camera
    centre to its farthest initial reference point.

    ``T_ego_cam`` [N_cam, 4, 4]. Returns segments ``[R, 2, 3]`` float32, colours ``[R, 2, 3]`` uint8
    and the ray ids ``[R]`` (see :func:`ray_ids`).
    """
    ids = ray_ids(trace.origins)
    initial = trace.initial_reference.numpy()
    members = np.flatnonzero(ids >= 0)
    unique, ray = np.unique(ids[members], return_inverse=True)  # each member's ray
    centres = np.asarray(T_ego_cam)[unique // 100000, :3, 3]  # [R, 3]
    distance = np.linalg.norm(initial[members] - centres[ray], axis=1)
    # Per ray, its member farthest from the camera (the first of equals): by ray, then distance.
    order = np.lexsort((-distance, ray))
    _, first = np.unique(ray[order], return_index=True)
    segments = np.stack([centres, initial[members[order[first]]]], axis=1).astype(np.float32)
    colors = np.repeat(ray_color(unique)[:, None], 2, axis=1)
    return segments, colors, unique


def query_paths(trace: DecoderTrace, queries: np.ndarray, upto: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Each query's way through the decoder: from the reference of block 0 through those of the
    next blocks to the centre predicted by block ``upto`` (default the last).

    ``queries`` [K] indices. Returns segments ``[K * (upto + 1), 2, 3]`` float32 and colours.
    """
    upto = len(trace.layers) - 1 if upto is None else upto
    queries = np.asarray(queries, dtype=np.int64)
    stops = [trace.layers[i].reference.numpy()[queries] for i in range(upto + 1)]
    stops.append(trace.layers[upto].boxes.numpy()[queries, :3])
    path = np.stack(stops, axis=1)  # [K, upto + 2, 3]
    segments = np.stack([path[:, :-1], path[:, 1:]], axis=2).reshape(-1, 2, 3)
    colors = np.repeat(query_colors(trace.origins)[queries], upto + 1, axis=0)
    return segments.astype(np.float32), np.repeat(colors[:, None], 2, axis=1)


def score_shaded_colors(classes: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """Class colour ``[N, 3]`` uint8 blended towards grey as ``scores`` [N] fall from 1 to 0."""
    s = np.clip(np.asarray(scores, dtype=np.float64), 0.0, 1.0)[:, None]
    return np.round(s * class_colors(classes) + (1 - s) * FADED).astype(np.uint8)


def prediction_segments(
    boxes: np.ndarray, classes: np.ndarray, scores: np.ndarray, min_score: float
) -> tuple[np.ndarray, np.ndarray]:
    """Edges and headings of the predictions at or above ``min_score``, score-shaded class colours."""
    keep = np.asarray(scores) >= min_score
    boxes, classes, scores = np.asarray(boxes)[keep], np.asarray(classes)[keep], np.asarray(scores)[keep]
    return object_segments(boxes, score_shaded_colors(classes, scores))


def score_colormap(scores: np.ndarray) -> np.ndarray:
    """Viridis colours ``[N, 3]`` uint8 (RGB) of scores in [0, 1]: dark low, yellow high."""
    level = np.round(255 * np.clip(np.asarray(scores, dtype=np.float64), 0, 1)).astype(np.uint8).reshape(-1)
    if not len(level):
        return np.zeros((0, 3), np.uint8)  # cv2 returns nothing for an empty map
    return np.ascontiguousarray(cv2.applyColorMap(level[:, None], cv2.COLORMAP_VIRIDIS)[:, 0, ::-1])


def nearest_to_ray(points: np.ndarray, origin: np.ndarray, direction: np.ndarray, max_distance: float) -> int:
    """Index of the point ``[N, 3]`` nearest to the ray ``origin + t * direction`` (t >= 0), or -1
    when none lies within ``max_distance`` metres of it: what a click in the 3D view picks."""
    d = np.asarray(direction, np.float64) / np.linalg.norm(direction)
    rel = np.asarray(points, np.float64).reshape(-1, 3) - np.asarray(origin, np.float64)
    along = np.clip(rel @ d, 0.0, None)
    dist = np.linalg.norm(rel - along[:, None] * d, axis=1)
    if not len(dist) or dist.min() > max_distance:
        return -1
    return int(np.argmin(dist))
