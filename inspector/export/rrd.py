"""Rerun recordings (``.rrd``) of an inspection: the rig, the ground truth and, per variant, the
predictions, reference points, rays, the decoder layers and per-frame metrics.

Entity tree (it mirrors the physical rig):

- ``/world/ego`` the ego pose per frame; ``/world/ego/<camera>`` its mount (static), ``Pinhole`` and
  the JPEG of each frame; ``/world/ego/lidar``; ``/world/ego/ground_truth``;
- ``/world/ego/<variant>/predictions``, ``.../reference_points``, ``.../rays`` (variant spelled
  with dashes, ``none`` for vanilla) and ``.../layers/<k>/boxes`` and ``.../layers/<k>/reference_points``
  for each decoder block, so the refinement can be scrubbed in the viewer's entity tree;
- ``/bev/<variant>`` the BEV image; ``/metrics/<variant>/{tp,fp,misses}`` scalars.

Timelines: ``frame`` (the log's frame index) and ``time`` (the log's timestamps). An annotation
context names and colours the classes; the blueprint lays out the 3D view, the BEV and the six
camera views. Nothing here draws: geometry comes from the pure builders.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from inspector import decoder_scene as ds
from inspector.colours import CLASS_COLORS
from inspector.export.formats import output_paths
from inspector.frame_view import DrawOptions, bev_view, result_drawables, shown_predictions
from inspector.scene import lidar_colors, mosaic_order
from model.atomic import scratch_file
from model.classes import CLASS_NAMES
from model.data.codecs import encode_jpeg
from model.data.log import Log
from model.detector.inspection import FrameResult, Inspection, frames_and_results
from model.detector.variants import slug
from model.geometry import quaternion_xyzw, yaw_quaternions_xyzw

APP_ID = "priorlens"
BEV_JPEG_QUALITY = 85


def blueprint(camera_names: tuple[str, ...], variants: list[str]) -> rrb.Blueprint:
    """The 3D view and the BEV side by side above the six cameras (front row, back row)."""
    order = [camera_names[i] for i in mosaic_order(camera_names)]
    cams = [rrb.Spatial2DView(origin=camera_path(name), name=name) for name in order]
    bevs = [rrb.Spatial2DView(origin=f"/bev/{slug(v)}", name=f"BEV {v}") for v in variants]
    top = rrb.Horizontal(
        rrb.Spatial3DView(origin="/world", name="3D"), *(bevs or []), column_shares=[2, *[1] * len(bevs)]
    )
    rows = [rrb.Horizontal(*cams[i : i + 3]) for i in range(0, len(cams), 3)]
    metrics = rrb.TimeSeriesView(origin="/metrics", name="frame metrics")
    return rrb.Blueprint(rrb.Vertical(top, *rows, metrics, row_shares=[3, *[1] * len(rows), 1]), collapse_panels=True)


def camera_path(name: str) -> str:
    """The entity of camera ``name`` (data from the log): one part under ``/world/ego``, escaped,
    so a ``/`` in a name never makes a path of its own."""
    return f"/world/ego/{rr.escape_entity_path_part(name)}"


def _boxes(boxes: np.ndarray, classes: np.ndarray, labels: list[str] | None = None, colors=None) -> rr.Boxes3D:
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    quats = yaw_quaternions_xyzw(boxes[:, 6])
    return rr.Boxes3D(
        centers=boxes[:, :3], half_sizes=boxes[:, 3:6] / 2, quaternions=quats, class_ids=np.asarray(classes),
        labels=labels, colors=colors,
    )  # fmt: skip


def _transform(T: np.ndarray) -> rr.Transform3D:
    return rr.Transform3D(translation=T[:3, 3], quaternion=quaternion_xyzw(T[:3, :3]))


def log_static(rec: rr.RecordingStream, log: Log) -> None:
    """The class annotation context, the world's axes and each camera's mount and intrinsics (the
    mount is logged a frame instead where cameras fire at their own times: Rerun's static data
    would hide the per-frame pose)."""
    rec.log(
        "/",
        rr.AnnotationContext([(i, name, tuple(int(c) for c in CLASS_COLORS[i])) for i, name in enumerate(CLASS_NAMES)]),
        static=True,
    )
    rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    posed = any(frame.camera_poses for frame in log.frames)
    for cam in log.rig.cameras:
        path = camera_path(cam.name)
        if not posed:
            rec.log(path, _transform(cam.T_ego_cam), static=True)
        rec.log(
            path,
            rr.Pinhole(image_from_camera=cam.K, resolution=[cam.width, cam.height], camera_xyz=rr.ViewCoordinates.RDF),
            static=True,
        )


def log_frame(rec: rr.RecordingStream, log: Log, index: int, results: dict[str, FrameResult]) -> None:
    """One frame: ego pose, images, lidar, ground truth and each variant's decoder output
    (``results``: variant -> its :class:`FrameResult` on this frame)."""
    frame = log.frames[index]
    rec.set_time("frame", sequence=frame.index)
    rec.set_time("time", duration=float(frame.timestamp))
    rec.log("/world/ego", _transform(frame.T_world_ego))
    for cam in frame.rig.cameras:
        if frame.camera_poses:  # the camera at its own time, seen from the frame's ego
            rec.log(camera_path(cam.name), _transform(cam.T_ego_cam))
        jpeg = frame.jpeg(cam.name)
        rec.log(camera_path(cam.name), rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))
    points = frame.lidar()
    if points is not None:
        rec.log("/world/ego/lidar", rr.Points3D(points[:, :3], colors=lidar_colors(points), radii=0.04))
    rec.log("/world/ego/ground_truth", _boxes(frame.boxes, frame.classes))
    for variant, result in results.items():
        base = f"/world/ego/{slug(variant)}"
        options = DrawOptions()
        drawn = result_drawables(frame, result, options)
        pred = drawn.pred
        labels = [f"{CLASS_NAMES[int(c)]} {s:.2f}" for c, s in zip(pred["classes"], pred["scores"])]
        rec.log(f"{base}/predictions", _boxes(pred["boxes"], pred["classes"], labels, drawn.pred_colors))
        ref_colors = drawn.ref_colors
        rec.log(f"{base}/reference_points", rr.Points3D(drawn.refs, colors=ref_colors, radii=0.12))
        rec.log(f"{base}/rays", rr.LineStrips3D(drawn.rays, colors=drawn.ray_colors[:, 0], radii=0.02))
        for k in range(len(result.trace.layers)):
            layer = shown_predictions(result, DrawOptions(layer=k))
            rec.log(f"{base}/layers/{k + 1}/boxes", _boxes(layer["boxes"], layer["classes"]))
            refs_k, _ = ds.reference_points(result.trace, k)
            rec.log(f"{base}/layers/{k + 1}/reference_points", rr.Points3D(refs_k, colors=ref_colors, radii=0.1))
        # Encoded here (OpenCV leaves Python's lock meanwhile) rather than by rr.Image.compress,
        # which copies the picture into Arrow first.
        bev = encode_jpeg(bev_view(frame, drawn, options), BEV_JPEG_QUALITY)
        rec.log(f"/bev/{slug(variant)}", rr.EncodedImage(contents=bev, media_type="image/jpeg"))
        outcomes = result.outcomes(frame, options.min_score)
        for name, value in (
            ("tp", (outcomes["pred_match"] >= 0).sum()),
            ("fp", (outcomes["pred_match"] == -1).sum()),
            ("misses", (outcomes["gt_match"] == -1).sum()),
        ):
            rec.log(f"/metrics/{slug(variant)}/{name}", rr.Scalars(float(value)))


def export_rrd(
    logs: list[Log], inspection: Inspection | None, variants: list[str], out: Path, progress=None
) -> list[Path]:
    """One ``.rrd`` per log in the folder ``out`` (``<log>.rrd``); ``progress()`` after each frame."""
    written = []
    Path(out).mkdir(parents=True, exist_ok=True)
    for log in logs:
        path = output_paths("rrd", [log.name], variants, Path(out))[0]
        partial = scratch_file(path)  # renamed into place when complete
        rec = rr.RecordingStream(APP_ID, recording_id=f"{APP_ID}-{log.name}")
        try:
            rec.save(partial, default_blueprint=blueprint(log.rig.camera_names, variants))
            log_static(rec, log)
            for i, (_, results) in enumerate(frames_and_results(inspection, log.frames, variants, layers=True)):
                log_frame(rec, log, i, results)
                if progress:
                    progress()
            rec.flush()
            rec.disconnect()
            os.replace(partial, path)
        finally:
            partial.unlink(missing_ok=True)
        written.append(path)
    return written
