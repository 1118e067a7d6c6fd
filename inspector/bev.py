"""The bird's-eye view: ground truth against predictions, every query's predicted centre as a
circle coloured by its score (so smearing along camera rays shows without post-processing, as in
the paper's Fig. 3(a)), and the camera rays through the 2D box centroids. Pure: arrays in, an RGB
image out (no viser here).

BEV pixels: x (forward) points up the image, y (left) to the left, the ego origin at the centre;
pixel centres at integers.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from inspector.colours import BEV_BACKGROUND, BEV_EGO_COLOR, RANGE_RING_COLOR, RING_COLOR
from inspector.decoder_scene import score_colormap
from inspector.scene import EGO_BOX, Highlight, class_colors
from model.detector.metrics3d import MAX_RANGE
from model.geometry import bev_polygons

#: Half the side of the view (metres) and its size (pixels).
BEV_RANGE = 55.0
BEV_SIZE = 600
SUBPIXEL = 4  # cv2 fixed-point bits for sub-pixel drawing
RAY_OPACITY = 0.4
#: The ring around a highlighted box (pixels): a person is a few pixels wide in the BEV.
HIGHLIGHT_RING = 12


def bev_pixels(xy: np.ndarray, size: int = BEV_SIZE, half_range: float = BEV_RANGE) -> np.ndarray:
    """BEV pixel coordinates ``[..., 2]`` (column, row) of ego-frame points ``[..., >=2]`` metres."""
    xy = np.asarray(xy, dtype=np.float64)
    per_pixel = 2 * half_range / size
    col = (half_range - xy[..., 1]) / per_pixel - 0.5
    row = (half_range - xy[..., 0]) / per_pixel - 0.5
    return np.stack([col, row], axis=-1)


@dataclass
class BevLayers:
    """What the BEV draws, in BEV pixels. ``gt`` [M, 4, 2] footprints with ``gt_colors`` [M, 3];
    ``predictions`` [K, 4, 2] with ``pred_colors``; ``query_centres`` [Q, 2] with ``query_scores``
    [Q]; ``rays`` [R, 2, 2] with ``ray_colors`` [R, 3]."""

    gt: np.ndarray
    gt_colors: np.ndarray
    predictions: np.ndarray
    pred_colors: np.ndarray
    query_centres: np.ndarray
    query_scores: np.ndarray
    rays: np.ndarray
    ray_colors: np.ndarray


def bev_layers(
    gt_boxes: np.ndarray,
    gt_classes: np.ndarray,
    pred_boxes: np.ndarray,
    pred_colors: np.ndarray,
    query_centres: np.ndarray,
    query_scores: np.ndarray,
    rays: np.ndarray,
    ray_colors: np.ndarray,
    size: int = BEV_SIZE,
) -> BevLayers:
    """BEV pixels of boxes ``[N, 7]``, query centres ``[Q, >=2]`` and ray segments ``[R, 2, >=2]``
    (all ego frame, metres)."""
    px = lambda a: bev_pixels(a, size)  # noqa: E731
    return BevLayers(
        gt=px(bev_polygons(np.asarray(gt_boxes).reshape(-1, 7))),
        gt_colors=class_colors(gt_classes),
        predictions=px(bev_polygons(np.asarray(pred_boxes).reshape(-1, 7))),
        pred_colors=np.asarray(pred_colors, np.uint8).reshape(-1, 3),
        query_centres=px(np.asarray(query_centres).reshape(-1, np.shape(query_centres)[-1])[:, :2]),
        query_scores=np.asarray(query_scores, np.float64).reshape(-1),
        rays=px(np.asarray(rays).reshape(-1, 2, np.shape(rays)[-1])[..., :2]),
        ray_colors=np.asarray(ray_colors, np.uint8).reshape(-1, 3),
    )


def _fixed(points: np.ndarray) -> np.ndarray:
    """cv2 fixed-point pixels, C-ordered (cv2 refuses strided polygons)."""
    return np.ascontiguousarray(np.round(points * (1 << SUBPIXEL)).astype(np.int32))


@functools.lru_cache(maxsize=4)
def _background(size: int) -> np.ndarray:
    """The empty BEV: range rings every 10 m (the 50 m evaluation range brighter). Drawn once per
    size; callers copy it."""
    img = np.full((size, size, 3), BEV_BACKGROUND, np.uint8)
    centre = bev_pixels(np.zeros(2), size)
    per_metre = size / (2 * BEV_RANGE)
    for r in range(10, int(BEV_RANGE) + 1, 10):
        color = RANGE_RING_COLOR if r == MAX_RANGE else RING_COLOR
        cv2.circle(img, tuple(_fixed(centre)), int(r * per_metre * (1 << SUBPIXEL)), color, 1, cv2.LINE_AA, SUBPIXEL)
    img.flags.writeable = False
    return img


def _colours(colors: np.ndarray) -> list[tuple[int, int, int]]:
    return [tuple(c) for c in np.asarray(colors, np.uint8).reshape(-1, 3).tolist()]


def draw_bev(layers: BevLayers, size: int = BEV_SIZE, query_radius: int = 3) -> np.ndarray:
    """The BEV image ``[size, size, 3]`` uint8 RGB: range rings every 10 m (the 50 m evaluation
    range brighter), rays, ground truth filled, predictions outlined, query circles on top with
    the best-scored drawn last."""
    img = _background(size).copy()
    if len(layers.rays):  # faint, so that dozens of rays do not hide what lies under them
        rays = img.copy()
        for (a, b), color in zip(_fixed(layers.rays).tolist(), _colours(layers.ray_colors)):
            cv2.line(rays, a, b, color, 1, cv2.LINE_AA, SUBPIXEL)
        img = cv2.addWeighted(rays, RAY_OPACITY, img, 1 - RAY_OPACITY, 0)
    ego = bev_pixels(bev_polygons(EGO_BOX[None])[0], size)
    cv2.fillPoly(img, [_fixed(ego)], BEV_EGO_COLOR, cv2.LINE_AA, SUBPIXEL)
    if len(layers.gt):
        fill = img.copy()
        for poly, color in zip(_fixed(layers.gt), _colours(layers.gt_colors)):
            cv2.fillPoly(fill, [poly], color, cv2.LINE_AA, SUBPIXEL)
        img = cv2.addWeighted(fill, 0.55, img, 0.45, 0)
    for poly, color in zip(_fixed(layers.predictions), _colours(layers.pred_colors)):
        cv2.polylines(img, [poly], True, color, 1, cv2.LINE_AA, SUBPIXEL)
    order = np.argsort(layers.query_scores, kind="stable")
    centres = np.round(layers.query_centres[order]).astype(np.int64).reshape(-1, 2).tolist()
    for (x, y), color in zip(centres, _colours(score_colormap(layers.query_scores[order]))):
        cv2.circle(img, (x, y), query_radius, color, 1, cv2.LINE_AA)
    return img


def draw_highlight(image: np.ndarray, highlight: Highlight, size: int = BEV_SIZE) -> np.ndarray:
    """A copy of a BEV ``image`` (or of several side by side, each ``size`` wide) with the
    ``highlight`` boxes outlined thick in its colours, each inside a ring, over everything else."""
    image = image.copy()
    boxes, colours = highlight.array(), _colours(highlight.colors())
    polygons = _fixed(bev_pixels(bev_polygons(boxes), size))  # [K, 4, 2]
    centres = _fixed(bev_pixels(boxes[:, :2], size))  # [K, 2]
    for left in range(0, image.shape[1] - size + 1, size):
        shift = np.array([left << SUBPIXEL, 0], np.int32)
        for poly, centre, color in zip(polygons, centres, colours):
            cv2.polylines(image, [poly + shift], True, color, 2, cv2.LINE_AA, SUBPIXEL)
            ring = HIGHLIGHT_RING << SUBPIXEL
            cv2.circle(image, tuple((centre + shift).tolist()), ring, color, 1, cv2.LINE_AA, SUBPIXEL)
    return image
