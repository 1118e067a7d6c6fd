"""``.mp4`` video of an inspection: per frame the six camera views above the bird's-eye view and
a caption, composited with OpenCV at the log's frame rate. Drawn by :mod:`inspector.frame_view`,
as in the live app.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from inspector.colours import CAPTION_COLOR
from inspector.export.formats import output_paths
from inspector.frame_view import DrawOptions, bev_view, camera_tiles, camera_views, result_drawables
from model.atomic import scratch_file
from model.data.log import Frame, Log
from model.detector.inspection import FrameResult, Inspection, frames_and_results
from model.detector.variants import label as variant_label
from model.errors import UserError

CAPTION_HEIGHT = 28


def frame_rate(log: Log) -> float:
    """Frames per second from the log's timestamps (2 Hz when they do not advance)."""
    if len(log) < 2:
        return 2.0
    period = (log.frames[-1].timestamp - log.frames[0].timestamp) / (len(log) - 1)
    return 1.0 / period if period > 0 else 2.0


def composite(frame: Frame, result: FrameResult | None, variant: str | None, options: DrawOptions) -> np.ndarray:
    """One video frame ``[H, W, 3]`` uint8 RGB: a caption, the camera views, the BEV centred below."""
    images = [frame.image(c.name) for c in frame.rig.cameras]
    drawn = result_drawables(frame, result, options)
    views = camera_views(frame, images, camera_tiles(frame, images), drawn, options)
    bev = bev_view(frame, drawn, options)
    width = max(views.shape[1], bev.shape[1])
    canvas = np.zeros((CAPTION_HEIGHT + views.shape[0] + bev.shape[0], width, 3), np.uint8)
    canvas[CAPTION_HEIGHT : CAPTION_HEIGHT + views.shape[0], : views.shape[1]] = views
    left = (width - bev.shape[1]) // 2
    canvas[CAPTION_HEIGHT + views.shape[0] :, left : left + bev.shape[1]] = bev
    label = variant_label(variant) if variant else "ground truth"
    text = f"{frame.log_dir.name}  frame {frame.index}  t = {frame.timestamp:.1f} s  {label}"
    cv2.putText(canvas, text, (8, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.55, CAPTION_COLOR, 1, cv2.LINE_AA)
    if canvas.shape[0] % 2:  # codecs like even sizes
        canvas = np.concatenate([canvas, np.zeros((1, width, 3), np.uint8)])
    return canvas


def write_videos(
    log: Log, inspection: Inspection | None, variants: list[str | None], paths: list[Path], progress=None
) -> list[Path]:
    """``paths[i]`` (.mp4, MPEG-4 part 2) of every frame of ``log`` under ``variants[i]`` (None:
    the ground truth alone), all in one pass over the log, so that each frame's backbone runs once
    for every variant; each file is written atomically. ``progress()`` after each video frame."""
    paths = [Path(p) for p in paths]
    partials = [scratch_file(p, ".mp4") for p in paths]  # OpenCV picks the container by the extension
    writers: list = [None] * len(paths)
    try:
        for frame, results in frames_and_results(inspection, log.frames, [v for v in variants if v]):
            for i, variant in enumerate(variants):
                image = composite(frame, results.get(variant), variant, DrawOptions())
                if writers[i] is None:
                    h, w = image.shape[:2]
                    fourcc = cv2.VideoWriter_fourcc(*"mp4v")
                    writers[i] = cv2.VideoWriter(str(partials[i]), fourcc, frame_rate(log), (w, h))
                    if not writers[i].isOpened():
                        raise UserError(f"{paths[i]}: OpenCV cannot write MPEG-4 video here")
                writers[i].write(np.ascontiguousarray(image[:, :, ::-1]))
                if progress:
                    progress()
        if any(writer is None for writer in writers):
            raise UserError(f"{log.path}: the log has no frames to write")
        for i, writer in enumerate(writers):
            writer.release()
            writers[i] = None
        for partial, path in zip(partials, paths):
            os.replace(partial, path)
    finally:
        for writer in writers:
            if writer is not None:
                writer.release()
        for partial in partials:
            partial.unlink(missing_ok=True)
    return paths


def export_mp4(
    logs: list[Log], inspection: Inspection | None, variants: list[str], out: Path, progress=None
) -> list[Path]:
    """One ``<log>-<variant>.mp4`` per log and variant in ``out``."""
    Path(out).mkdir(parents=True, exist_ok=True)
    written = []
    for log in logs:
        shown = variants or [None]
        paths = output_paths("mp4", [log.name], variants, Path(out))
        written += write_videos(log, inspection, shown, paths, progress)
    return written
