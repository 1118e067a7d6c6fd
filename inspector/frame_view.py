"""What one frame looks like under a decoder result: the camera views and the bird's-eye view,
composed from the pure builders. The live app and the exporters both draw through here, so a
frame is drawn the same way everywhere. Pure: arrays in, RGB images out (no viser here).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

from inspector import decoder_scene as ds
from inspector.bev import bev_layers, draw_bev, draw_highlight
from inspector.camera_views import camera_layers, camera_tile, draw_overlays, highlight_tiles, tile_grid
from inspector.colours import COMPARE_COLOR
from inspector.scene import Highlight, mosaic_order
from model.data.log import Frame
from model.detector.inspection import FrameResult

TILE_WIDTH = 320
#: A focused camera is shown at least this wide (a smaller camera is scaled up to it).
FOCUS_MIN_WIDTH = 1280
#: The score threshold's step (the slider's). A live tab's scene keeps each block's predictions
#: split into bands of this width, :data:`SCORE_BANDS` either side of the threshold they were drawn
#: at, so that a threshold up to that many steps away is a switch of visibility (:func:`band_offset`).
SCORE_STEP = 0.05
SCORE_BANDS = 2


@dataclass(frozen=True)
class DrawOptions:
    """What a view draws: which decoder block, the score threshold, the selected query, which
    drawings are on (the Layers folder's checkboxes: boxes, reference points, 2D prior boxes, rays,
    query paths, lidar, images on the frustums), whether the predictions are post-processed
    (``nms``: duplicate suppression) or raw, and the score the 2D prior boxes drawn need. The 3D
    scene, the camera views, the BEV and the exports read the one value."""

    layer: int = -1
    min_score: float = 0.3
    query: int = -1
    gt: bool = True
    pred: bool = True
    refs: bool = True
    priors2d: bool = True
    nms: bool = True
    rays: bool = True
    paths: bool = False
    lidar: bool = True
    images: bool = True
    #: The 2D prior boxes drawn are those of at least this score (what the decoder sees is unchanged:
    #: a real frame under a synthetic-trained backbone can have hundreds of low-score boxes).
    prior_min_score: float = 0.0


def shown_predictions(result: FrameResult, options: DrawOptions) -> dict[str, np.ndarray]:
    """The best predictions of the shown block at or above the threshold
    (:meth:`FrameResult.layer_predictions`)."""
    pred = result.layer_predictions(options.layer, nms=options.nms)
    keep = pred["scores"] >= options.min_score
    return {k: v[keep] for k, v in pred.items()}


def band_edge(drawn_at: float, band: int) -> float:
    """The lower score edge of band ``band`` (``-SCORE_BANDS`` to ``SCORE_BANDS - 1``; ``SCORE_BANDS``:
    the predictions above every band) of predictions drawn at threshold ``drawn_at``."""
    return round(drawn_at + band * SCORE_STEP, 6)


def band_offset(drawn_at: float, min_score: float) -> int | None:
    """How many steps threshold ``min_score`` lies above ``drawn_at``, when the score bands of a
    drawing at ``drawn_at`` show it exactly: on the step grid and at most :data:`SCORE_BANDS`
    steps away; else None. The bands at or above the offset, and the predictions above every band,
    are then the predictions at or above ``min_score``."""
    steps = (min_score - drawn_at) / SCORE_STEP
    offset = round(steps)
    if abs(steps - offset) > 1e-6 or abs(offset) > SCORE_BANDS:
        return None
    return offset


@dataclass
class ResultDrawables:
    """What one redraw shows of a decoder result, built once (:func:`result_drawables`) and handed
    to the 3D scene, the camera views and the BEV.

    ``pred``: the shown predictions (``boxes`` [P, 7], ``scores``, ``classes``, ``queries`` [P])
    and ``pred_colors`` [P, 3] their score-shaded colours; ``refs`` [Q, 3] the shown block's
    reference points and ``ref_colors`` [Q, 3]; ``rays`` [R, 2, 3] the camera rays through the 2D
    box centroids and ``ray_colors`` [R, 2, 3]; ``compare`` the last block's predictions of a
    second variant above the same threshold, or None; ``min_score`` the threshold ``pred`` and
    ``compare`` are cut at.
    """

    result: FrameResult
    layer: int
    pred: dict[str, np.ndarray]
    pred_colors: np.ndarray
    refs: np.ndarray
    ref_colors: np.ndarray
    rays: np.ndarray
    ray_colors: np.ndarray
    compare: dict[str, np.ndarray] | None = None
    min_score: float = 0.0


def result_drawables(
    frame: Frame, result: FrameResult | None, options: DrawOptions, compare: FrameResult | None = None
) -> ResultDrawables | None:
    """Everything a redraw of ``result`` shows under ``options`` (None without a result)."""
    if result is None:
        return None
    pred = shown_predictions(result, options)
    refs, ref_colors = ds.reference_points(result.trace, options.layer)
    T = np.stack([c.T_ego_cam for c in frame.rig.cameras])
    rays, ray_colors, ray_ids = ds.source_rays(result.trace, T)
    if options.prior_min_score > 0 and result.trace.rays_from_priors and len(ray_ids):
        # The rays through the prior boxes drawn: each ray's 2D box has at least that score.
        det = result.priors.detections
        scores = np.array([float(det[r // 100000].scores[r % 100000]) for r in ray_ids])
        keep = scores >= options.prior_min_score
        rays, ray_colors = rays[keep], ray_colors[keep]
    other = None
    if compare is not None:
        other = shown_predictions(compare, DrawOptions(layer=-1, min_score=options.min_score, nms=options.nms))
    return ResultDrawables(
        result, options.layer % len(result.trace.layers), pred,
        ds.score_shaded_colors(pred["classes"], pred["scores"]), refs, ref_colors, rays, ray_colors, other,
        options.min_score,
    )  # fmt: skip


def block_drawables(drawn: ResultDrawables, layer: int, options: DrawOptions) -> ResultDrawables:
    """What the same redraw shows of block ``layer`` instead of ``drawn.layer``: its predictions
    and reference points; the rays and the compared predictions are ``drawn``'s (they do not
    depend on the block)."""
    result = drawn.result
    shown = dataclasses.replace(options, layer=layer)
    pred = shown_predictions(result, shown)
    refs, ref_colors = ds.reference_points(result.trace, layer)
    return dataclasses.replace(
        drawn, layer=layer % len(result.trace.layers), pred=pred,
        pred_colors=ds.score_shaded_colors(pred["classes"], pred["scores"]), refs=refs, ref_colors=ref_colors,
    )  # fmt: skip


def camera_tiles(
    frame: Frame,
    images: list[np.ndarray],
    tile_width: int = TILE_WIDTH,
    gt: bool = False,
    scaled: list[np.ndarray] | None = None,
) -> list[np.ndarray]:
    """The labelled, scaled base tile of each camera (rig order), with ``gt`` the frame's ground
    truth drawn on it already (:func:`camera_views` then leaves it out); cache them per frame.
    ``scaled``: the same images made smaller already (the frustums' pictures), scaled from
    instead of ``images`` where they are ``tile_width`` wide, so that a frame is resized once."""
    if scaled is not None:
        images_or_scaled = [s if s.shape[1] == tile_width else img for img, s in zip(images, scaled)]
    else:
        images_or_scaled = images
    tiles = [camera_tile(src, c.name, tile_width) for src, c in zip(images_or_scaled, frame.rig.cameras)]
    if not gt:
        return tiles
    none, colours = np.zeros((0, 7)), np.zeros((0, 3), np.uint8)
    return [
        draw_overlays(tile, camera_layers(c, frame.boxes, frame.classes, none, colours), tile.shape[1] / c.width)
        for tile, c in zip(tiles, frame.rig.cameras)
    ]


def camera_views(
    frame: Frame,
    images: list[np.ndarray],
    bases: list[np.ndarray],
    drawn: ResultDrawables | None,
    options: DrawOptions,
    columns: int = 3,
    gt_on_bases: bool = False,
) -> np.ndarray:
    """The cameras in mosaic order (front row, back row) with ground truth, predictions, prior
    boxes, reference points and the selected query's sampling location. ``gt_on_bases``: the
    ``bases`` have the ground truth already (``camera_tiles(gt=True)``: drawn once a frame, not
    once a redraw; it lies under everything else, so the picture is the same)."""
    tiles = []
    for i in mosaic_order(frame.rig.camera_names):
        layers = camera_overlays(frame, i, drawn, options, gt=options.gt and not gt_on_bases)
        tiles.append(draw_overlays(bases[i], layers, bases[i].shape[1] / frame.rig.cameras[i].width))
    return tile_grid(tiles, columns)


def camera_overlays(frame: Frame, camera: int, drawn: ResultDrawables | None, options: DrawOptions, gt: bool):
    """What camera ``camera`` (rig index) of ``frame`` shows over its image under ``options``:
    ground truth (with ``gt``), predictions, prior boxes, reference points and the selected
    query's sampling location (:func:`camera_layers`)."""
    cam = frame.rig.cameras[camera]
    empty = np.zeros((0, 7))
    boxes, colors = empty, np.zeros((0, 3), np.uint8)
    prior_boxes = prior_classes = samples = refs = ref_colors = None
    if drawn is not None:
        if options.pred:
            boxes, colors = drawn.pred["boxes"], drawn.pred_colors
        if options.refs:
            refs, ref_colors = drawn.refs, drawn.ref_colors
        if options.priors2d:
            det = drawn.result.priors.detections[camera]
            keep = det.scores.numpy() >= options.prior_min_score
            prior_boxes, prior_classes = det.boxes.numpy()[keep], det.classes.numpy()[keep]
        samples = sampling_location(drawn, options.query, camera)
        samples = None if samples is None else samples[None]
    return camera_layers(
        cam, frame.boxes if gt else empty, frame.classes, boxes, colors, prior_boxes, prior_classes, refs, ref_colors,
        samples,
    )  # fmt: skip


def sampling_location(drawn: ResultDrawables | None, query: int, camera: int) -> np.ndarray | None:
    """Where query ``query`` samples camera ``camera`` in the shown block (pixels ``[2]``), or
    None where it does not (no query selected, or its point is not in that camera's view)."""
    if drawn is None:
        return None
    lt = drawn.result.trace.layers[drawn.layer]
    if 0 <= query < len(drawn.result.trace.origins) and lt.uv is not None and bool(lt.valid[camera, query]):
        return lt.uv[camera, query].numpy()
    return None


def focus_view(
    frame: Frame, image: np.ndarray, camera: int, drawn: ResultDrawables | None, options: DrawOptions,
    zoom: float = 1.0, centre: tuple[float, float] | None = None, highlight: Highlight | None = None,
    min_width: int = FOCUS_MIN_WIDTH,
) -> np.ndarray:  # fmt: skip
    """Camera ``camera`` (rig index) of ``frame`` alone, at its full resolution (at least
    ``min_width`` pixels wide: a smaller camera is scaled up), with every overlay of
    :func:`camera_views`. With ``zoom`` above 1 it shows the part ``1 / zoom`` of each side around
    ``centre`` (camera pixels, ``(u, v)``; default: the selected query's sampling location in
    this camera, else the image centre), scaled up to the same size; ``image`` is the camera's;
    ``highlight`` a Failures-tab pick drawn over it."""
    h, w = image.shape[:2]
    scale = max(1.0, min_width / w)
    base = image if scale == 1.0 else cv2.resize(image, (round(w * scale), round(h * scale)), cv2.INTER_LINEAR)
    full = draw_overlays(base, camera_overlays(frame, camera, drawn, options, gt=options.gt), scale)
    if highlight is not None:
        full = highlight_tiles((frame.rig.cameras[camera],), [full], highlight)[0]
    if zoom <= 1.0:
        return full
    if centre is None:
        found = sampling_location(drawn, options.query, camera)
        centre = (float(found[0]), float(found[1])) if found is not None else ((w - 1) / 2, (h - 1) / 2)
    H, W = full.shape[:2]
    cw, ch = W / zoom, H / zoom
    x0 = min(max(centre[0] * scale + 0.5 - cw / 2, 0.0), W - cw)
    y0 = min(max(centre[1] * scale + 0.5 - ch / 2, 0.0), H - ch)
    crop = full[int(y0) : int(y0 + ch), int(x0) : int(x0 + cw)]
    return cv2.resize(crop, (W, H), interpolation=cv2.INTER_NEAREST)  # pixels stay pixels


def bev_view(frame: Frame, drawn: ResultDrawables | None, options: DrawOptions, overlay: bool = False) -> np.ndarray:
    """The BEV of the frame: ground truth, the shown predictions (with ``overlay`` the compared
    variant's boxes too, in :data:`COMPARE_COLOR`), every query's predicted centre coloured by
    score and the camera rays, each as ``options`` has it on or off."""
    empty7, empty3 = np.zeros((0, 7)), np.zeros((0, 3), np.uint8)
    if drawn is None:
        return draw_bev(
            bev_layers(frame.boxes, frame.classes, empty7, empty3, np.zeros((0, 3)), [], np.zeros((0, 2, 3)), empty3)
        )
    lt = drawn.result.trace.layers[drawn.layer]
    boxes, colors = drawn.pred["boxes"], drawn.pred_colors
    if overlay and drawn.compare is not None:
        other = drawn.compare["boxes"]
        boxes = np.concatenate([boxes, other])
        colors = np.concatenate([colors, np.tile(COMPARE_COLOR, (len(other), 1))])
    gt = frame.boxes if options.gt else empty7
    queries = slice(None) if options.refs else slice(0)  # the query circles follow the reference points
    rays = slice(None) if options.rays else slice(0)
    layers = bev_layers(
        gt, frame.classes, boxes if options.pred else empty7, colors, lt.boxes[queries, :3].numpy(),
        lt.scores[queries].max(1).values.numpy(), drawn.rays[rays], drawn.ray_colors[rays, 0],
    )  # fmt: skip
    return draw_bev(layers)


def view_images(
    frame: Frame, images: list[np.ndarray], bases: list[np.ndarray], drawn: ResultDrawables | None,
    options: DrawOptions, compare: FrameResult | None, overlay: bool,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The two view images of a redraw: the camera mosaic (:func:`camera_views` on the camera
    ``images`` and their view tiles ``bases``) and the BEV of ``drawn``, with the BEV of
    ``compare`` (another variant's result) beside it when it is shown side by side, not
    ``overlay``."""
    bev = bev_view(frame, drawn, options, overlay=overlay)
    if compare is not None and not overlay:  # side by side: the compared variant's own BEV
        right = dataclasses.replace(options, layer=-1, query=-1)
        bev = np.concatenate([bev, bev_view(frame, result_drawables(frame, compare, right), right)], axis=1)
    return camera_views(frame, images, bases, drawn, options, gt_on_bases=True), bev


def highlighted(images: tuple[np.ndarray, np.ndarray], highlight: Highlight | None) -> tuple[np.ndarray, np.ndarray]:
    """A redraw's view images (camera mosaic, BEV; the mosaic's tiles carry the highlight already,
    :meth:`ClientView.frame_images`) with ``highlight`` drawn over the BEV."""
    mosaic, bev = images
    return (mosaic, bev) if highlight is None else (mosaic, draw_highlight(bev, highlight))
