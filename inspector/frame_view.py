"""What one frame looks like under a decoder result: the camera views and the bird's-eye view,
composed from the pure builders. The live app and the exporters both draw through here, so a
frame is drawn the same way everywhere. Pure: arrays in, RGB images out (no viser here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inspector import decoder_scene as ds
from inspector.bev import bev_layers, draw_bev
from inspector.camera_views import camera_layers, camera_tile, draw_overlays, tile_grid
from inspector.colours import COMPARE_COLOR
from inspector.scene import mosaic_order
from model.data.log import Frame
from model.detector.inspection import FrameResult

TILE_WIDTH = 320


@dataclass(frozen=True)
class DrawOptions:
    """Which decoder block to show, the score threshold, the selected query, and which drawings
    are on."""

    layer: int = -1
    min_score: float = 0.3
    query: int = -1
    gt: bool = True
    pred: bool = True
    refs: bool = True
    priors2d: bool = True


def shown_predictions(result: FrameResult, options: DrawOptions) -> dict[str, np.ndarray]:
    """The best predictions of the shown block at or above the threshold (``layer_predictions``)."""
    pred = ds.layer_predictions(result.trace, options.layer)
    keep = pred["scores"] >= options.min_score
    return {k: v[keep] for k, v in pred.items()}


def camera_tiles(frame: Frame, images: list[np.ndarray], tile_width: int = TILE_WIDTH) -> list[np.ndarray]:
    """The labelled, scaled base tile of each camera (rig order); cache them per frame."""
    return [camera_tile(img, c.name, tile_width) for img, c in zip(images, frame.rig.cameras)]


def camera_views(
    frame: Frame,
    images: list[np.ndarray],
    bases: list[np.ndarray],
    result: FrameResult | None,
    options: DrawOptions,
    columns: int = 3,
) -> np.ndarray:
    """The cameras in mosaic order (front row, back row) with ground truth, predictions, prior
    boxes, reference points and the selected query's sampling location."""
    empty = np.zeros((0, 7))
    pred = shown_predictions(result, options) if result is not None else None
    refs = ref_colors = None
    if result is not None and options.refs:
        refs, ref_colors = ds.reference_points(result.trace, options.layer)
    tiles = []
    for i in mosaic_order(frame.rig.camera_names):
        cam = frame.rig.cameras[i]
        boxes, colors = empty, np.zeros((0, 3), np.uint8)
        prior_boxes = prior_classes = samples = None
        if result is not None:
            if options.pred:
                boxes, colors = pred["boxes"], ds.score_shaded_colors(pred["classes"], pred["scores"])
            if options.priors2d:
                det = result.priors.detections[i]
                prior_boxes, prior_classes = det.boxes.numpy(), det.classes.numpy()
            q, lt = options.query, result.trace.layers[options.layer]
            if 0 <= q < len(result.trace.origins) and lt.uv is not None and bool(lt.valid[i, q]):
                samples = lt.uv[i, q].numpy()[None]
        gt = frame.boxes if options.gt else empty
        layers = camera_layers(
            cam, gt, frame.classes, boxes, colors, prior_boxes, prior_classes, refs, ref_colors, samples
        )
        tiles.append(draw_overlays(bases[i], layers, bases[i].shape[1] / images[i].shape[1]))
    return tile_grid(tiles, columns)


def bev_view(
    frame: Frame,
    result: FrameResult | None,
    options: DrawOptions,
    overlay: dict[str, np.ndarray] | None = None,
) -> np.ndarray:
    """The BEV of the frame: ground truth, the shown predictions (and ``overlay``'s boxes in
    :data:`COMPARE_COLOR`), every query's predicted centre coloured by score and the camera rays."""
    empty7, empty3 = np.zeros((0, 7)), np.zeros((0, 3), np.uint8)
    if result is None:
        return draw_bev(
            bev_layers(frame.boxes, frame.classes, empty7, empty3, np.zeros((0, 3)), [], np.zeros((0, 2, 3)), empty3)
        )
    lt = result.trace.layers[options.layer]
    pred = shown_predictions(result, options)
    boxes, colors = pred["boxes"], ds.score_shaded_colors(pred["classes"], pred["scores"])
    if overlay is not None:
        boxes = np.concatenate([boxes, overlay["boxes"]])
        colors = np.concatenate([colors, np.tile(COMPARE_COLOR, (len(overlay["boxes"]), 1))])
    T = np.stack([c.T_ego_cam for c in frame.rig.cameras])
    rays, ray_colors, _ = ds.source_rays(result.trace, T)
    gt = frame.boxes if options.gt else empty7
    layers = bev_layers(
        gt, frame.classes, boxes if options.pred else empty7, colors, lt.boxes[:, :3].numpy(),
        lt.scores.max(1).values.numpy(), rays, ray_colors[:, 0],
    )  # fmt: skip
    return draw_bev(layers)
