"""Failure reels: the worst failures of a failure index (docs/failures.md), one step each, as a
Rerun recording (``.rrd``) or a video (``.mp4``).

A step is the failure's frame drawn as the exports draw a frame (:func:`inspector.export.rrd.log_frame`,
and the camera views and the BEV of :mod:`inspector.frame_view`), with the failure highlighted as
a Failures-tab pick highlights it (:func:`inspector.tabs.failures.failure_highlight`: the missed
object, or the false positive and the object it is near) and, for a missed object, the nearest
prediction of its class beside it; and a caption: the rank, the log, the frame and
:func:`inspector.tabs.failures.describe` of the index row. The failures come in
:meth:`model.failure_index.FailureIndex.worst_failures`' order, the Failures tab's.

The detector runs again on each failure's frame (the index keeps no boxes); its rows there must be
the index's, or the reel is refused as stale (:func:`_check`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from inspector.bev import bev_layers, draw_bev, draw_highlight
from inspector.camera_views import CameraLayers, draw_overlays, highlight_tiles, project_box_edges
from inspector.colours import CAPTION_COLOR, HIGHLIGHT_NEAR_COLOR
from inspector.decoder_scene import reference_points, score_shaded_colors
from inspector.export.rrd import APP_ID, BEV_JPEG_QUALITY, _boxes, log_frame, log_static
from inspector.frame_view import DrawOptions, bev_view, camera_tiles, camera_views, result_drawables
from inspector.scene import Highlight, highlight_of
from inspector.tabs.failures import describe, failure_highlight
from model.atomic import scratch_file
from model.classes import CLASS_NAMES
from model.data.codecs import encode_jpeg
from model.data.log import Frame, Log
from model.detector.failures import frame_failures
from model.detector.inspection import FrameResult
from model.detector.truth import frame_truth
from model.detector.variants import slug
from model.errors import UserError
from model.naming import safe_name

#: Video frames per second: each failure stays on screen one second.
REEL_FPS = 1.0
CAPTION_LINE = 20  # pixels per caption line
CAPTION_FONT = 0.5

#: A frame's detector output as the index ran it and its decoder result for drawing: ``frame ->
#: ((boxes [N, 7], scores [N], classes [N]), queries [N] or None, origins or None, FrameResult or None)``.
FrameRun = Callable[[Frame], tuple[tuple, np.ndarray | None, object, FrameResult | None]]


def reel_name(variant: str, kind: str, suffix: str) -> str:
    """``failures-<variant>-<kind><suffix>``, the variant (a name from the index) made safe."""
    return f"failures-{safe_name(slug(variant), 'variant')}-{safe_name(kind, 'kind')}{suffix}"


def caption(rank: int, row: dict) -> str:
    """A step's caption: ``<rank>. <log>, frame <frame>: <the failure in words>``."""
    return f"{rank}. {row['log']}, frame {row['frame']}: {describe(row)}"


@dataclass
class FailureStep:
    """One failure of a reel, ready to draw.

    ``rank``: 1 for the worst; ``row``: its index row; ``log``, ``position`` (in ``log.frames``)
    and ``frame``; ``result``: the decoder's result on the frame (None for a results file);
    ``predictions``: the detector's kept predictions there (boxes ``[N, 7]``, scores ``[N]``,
    classes ``[N]``: the index's rows); ``highlight``: what is marked; ``query``: the query that
    relates to the failure (-1: none)."""

    rank: int
    row: dict
    log: Log
    position: int
    frame: Frame
    result: FrameResult | None
    predictions: tuple[np.ndarray, np.ndarray, np.ndarray]
    highlight: Highlight
    query: int

    @property
    def caption(self) -> str:
        return caption(self.rank, self.row)


def failure_steps(rows: list[dict], logs: list[Log], run: FrameRun, where: str) -> Iterator[FailureStep]:
    """The steps of ``rows`` (:meth:`FailureIndex.worst_failures`' rows of one variant, of frames of
    ``logs``), each frame run by ``run``; ``where`` names the index in a stale one's error."""
    by_name = {log.name: log for log in logs}
    for rank, row in enumerate(rows, start=1):
        log = by_name[row["log"]]
        position = next((k for k, f in enumerate(log.frames) if f.index == row["frame"]), None)
        if position is None:
            raise UserError(f"{where}: stale: log {log.name!r} has no frame {row['frame']}")
        frame = log.frames[position]
        pred, queries, origins, result = run(frame)
        boxes, scores, classes = (np.asarray(x) for x in pred)
        boxes = boxes.reshape(-1, 7).astype(np.float64)
        truth = frame_truth(frame)
        objects, predictions = frame_failures(frame, truth, (boxes, scores, classes), queries, origins)
        _check(row, objects if "score" not in row else predictions, f"{where}: stale: variant {row['variant']!r}")
        shown = {"boxes": boxes, "scores": scores, "classes": classes}
        shown["queries"] = np.asarray(queries) if queries is not None else np.full(len(boxes), -1)
        highlight = failure_highlight(row, frame, shown) or Highlight((), ())
        if "score" not in row:  # a missed object: the nearest prediction of its class beside it
            query = row["query"] if row["query"] is not None and row["query"] >= 0 else row["nearest_query"]
            j = int(objects["nearest_prediction"][int(row["row"])])
            if j >= 0:
                name = f"the nearest {row['class']} box, {objects['nearest_distance'][int(row['row'])]:.1f} m off"
                highlight = highlight_of([*highlight.array(), boxes[j]], [*highlight.names, name])
        else:  # a false positive: its own query
            query = row["query"]
        query = int(query) if query is not None else -1
        yield FailureStep(rank, row, log, position, frame, result, (boxes, scores, classes), highlight, query)


