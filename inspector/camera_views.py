"""Camera views with overlays: projected ground-truth and predicted 3D boxes, the 2D prior boxes,
the projected reference points and a selected query's sampling locations. Pure: arrays in, RGB
tiles out (no viser here). Projection is :mod:`model.geometry`'s; pixel centres at integers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from inspector.colours import LABEL_COLOR, SAMPLE_COLOR
from inspector.scene import Highlight, class_colors
from model.data.log import Camera
from model.geometry import BOX_EDGES, box_corners, invert_transform, project, transform_points

#: Edges are clipped to points at least this far in front of the camera (metres).
NEAR = 0.1
SUBPIXEL = 4


def project_box_edges(boxes: np.ndarray, camera: Camera, near: float = NEAR) -> tuple[np.ndarray, np.ndarray]:
    """The 12 edges of each box ``[N, 7]`` (ego frame) in the camera's pixels, each clipped to the
    part in front of the near plane. Returns segments ``[E, 2, 2]`` pixels and the box index ``[E]``
    of each; edges wholly behind the camera are left out."""
    corners = box_corners(np.asarray(boxes).reshape(-1, 7))  # [N, 8, 3] ego
    cam = transform_points(invert_transform(camera.T_ego_cam), corners)  # [N, 8, 3] camera frame
    a, b = cam[:, BOX_EDGES[:, 0]], cam[:, BOX_EDGES[:, 1]]  # [N, 12, 3]
    owner = np.repeat(np.arange(len(cam)), len(BOX_EDGES))
    a, b = a.reshape(-1, 3), b.reshape(-1, 3)
    za, zb = a[:, 2], b[:, 2]
    keep = (za > near) | (zb > near)
    # Move the endpoint behind the near plane onto it.
    t = np.clip((near - za) / np.where(np.abs(zb - za) < 1e-12, 1e-12, zb - za), 0.0, 1.0)
    a = np.where((za < near)[:, None], a + t[:, None] * (b - a), a)
    t = np.clip((near - zb) / np.where(np.abs(za - zb) < 1e-12, 1e-12, za - zb), 0.0, 1.0)
    b = np.where((zb < near)[:, None], b + t[:, None] * (a - b), b)
    uv = project(np.stack([a, b], axis=1)[keep], camera.K)[0]  # [E, 2, 2]
    return uv, owner[keep]


def project_points_to_camera(points: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``[N, 2]`` of ego points ``[N, 3]`` and a mask ``[N]`` of those in front of the
    camera and inside its image."""
    uv, depth = project(
        transform_points(invert_transform(camera.T_ego_cam), np.asarray(points).reshape(-1, 3)), camera.K
    )
    inside = (depth > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] < camera.width - 0.5)
    inside &= (uv[:, 1] >= -0.5) & (uv[:, 1] < camera.height - 0.5)
    return uv, inside


@dataclass
class CameraLayers:
    """What one camera view draws, in the camera's pixels. Edges ``[E, 2, 2]`` with colours
    ``[E, 3]``; prior boxes xyxy ``[P, 4]`` with colours; points ``[N, 2]`` with colours; sample
    locations ``[S, 2]`` of the selected query."""

    gt_edges: np.ndarray
    gt_colors: np.ndarray
    pred_edges: np.ndarray
    pred_colors: np.ndarray
    prior_boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    prior_colors: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.uint8))
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    point_colors: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.uint8))
    samples: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


def camera_layers(
    camera: Camera,
    gt_boxes: np.ndarray,
    gt_classes: np.ndarray,
    pred_boxes: np.ndarray,
    pred_colors: np.ndarray,
    prior_boxes: np.ndarray | None = None,
    prior_classes: np.ndarray | None = None,
    points: np.ndarray | None = None,
    point_colors: np.ndarray | None = None,
    samples: np.ndarray | None = None,
) -> CameraLayers:
    """Project a frame's drawables into ``camera``: boxes ``[N, 7]`` ego, prior boxes xyxy ``[P, 4]``
    pixels with class ids, ego points ``[Q, 3]`` (only those in the image are kept), and sampling
    locations ``[S, 2]`` pixels (already in this camera)."""
    gt_edges, gt_owner = project_box_edges(gt_boxes, camera)
    pred_edges, pred_owner = project_box_edges(pred_boxes, camera)
    layers = CameraLayers(
        gt_edges, class_colors(np.asarray(gt_classes))[gt_owner], pred_edges, np.asarray(pred_colors)[pred_owner]
    )
    if prior_boxes is not None and len(prior_boxes):
        layers.prior_boxes = np.asarray(prior_boxes, np.float64).reshape(-1, 4)
        layers.prior_colors = class_colors(np.asarray(prior_classes))
    if points is not None and len(points):
        uv, inside = project_points_to_camera(points, camera)
        layers.points, layers.point_colors = uv[inside], np.asarray(point_colors)[inside]
    if samples is not None:
        layers.samples = np.asarray(samples, np.float64).reshape(-1, 2)
    return layers


def _to_tile(uv: np.ndarray, scale: float) -> np.ndarray:
    """Camera pixels to tile pixels in cv2 fixed point (pixel centres stay at integers)."""
    return np.round(((np.asarray(uv) + 0.5) * scale - 0.5) * (1 << SUBPIXEL)).astype(np.int32)


