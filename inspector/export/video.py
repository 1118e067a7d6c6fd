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
from inspector.export.naming import output_name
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


def write_video(log: Log, inspection: Inspection | None, variant: str | None, path: Path, progress=None) -> Path:
    """``path`` (.mp4, MPEG-4 part 2) of every frame of ``log``, written atomically."""
    path = Path(path)
    partial = scratch_file(path, ".mp4")  # OpenCV picks the container by the extension
    writer = None
    try:
        for frame, results in frames_and_results(inspection, log.frames, [variant] if variant else []):
            result = results.get(variant)
            image = composite(frame, result, variant, DrawOptions())
            if writer is None:
                h, w = image.shape[:2]
                writer = cv2.VideoWriter(str(partial), cv2.VideoWriter_fourcc(*"mp4v"), frame_rate(log), (w, h))
                if not writer.isOpened():
                    raise UserError(f"{path}: OpenCV cannot write MPEG-4 video here")
            writer.write(np.ascontiguousarray(image[:, :, ::-1]))
            if progress:
                progress()
        writer.release()
        writer = None
        os.replace(partial, path)
    finally:
        if writer is not None:
            writer.release()
        partial.unlink(missing_ok=True)
    return path


def export_mp4(
    logs: list[Log], inspection: Inspection | None, variants: list[str], out: Path, progress=None
) -> list[Path]:
    """One ``<log>-<variant>.mp4`` per log and variant in ``out``."""
    Path(out).mkdir(parents=True, exist_ok=True)
    written = []
    for log in logs:
        for variant in variants or [None]:
            name = output_name(log.name, variant, ".mp4")
            written.append(write_video(log, inspection, variant, Path(out) / name, progress))
    return written