def _check(row: dict, columns: dict, what: str) -> None:
    """One line unless the detector's row ``row['row']`` on this frame is the index's: the same
    class and outcome (and score, or nearest distance): the reel draws what the index holds."""
    r = int(row["row"])
    if r >= len(columns["row"]):
        raise UserError(f"{what}: frame {row['frame']} of {row['log']!r} has no row {r} now (rebuild: priorlens mine)")
    same = CLASS_NAMES[int(columns["class"][r])] == row["class"]
    if "score" in row:
        same &= bool(np.isclose(columns["score"][r], row["score"], atol=1e-5))
        same &= columns["fp_kind"][r] == row["fp_kind"]
    else:
        near, nearest = columns["nearest_distance"][r], row["nearest_distance"]
        both_none = not np.isfinite(near) and (nearest is None or not np.isfinite(nearest))
        same &= bool(columns["found_iou"][r]) == bool(row["found_iou"])
        same &= both_none or (nearest is not None and bool(np.isclose(near, nearest, atol=1e-3)))
    if not same:
        raise UserError(
            f"{what}: its predictions on {row['log']!r} frame {row['frame']} are not those the index holds "
            "(pass the checkpoints or results file it was built from, or rebuild: priorlens mine)"
        )


# --- pictures -------------------------------------------------------------------------------------


def _results_boxes(step: FailureStep) -> tuple[np.ndarray, np.ndarray]:
    """A results file's boxes ``[N, 7]`` and their score-shaded class colours ``[N, 3]``: what a
    step without a decoder result shows of the predictions (``result_drawables`` has no result)."""
    boxes, scores, classes = step.predictions
    return boxes, score_shaded_colors(classes, scores)


def step_views(step: FailureStep) -> tuple[np.ndarray, np.ndarray]:
    """The camera mosaic and the BEV of a step (RGB uint8), drawn as the inspector draws a pick:
    the ground truth and the highlight on the camera tiles, then the decoder's drawing (its
    related query selected: the query's sampling locations) or a results file's boxes; the
    highlight over the BEV."""
    frame, options = step.frame, DrawOptions(query=step.query)
    images = [frame.image(c.name) for c in frame.rig.cameras]
    drawn = result_drawables(frame, step.result, options)
    bases = highlight_tiles(frame.rig.cameras, camera_tiles(frame, images, gt=True), step.highlight)
    if drawn is None:  # a results file: its boxes on the tiles and in the BEV
        boxes, colors = _results_boxes(step)
        for k, cam in enumerate(frame.rig.cameras):
            edges, owner = project_box_edges(boxes, cam)
            layers = CameraLayers(np.zeros((0, 2, 2)), np.zeros((0, 3), np.uint8), edges, colors[owner])
            bases[k] = draw_overlays(bases[k], layers, bases[k].shape[1] / cam.width)
        none = np.zeros((0, 3))
        bev = draw_bev(
            bev_layers(frame.boxes, frame.classes, boxes, colors, none, np.zeros(0), np.zeros((0, 2, 3)), none)
        )
    else:
        bev = bev_view(frame, drawn, options)
    views = camera_views(frame, images, bases, drawn, options, gt_on_bases=True)
    return views, draw_highlight(bev, step.highlight)


def _caption_lines(text: str, width: int) -> list[str]:
    """``text`` wrapped at word boundaries to lines that fit ``width`` pixels."""
    lines, line = [], ""
    for word in text.split(" "):
        wider = f"{line} {word}" if line else word
        if line and cv2.getTextSize(wider, cv2.FONT_HERSHEY_SIMPLEX, CAPTION_FONT, 1)[0][0] > width - 16:
            lines.append(line)
            wider = word
        line = wider
    return [*lines, line]


def step_image(step: FailureStep) -> np.ndarray:
    """One video frame ``[H, W, 3]`` uint8 RGB: the caption, the camera views, the BEV centred below."""
    views, bev = step_views(step)
    width = max(views.shape[1], bev.shape[1])
    lines = _caption_lines(step.caption, width)
    top = CAPTION_LINE * len(lines) + 8
    canvas = np.zeros((top + views.shape[0] + bev.shape[0], width, 3), np.uint8)
    for k, line in enumerate(lines):
        org = (8, CAPTION_LINE * (k + 1))
        cv2.putText(canvas, line, org, cv2.FONT_HERSHEY_SIMPLEX, CAPTION_FONT, CAPTION_COLOR, 1, cv2.LINE_AA)
    canvas[top : top + views.shape[0], : views.shape[1]] = views
    left = (width - bev.shape[1]) // 2
    canvas[top + views.shape[0] :, left : left + bev.shape[1]] = bev
    return canvas