def _draw_segments(
    tile: np.ndarray, segments: np.ndarray, colors: np.ndarray, width: int, shift: int = SUBPIXEL, aa: bool = True
) -> None:
    """Fixed-point polylines ``[E, V, 2]`` drawn with one cv2 call per distinct colour."""
    if not len(segments):
        return
    rgb = np.asarray(colors, np.uint8).reshape(-1, 3).astype(np.int64)
    keys = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]  # one integer a colour: a fast unique
    unique, inverse = np.unique(keys, return_inverse=True)
    segments = np.ascontiguousarray(segments, np.int32)
    for k, key in enumerate(unique.tolist()):
        color = (key >> 16, (key >> 8) & 255, key & 255)
        cv2.polylines(tile, list(segments[inverse == k]), False, color, width, cv2.LINE_AA if aa else cv2.LINE_8, shift)


def camera_tile(image: np.ndarray, label: str, tile_width: int = 320) -> np.ndarray:
    """The camera image scaled to ``tile_width`` pixels wide, labelled: the base of a view."""
    if image.shape[1] == tile_width:  # scaled already
        tile = image.copy()
    else:
        scale = tile_width / image.shape[1]
        tile = cv2.resize(image, (tile_width, round(image.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    cv2.putText(tile, label, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, LABEL_COLOR, 1, cv2.LINE_AA)
    return tile


def draw_overlays(tile: np.ndarray, layers: CameraLayers, scale: float) -> np.ndarray:
    """A copy of ``tile`` (the camera image at ``scale`` tile pixels per camera pixel) with the
    overlays: ground truth thick, predictions thin, prior boxes as corner marks, reference points
    as dots, sampling locations as rings."""
    tile = tile.copy()
    _draw_segments(tile, _to_tile(layers.gt_edges, scale), layers.gt_colors, 2)
    _draw_segments(tile, _to_tile(layers.pred_edges, scale), layers.pred_colors, 1)
    if len(layers.prior_boxes):
        # xyxy are the outer edges of the box's pixels (half-integers); draw on the pixels inside.
        box = np.asarray(layers.prior_boxes, np.float64).reshape(-1, 4)
        x0, y0 = np.round((box[:, :2] + 0.5) * scale).astype(int).T
        x1, y1 = (np.round((box[:, 2:] + 0.5) * scale).astype(int) - 1).T
        lx, ly = np.maximum(2, (x1 - x0) // 4), np.maximum(2, (y1 - y0) // 4)
        corners = np.stack(
            [
                [[x0 + lx, y0], [x0, y0], [x0, y0 + ly]],
                [[x1 - lx, y0], [x1, y0], [x1, y0 + ly]],
                [[x0 + lx, y1], [x0, y1], [x0, y1 - ly]],
                [[x1 - lx, y1], [x1, y1], [x1, y1 - ly]],
            ]
        )  # [4 corners, 3 points, 2, P]
        marks = corners.transpose(3, 0, 1, 2).reshape(-1, 3, 2)  # [P * 4, 3, 2]
        colours = np.repeat(np.asarray(layers.prior_colors, np.uint8).reshape(-1, 3), 4, axis=0)
        _draw_segments(tile, marks, colours, 1, shift=0, aa=False)
    for (x, y), color in zip(_to_tile(layers.points, scale), np.asarray(layers.point_colors).tolist()):
        cv2.circle(tile, (int(x), int(y)), 2 << SUBPIXEL, color, -1, cv2.LINE_AA, SUBPIXEL)
    for x, y in _to_tile(layers.samples, scale):
        cv2.circle(tile, (int(x), int(y)), 5 << SUBPIXEL, SAMPLE_COLOR, 1, cv2.LINE_AA, SUBPIXEL)
    return tile


def highlight_tiles(cameras: tuple[Camera, ...], tiles: list[np.ndarray], highlight: Highlight) -> list[np.ndarray]:
    """Copies of the view ``tiles`` of ``cameras`` (rig order; each the whole camera image at any
    scale) with the ``highlight`` boxes drawn thick in its colours on each camera that sees them
    (the parts behind a camera are clipped, those outside its image fall off the tile)."""
    out = []
    for camera, tile in zip(cameras, tiles):
        edges, owner = project_box_edges(highlight.array(), camera)
        tile = tile.copy()
        _draw_segments(tile, _to_tile(edges, tile.shape[1] / camera.width), highlight.colors()[owner], 3)
        out.append(tile)
    return out


def draw_camera(image: np.ndarray, label: str, layers: CameraLayers, tile_width: int = 320) -> np.ndarray:
    """:func:`camera_tile` then :func:`draw_overlays`."""
    return draw_overlays(camera_tile(image, label, tile_width), layers, tile_width / image.shape[1])


def tile_grid(tiles: list[np.ndarray], columns: int = 3) -> np.ndarray:
    """Tiles in rows of ``columns``, each in a cell of the largest tile's size, top left (cameras
    of other aspect ratios leave black below or beside them; blank cells fill the last row)."""
    h = max(t.shape[0] for t in tiles)
    w = max(t.shape[1] for t in tiles)
    cells = []
    for tile in tiles + [tiles[0][:0, :0]] * (-len(tiles) % columns):
        cell = np.zeros((h, w, 3), np.uint8)
        cell[: tile.shape[0], : tile.shape[1]] = tile
        cells.append(cell)
    rows = [np.concatenate(cells[i : i + columns], axis=1) for i in range(0, len(cells), columns)]
    return np.concatenate(rows, axis=0)