def _fitted(image: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """``image`` cut or padded (black, bottom right) to ``shape``: a video has one frame size."""
    out = np.zeros(shape, np.uint8)
    h, w = min(shape[0], image.shape[0]), min(shape[1], image.shape[1])
    out[:h, :w] = image[:h, :w]
    return out


# --- writers --------------------------------------------------------------------------------------


def write_reel_mp4(steps: Iterable[FailureStep], path: Path, progress=None) -> Path:
    """``path`` (.mp4, MPEG-4 part 2), one second a step, written atomically."""
    partial = scratch_file(path, ".mp4")  # OpenCV picks the container by the extension
    writer, shape = None, None
    try:
        for step in steps:
            image = step_image(step)
            if writer is None:
                shape = (image.shape[0] + image.shape[0] % 2, image.shape[1] + image.shape[1] % 2, 3)  # even sizes
                writer = cv2.VideoWriter(str(partial), cv2.VideoWriter_fourcc(*"mp4v"), REEL_FPS, shape[1::-1])
                if not writer.isOpened():
                    raise UserError(f"{path}: OpenCV cannot write MPEG-4 video here")
            writer.write(np.ascontiguousarray(_fitted(image, shape)[:, :, ::-1]))
            if progress:
                progress()
        if writer is None:
            raise UserError(f"{path}: no failures to write")
        writer.release()
        writer = None
        os.replace(partial, path)
    finally:
        if writer is not None:
            writer.release()
        partial.unlink(missing_ok=True)
    return path


def reel_blueprint() -> rrb.Blueprint:
    """The caption above the 3D view and the BEV, the camera views below."""
    top = rrb.Horizontal(
        rrb.Spatial3DView(origin="/world", name="3D"), rrb.Spatial2DView(origin="/failure/bev", name="BEV"),
        column_shares=[2, 1],
    )  # fmt: skip
    caption_view = rrb.TextDocumentView(origin="/failure/caption", name="failure")
    cameras = rrb.Spatial2DView(origin="/failure/cameras", name="cameras")
    return rrb.Blueprint(rrb.Vertical(caption_view, top, cameras, row_shares=[1, 4, 2]), collapse_panels=True)


def _log_step(rec: rr.RecordingStream, step: FailureStep) -> None:
    """What a step adds to the frame's entities: the caption, the highlighted boxes in 3D, the
    related query's reference point, a results file's boxes, and the views with the highlight."""
    rec.log("/failure/caption", rr.TextDocument(step.caption, media_type=rr.MediaType.TEXT))  # names are not markdown
    marked = step.highlight.array()
    rec.log(
        "/world/ego/failure/boxes",
        _boxes(marked, np.zeros(len(marked), np.int64), list(step.highlight.names), step.highlight.colors()),
    )
    if step.result is None:  # a results file's boxes (a decoder's are log_frame's)
        boxes, scores, classes = step.predictions
        labels = [f"{CLASS_NAMES[int(c)]} {s:.2f}" for c, s in zip(classes, scores)]
        colors = _results_boxes(step)[1]
        rec.log(f"/world/ego/{slug(step.row['variant'])}/predictions", _boxes(boxes, classes, labels, colors))
    else:
        refs, _ = reference_points(step.result.trace, -1)
        query = refs[step.query][None] if 0 <= step.query < len(refs) else np.zeros((0, 3))
        rec.log("/world/ego/failure/query", rr.Points3D(query, colors=HIGHLIGHT_NEAR_COLOR[None], radii=0.3))
    views, bev = step_views(step)
    rec.log("/failure/cameras", rr.EncodedImage(contents=encode_jpeg(views, BEV_JPEG_QUALITY), media_type="image/jpeg"))
    rec.log("/failure/bev", rr.EncodedImage(contents=encode_jpeg(bev, BEV_JPEG_QUALITY), media_type="image/jpeg"))


def write_reel_rrd(steps: Iterable[FailureStep], path: Path, progress=None) -> Path:
    """``path`` (.rrd): per step, on the timeline ``failure`` (1 for the worst), the frame as the
    .rrd export logs it and the step's own entities under ``/failure`` and ``/world/ego/failure``;
    written atomically. The rig is logged once per log (static: logs of one rig, as a dataset's)."""
    partial = scratch_file(path)  # renamed into place when complete
    rec = rr.RecordingStream(APP_ID, recording_id=f"{APP_ID}-{path.stem}")
    try:
        rec.save(partial, default_blueprint=reel_blueprint())
        rigged, written = set(), 0
        for step in steps:
            if step.log.path not in rigged:
                log_static(rec, step.log)
                rigged.add(step.log.path)
            rec.set_time("failure", sequence=step.rank)
            results = {step.row["variant"]: step.result} if step.result is not None else {}
            log_frame(rec, step.log, step.position, results)
            _log_step(rec, step)
            written += 1
            if progress:
                progress()
        if not written:
            raise UserError(f"{path}: no failures to write")
        rec.flush()
        rec.disconnect()
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
    return path
