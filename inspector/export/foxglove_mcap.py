"""MCAP recordings (``.mcap``) of an inspection for Foxglove, which Rerun reads too, laid out as
Foxglove's nuScenes converter (foxglove/nuscenes2mcap) lays out a scene, with a Foxglove layout
(``.layout.json``) beside each.

Topics (camera names made safe, :func:`topic_names`; a variant spelled with dashes, ``none``
for vanilla):

- ``/tf`` ``FrameTransforms``: ``map`` -> ``base_link`` (the ego pose), ``base_link`` -> each
  camera (its mount, moved by its own pose where the log has per-camera poses) and ->
  ``LIDAR_TOP`` (the lidar mount);
- ``/<camera>/image_rect_compressed`` ``CompressedImage`` (the log's JPEG, unchanged),
  ``/<camera>/camera_info`` ``CameraCalibration`` (K, R = I, P = [K | 0]) and
  ``/<camera>/annotations`` ``ImageAnnotations`` (the ground truth's edges and class names);
- ``/LIDAR_TOP`` ``PointCloud`` (x, y, z, intensity in ``base_link``: the log keeps the sweep in
  the ego frame);
- ``/markers/annotations`` ``SceneUpdate``: a cube per ground-truth box (size x = length,
  y = width, z = height);
- per variant ``/<variant>/predictions`` (a cube and a label per prediction, class colour shaded
  by score, alpha = score), ``/<variant>/reference_points`` (``PointCloud`` coloured by source
  ray, with the query index), ``/<variant>/query_paths`` and ``/<variant>/rays`` (line lists),
  ``/<variant>/<camera>/annotations`` (its predictions and reference points on that camera),
  ``/<variant>/<camera>/prior_boxes`` (the 2D prior boxes) and, for each decoder block k = 1..L,
  ``/<variant>/layers/<k>/boxes`` and ``/<variant>/layers/<k>/reference_points``, so that a user
  switches blocks in Foxglove's topic list.

Every message is at its frame's timestamp (nanoseconds of the log's clock); each ``SceneUpdate``
deletes what its topic showed before. Nothing here draws: the geometry comes from the pure
builders the other views draw with (:mod:`inspector.frame_view`, :mod:`inspector.camera_views`),
and this module turns their arrays into messages.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path

import foxglove
import foxglove.layouts as fl
import numpy as np
from foxglove import channels
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import (
    CameraCalibration,
    Color,
    CompressedImage,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    ImageAnnotations,
    KeyValuePair,
    LinePrimitive,
    LinePrimitiveLineType,
    PackedElementField,
    PackedElementFieldNumericType,
    Point2,
    Point3,
    PointCloud,
    PointsAnnotation,
    PointsAnnotationType,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    TextAnnotation,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from inspector import decoder_scene as ds
from inspector.camera_views import project_points_to_camera
from inspector.colours import LABEL_COLOR
from inspector.export.formats import output_paths
from inspector.frame_view import DrawOptions, ResultDrawables, block_drawables, camera_overlays, result_drawables
from inspector.scene import class_colors, mosaic_order
from model.atomic import atomic_write_text, scratch_file
from model.classes import CLASS_NAMES
from model.data.log import Camera, Frame, Log
from model.detector.inspection import FrameResult, Inspection, frames_and_results
from model.detector.variants import slug
from model.errors import UserError
from model.geometry import quaternion_xyzw, yaw_quaternions_xyzw
from model.naming import unique_names

FIXED_FRAME = "map"
EGO_FRAME = "base_link"
LIDAR = "LIDAR_TOP"
GROUND_TRUTH = "/markers/annotations"
#: Foxglove's timestamps hold seconds in 32 bits, unsigned: 1970 to 2106 on a Unix clock.
MAX_SECONDS = 2**32
#: Ground-truth cubes are this opaque; a prediction's opacity is its score.
GT_ALPHA = 0.3
#: Line widths (pixels: drawn scale-invariant in 3D) and sizes of labels and points (pixels).
GT_EDGE_PX, PRED_EDGE_PX, PRIOR_EDGE_PX, RAY_PX, PATH_PX = 2.0, 1.0, 1.0, 1.5, 2.0
LABEL_PX, POINT_PX = 12.0, 4.0


# --- names ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TopicNames:
    """The frame ids and topic parts of one log's recording, made safe once: ``cameras`` the
    rig's camera names (rig order) as frame ids and topic parts, ``variants`` variant -> its
    topic prefix part."""

    cameras: tuple[str, ...]
    variants: dict[str, str]

    def image(self, camera: str) -> str:
        return f"/{camera}/image_rect_compressed"

    def calibration(self, camera: str) -> str:
        return f"/{camera}/camera_info"

    def annotations(self, camera: str, variant: str | None = None) -> str:
        """The ground truth's annotations of ``camera``, or with ``variant`` that variant's."""
        return f"/{camera}/annotations" if variant is None else f"/{self.variants[variant]}/{camera}/annotations"

    def prior_boxes(self, camera: str, variant: str) -> str:
        return f"/{self.variants[variant]}/{camera}/prior_boxes"

    def of_variant(self, variant: str, what: str) -> str:
        """``/<variant>/<what>``: ``predictions``, ``reference_points``, ``query_paths``, ``rays``."""
        return f"/{self.variants[variant]}/{what}"

    def of_block(self, variant: str, block: int, what: str) -> str:
        """``/<variant>/layers/<block + 1>/<what>`` (``boxes``, ``reference_points``) of decoder
        block ``block`` (from 0)."""
        return f"/{self.variants[variant]}/layers/{block + 1}/{what}"


def topic_names(camera_names: tuple[str, ...], variants: list[str], where: str = "cameras") -> TopicNames:
    """The names of a recording of a rig with ``camera_names`` (data from the log, ``where``)
    under ``variants``; a one-line error where two of either become the same name, or a camera
    the name of a frame or topic of the recording's own."""
    cameras = unique_names(list(camera_names), where, fallback="camera")
    taken = sorted(set(cameras) & {FIXED_FRAME, EGO_FRAME, LIDAR, GROUND_TRUTH.split("/")[1]})
    if taken:
        raise UserError(f"{where}: a camera named {taken[0]!r} would take the MCAP export's own frame or topic")
    parts = unique_names([slug(v) for v in variants], "--variants", fallback="variant")
    return TopicNames(tuple(cameras), dict(zip(variants, parts)))


def time_ns(seconds: float, where: str) -> int:
    """A log's time (seconds) as MCAP's nanoseconds; a one-line error (naming ``where``) for a
    time that Foxglove's timestamps cannot hold."""
    if not 0.0 <= seconds < MAX_SECONDS:
        raise UserError(f"{where}: timestamp {seconds} s; MCAP for Foxglove needs 0 <= t < 2^32 s")
    return round(seconds * 1e9)


def _stamp(ns: int) -> Timestamp:
    return Timestamp(ns // 10**9, ns % 10**9)


# --- messages from arrays ------------------------------------------------------------------------


@functools.lru_cache(maxsize=4096)
def _rgba(r: int, g: int, b: int, alpha: float = 1.0) -> Color:
    return Color(r=r / 255.0, g=g / 255.0, b=b / 255.0, a=alpha)


def _color(rgb, alpha: float = 1.0) -> Color:
    """The colour ``rgb`` (uint8) at opacity ``alpha`` (a message made once per colour)."""
    r, g, b = (int(c) for c in rgb)
    return _rgba(r, g, b, float(alpha))


def _colors(rgb: np.ndarray) -> list[Color]:
    """Opaque colours of ``rgb`` ``[N, 3]`` uint8."""
    return [_rgba(r, g, b) for r, g, b in np.asarray(rgb, np.uint8).reshape(-1, 3).tolist()]


def image_points(uv: np.ndarray) -> list[Point2]:
    """Camera pixels ``[N, 2]`` (pixel centres at integers, :mod:`inspector.camera_views`) in
    Foxglove's image coordinates, whose origin is the top-left corner of the top-left pixel."""
    return [Point2(x=u, y=v) for u, v in (np.asarray(uv, np.float64).reshape(-1, 2) + 0.5).tolist()]


def _points3(xyz: np.ndarray) -> list[Point3]:
    return [Point3(x=x, y=y, z=z) for x, y, z in np.asarray(xyz, np.float64).reshape(-1, 3).tolist()]


def _pose(rotation_xyzw, position) -> Pose:
    x, y, z, w = (float(q) for q in rotation_xyzw)
    px, py, pz = (float(p) for p in position)
    return Pose(position=Vector3(x=px, y=py, z=pz), orientation=Quaternion(x=x, y=y, z=z, w=w))


def frame_transform(parent: str, child: str, T: np.ndarray, stamp: Timestamp) -> FrameTransform:
    """``child``'s pose ``T`` [4, 4] in ``parent``."""
    (x, y, z, w), (tx, ty, tz) = quaternion_xyzw(T[:3, :3]), T[:3, 3]
    return FrameTransform(
        timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
        translation=Vector3(x=float(tx), y=float(ty), z=float(tz)),
        rotation=Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)),
    )  # fmt: skip


def frame_transforms(frame: Frame, cameras: tuple[str, ...], stamp: Timestamp) -> FrameTransforms:
    """The frame's ego pose in the world and its sensors on the ego (``cameras``: the frame ids
    of ``frame.rig.cameras``; this frame's mounts, moved by each camera's own pose)."""
    tree = [frame_transform(FIXED_FRAME, EGO_FRAME, frame.T_world_ego, stamp)]
    tree += [frame_transform(EGO_FRAME, name, c.T_ego_cam, stamp) for name, c in zip(cameras, frame.rig.cameras)]
    if frame.rig.T_ego_lidar is not None:
        tree.append(frame_transform(EGO_FRAME, LIDAR, frame.rig.T_ego_lidar, stamp))
    return FrameTransforms(transforms=tree)


def camera_calibration(camera: Camera, frame_id: str, stamp: Timestamp) -> CameraCalibration:
    """A rectified pinhole: ``K``, ``R = I``, ``P = [K | 0]``, no distortion."""
    K = np.asarray(camera.K, np.float64)
    P = np.concatenate([K, np.zeros((3, 1))], axis=1)
    return CameraCalibration(
        timestamp=stamp, frame_id=frame_id, width=int(camera.width), height=int(camera.height),
        distortion_model="plumb_bob", D=[0.0] * 5, K=K.ravel().tolist(), R=np.eye(3).ravel().tolist(),
        P=P.ravel().tolist(),
    )  # fmt: skip


_NUMERIC = {
    np.dtype("<f4"): PackedElementFieldNumericType.Float32,
    np.dtype("u1"): PackedElementFieldNumericType.Uint8,
    np.dtype("<u4"): PackedElementFieldNumericType.Uint32,
}


def point_cloud(points: np.ndarray, frame_id: str, stamp: Timestamp) -> PointCloud:
    """A ``PointCloud`` of a structured array ``[N]`` (its fields, in their order, become the
    cloud's: float32 ``x``, ``y``, ``z`` and any of float32, uint8 and uint32)."""
    fields = [
        PackedElementField(name=name, offset=offset, type=_NUMERIC[dtype])
        for name, (dtype, offset) in points.dtype.fields.items()
    ]
    return PointCloud(
        timestamp=stamp, frame_id=frame_id, pose=_pose((0, 0, 0, 1), (0, 0, 0)),
        point_stride=points.dtype.itemsize, fields=fields, data=np.ascontiguousarray(points).tobytes(),
    )  # fmt: skip


def lidar_points(points: np.ndarray) -> np.ndarray:
    """Lidar points ``[P, 4]`` (x, y, z, intensity) as a cloud's structured array."""
    dtype = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")])
    return np.ascontiguousarray(points[:, :4], np.float32).view(dtype).reshape(-1)


def query_points(points: np.ndarray, colors: np.ndarray) -> np.ndarray:
    """Reference points ``[Q, 3]`` with colours ``[Q, 3]`` uint8 as a cloud's structured array,
    each with its query index (what a click on it shows)."""
    dtype = np.dtype(
        [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
         ("alpha", "u1"), ("query", "<u4")]
    )  # fmt: skip
    out = np.zeros(len(points), dtype)
    out["x"], out["y"], out["z"] = np.asarray(points, np.float32).reshape(-1, 3).T
    out["red"], out["green"], out["blue"] = np.asarray(colors, np.uint8).reshape(-1, 3).T
    out["alpha"] = 255
    out["query"] = np.arange(len(points))
    return out


def box_entities(
    boxes: np.ndarray, colors: np.ndarray, alphas: np.ndarray, stamp: Timestamp,
    labels: list[str] | None = None, metadata: list[dict[str, str]] | None = None,
) -> list[SceneEntity]:  # fmt: skip
    """One entity per box ``[N, 7]`` (ego frame): its cube (size x = length, y = width,
    z = height) in ``colors`` [N, 3] uint8 at ``alphas`` [N], and with ``labels`` a label over it."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    quats = yaw_quaternions_xyzw(boxes[:, 6])
    entities = []
    for i, (box, q, rgb, alpha) in enumerate(zip(boxes, quats, colors, alphas)):
        l, w, h = (float(s) for s in box[3:6])
        cube = CubePrimitive(pose=_pose(q, box[:3]), size=Vector3(x=l, y=w, z=h), color=_color(rgb, alpha))
        texts = []
        if labels is not None:
            top = (box[0], box[1], box[2] + h / 2)
            texts = [
                TextPrimitive(
                    pose=_pose((0, 0, 0, 1), top), billboard=True, font_size=LABEL_PX, scale_invariant=True,
                    color=_color(LABEL_COLOR), text=labels[i],
                )
            ]  # fmt: skip
        meta = [KeyValuePair(key=k, value=v) for k, v in (metadata[i] if metadata else {}).items()]
        entities.append(
            SceneEntity(timestamp=stamp, frame_id=EGO_FRAME, id=f"box-{i}", cubes=[cube], texts=texts, metadata=meta)
        )
    return entities


def line_entity(entity_id: str, segments: np.ndarray, colors: np.ndarray, px: float, stamp: Timestamp) -> SceneEntity:
    """Segments ``[S, 2, 3]`` (metres, ego frame) with per-end colours ``[S, 2, 3]`` uint8 as one
    line list, ``px`` pixels wide."""
    ends = np.asarray(segments, np.float64).reshape(-1, 3)
    line = LinePrimitive(
        type=LinePrimitiveLineType.LineList, pose=_pose((0, 0, 0, 1), (0, 0, 0)), thickness=px, scale_invariant=True,
        points=_points3(ends), colors=_colors(colors),
    )  # fmt: skip
    return SceneEntity(timestamp=stamp, frame_id=EGO_FRAME, id=entity_id, lines=[line] if len(ends) else [])


def scene_update(entities: list[SceneEntity], stamp: Timestamp) -> SceneUpdate:
    """``entities`` in place of whatever the topic showed before ``stamp``."""
    deletion = SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletionType.All)
    return SceneUpdate(deletions=[deletion], entities=entities)


def edge_annotations(edges: np.ndarray, colors: np.ndarray, px: float, stamp: Timestamp) -> list[PointsAnnotation]:
    """Image segments ``[E, 2, 2]`` (pixels) with colours ``[E, 3]`` uint8: one line list per colour."""
    edges, colors = np.asarray(edges, np.float64).reshape(-1, 2, 2), np.asarray(colors, np.uint8).reshape(-1, 3)
    unique, inverse = np.unique(colors, axis=0, return_inverse=True)
    return [
        PointsAnnotation(
            timestamp=stamp, type=PointsAnnotationType.LineList, outline_color=_color(rgb), thickness=px,
            points=image_points(edges[inverse.reshape(-1) == k]),
        )
        for k, rgb in enumerate(unique)
    ]  # fmt: skip


def rectangle_annotations(xyxy: np.ndarray, colors: np.ndarray, px: float, stamp: Timestamp) -> list[PointsAnnotation]:
    """Boxes ``[P, 4]`` (x0, y0, x1, y1 pixels) with colours ``[P, 3]`` as closed outlines."""
    return [
        PointsAnnotation(
            timestamp=stamp, type=PointsAnnotationType.LineLoop, outline_color=_color(rgb), thickness=px,
            points=image_points([(x0, y0), (x1, y0), (x1, y1), (x0, y1)]),
        )
        for (x0, y0, x1, y1), rgb in zip(np.asarray(xyxy, np.float64).reshape(-1, 4), colors)
    ]  # fmt: skip


def point_annotations(uv: np.ndarray, colors: np.ndarray, stamp: Timestamp) -> list[PointsAnnotation]:
    """Image points ``[N, 2]`` (pixels) with colours ``[N, 3]``, :data:`POINT_PX` wide."""
    if not len(uv):
        return []
    return [
        PointsAnnotation(
            timestamp=stamp, type=PointsAnnotationType.Points, thickness=POINT_PX,
            points=image_points(uv), outline_colors=_colors(colors),
        )
    ]  # fmt: skip


def box_labels(boxes: np.ndarray, labels: list[str], camera: Camera, stamp: Timestamp) -> list[TextAnnotation]:
    """``labels`` of boxes ``[N, 7]`` (ego frame) at the centre of each box's top in ``camera``,
    for the boxes whose top centre it sees."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    tops = boxes[:, :3] + np.outer(boxes[:, 5] / 2, [0.0, 0.0, 1.0])
    uv, inside = project_points_to_camera(tops, camera)
    shown = np.flatnonzero(inside)
    return [
        TextAnnotation(
            timestamp=stamp, position=at, text=labels[i], font_size=LABEL_PX, text_color=_color(LABEL_COLOR),
            background_color=Color(r=0, g=0, b=0, a=0.5),
        )
        for i, at in zip(shown, image_points(uv[shown]))
    ]  # fmt: skip


def class_labels(classes: np.ndarray, scores: np.ndarray | None = None) -> list[str]:
    """``vehicle``, or with ``scores`` ``vehicle 0.87``, per box."""
    names = [CLASS_NAMES[int(c)] for c in classes]
    return names if scores is None else [f"{n} {s:.2f}" for n, s in zip(names, scores)]


# --- one frame -----------------------------------------------------------------------------------


class Recording:
    """The channels of one MCAP file: a typed channel per topic, opened on its first message."""

    def __init__(self, context: foxglove.Context):
        self.context = context
        self.channels: dict = {}

    def log(self, topic: str, message, ns: int) -> None:
        channel = self.channels.get(topic)
        if channel is None:
            kind = getattr(channels, f"{type(message).__name__}Channel")
            channel = self.channels[topic] = kind(topic, context=self.context)
        channel.log(message, log_time=ns)


def log_sensors(rec: Recording, frame: Frame, names: TopicNames, ns: int) -> None:
    """The frame's transforms, images, calibrations, lidar and ground truth (3D and on each camera)."""
    stamp = _stamp(ns)
    rec.log("/tf", frame_transforms(frame, names.cameras, stamp), ns)
    options = DrawOptions()
    for i, (name, cam) in enumerate(zip(names.cameras, frame.rig.cameras)):
        image = CompressedImage(timestamp=stamp, frame_id=name, data=frame.jpeg(cam.name), format="jpeg")
        rec.log(names.image(name), image, ns)
        rec.log(names.calibration(name), camera_calibration(cam, name, stamp), ns)
        layers = camera_overlays(frame, i, None, options, gt=True)
        gt = ImageAnnotations(
            points=edge_annotations(layers.gt_edges, layers.gt_colors, GT_EDGE_PX, stamp),
            texts=box_labels(frame.boxes, class_labels(frame.classes), cam, stamp),
        )
        rec.log(names.annotations(name), gt, ns)
    points = frame.lidar()
    if points is not None:
        rec.log(f"/{LIDAR}", point_cloud(lidar_points(points), EGO_FRAME, stamp), ns)
    alphas = np.full(len(frame.boxes), GT_ALPHA)
    metadata = [{"class": n, "track_id": str(int(t))} for n, t in zip(class_labels(frame.classes), frame.track_ids)]
    boxes = box_entities(frame.boxes, class_colors(frame.classes), alphas, stamp, metadata=metadata)
    rec.log(GROUND_TRUTH, scene_update(boxes, stamp), ns)


def prediction_entities(drawn: ResultDrawables, stamp: Timestamp) -> list[SceneEntity]:
    """The shown predictions as cubes: shaded class colours, opacity = score, labelled."""
    pred = drawn.pred
    metadata = [
        {"class": n, "score": f"{s:.4f}", "query": str(int(q))}
        for n, s, q in zip(class_labels(pred["classes"]), pred["scores"], pred["queries"])
    ]
    labels = class_labels(pred["classes"], pred["scores"])
    return box_entities(pred["boxes"], drawn.pred_colors, pred["scores"], stamp, labels, metadata)


def log_variant(rec: Recording, frame: Frame, names: TopicNames, variant: str, result: FrameResult, ns: int) -> None:
    """One variant's decoder output on the frame: predictions, reference points, the paths of
    the shown predictions' queries through the blocks, the rays, each block's boxes and points,
    and on each camera its predictions, reference points and 2D prior boxes."""
    stamp = _stamp(ns)
    options = DrawOptions()
    drawn = result_drawables(frame, result, options)
    rec.log(names.of_variant(variant, "predictions"), scene_update(prediction_entities(drawn, stamp), stamp), ns)
    refs = point_cloud(query_points(drawn.refs, drawn.ref_colors), EGO_FRAME, stamp)
    rec.log(names.of_variant(variant, "reference_points"), refs, ns)
    paths = line_entity("paths", *ds.query_paths(result.trace, drawn.pred["queries"], drawn.layer), PATH_PX, stamp)
    rec.log(names.of_variant(variant, "query_paths"), scene_update([paths], stamp), ns)
    rays = line_entity("rays", drawn.rays, drawn.ray_colors, RAY_PX, stamp)
    rec.log(names.of_variant(variant, "rays"), scene_update([rays], stamp), ns)
    for k in range(len(result.trace.layers)):
        block = block_drawables(drawn, k, options)
        boxes = box_entities(block.pred["boxes"], block.pred_colors, block.pred["scores"], stamp)
        rec.log(names.of_block(variant, k, "boxes"), scene_update(boxes, stamp), ns)
        points = point_cloud(query_points(block.refs, block.ref_colors), EGO_FRAME, stamp)
        rec.log(names.of_block(variant, k, "reference_points"), points, ns)
    labels = class_labels(drawn.pred["classes"], drawn.pred["scores"])
    for i, (name, cam) in enumerate(zip(names.cameras, frame.rig.cameras)):
        layers = camera_overlays(frame, i, drawn, options, gt=False)
        shown = ImageAnnotations(
            points=edge_annotations(layers.pred_edges, layers.pred_colors, PRED_EDGE_PX, stamp)
            + point_annotations(layers.points, layers.point_colors, stamp),
            texts=box_labels(drawn.pred["boxes"], labels, cam, stamp),
        )
        rec.log(names.annotations(name, variant), shown, ns)
        priors = rectangle_annotations(layers.prior_boxes, layers.prior_colors, PRIOR_EDGE_PX, stamp)
        rec.log(names.prior_boxes(name, variant), ImageAnnotations(points=priors), ns)


# --- the layout ----------------------------------------------------------------------------------


def _three_d(names: TopicNames, title: str, camera: fl.ThreeDeeCameraState) -> fl.ThreeDeePanel:
    """A 3D panel that follows the ego, showing the lidar, the ground truth and the first
    variant's drawings (the other variants' and the blocks' topics are listed, hidden)."""
    shown = next(iter(names.variants), None)
    topics: dict = {
        f"/{LIDAR}": fl.BaseRendererPointCloudTopicSettings(
            visible=True, point_size=2.0, color_mode="colormap", color_field="z", color_map="turbo"
        ),
        GROUND_TRUTH: fl.BaseRendererSceneUpdateTopicSettings(visible=True, show_outlines=True),
    }
    for variant in names.variants:
        for what in ("predictions", "query_paths", "rays"):
            topics[names.of_variant(variant, what)] = fl.BaseRendererSceneUpdateTopicSettings(
                visible=variant == shown, show_outlines=True
            )
        topics[names.of_variant(variant, "reference_points")] = fl.BaseRendererPointCloudTopicSettings(
            visible=variant == shown, point_size=POINT_PX, color_mode="rgba-fields"
        )
    config = fl.ThreeDeeConfig(
        follow_tf=EGO_FRAME, follow_mode="follow-pose", fixed_frame=FIXED_FRAME, camera_state=camera, topics=topics
    )
    return fl.ThreeDeePanel(title=title, config=config)


def _camera(names: TopicNames, camera: str, title: str) -> fl.ImagePanel:
    """A camera's image with the ground truth, and the first variant's drawings and prior boxes."""
    shown = next(iter(names.variants), None)
    annotations = {names.annotations(camera): fl.ImageAnnotationSettings(visible=True)}
    for variant in names.variants:
        for topic in (names.annotations(camera, variant), names.prior_boxes(camera, variant)):
            annotations[topic] = fl.ImageAnnotationSettings(visible=variant == shown)
    mode = fl.ImageModeConfig(
        image_topic=names.image(camera), calibration_topic=names.calibration(camera), annotations=annotations
    )
    return fl.ImagePanel(title=title, config=fl.ImageConfig(image_mode=mode))


def layout(names: TopicNames, titles: tuple[str, ...]) -> fl.Layout:
    """The 3D view beside a top view (the 3D panel looking straight down, like the BEV) above the
    cameras in mosaic order, three a row; ``titles`` the cameras' names as the log gives them."""
    behind = fl.ThreeDeeCameraState(perspective=True, distance=45.0, phi=55.0, theta_offset=0.0)
    above = fl.ThreeDeeCameraState(perspective=False, distance=110.0)
    top = fl.SplitContainer(
        direction="row",
        items=[
            fl.SplitItem(proportion=2, content=_three_d(names, "3D", behind)),
            fl.SplitItem(proportion=1, content=_three_d(names, "top view", above)),
        ],
    )
    order = mosaic_order(titles)
    cameras = [_camera(names, names.cameras[i], titles[i]) for i in order]
    rows = [
        fl.SplitContainer(direction="row", items=[fl.SplitItem(content=c) for c in cameras[i : i + 3]])
        for i in range(0, len(cameras), 3)
    ]
    items = [fl.SplitItem(proportion=2, content=top)] + [fl.SplitItem(content=r) for r in rows]
    return fl.Layout(content=fl.SplitContainer(direction="column", items=items))


# --- the export ----------------------------------------------------------------------------------


def write_recording(
    log: Log, inspection: Inspection | None, variants: list[str], names: TopicNames, path: Path, progress=None
) -> None:
    """Every frame of ``log`` under ``variants`` into the MCAP file ``path`` (zstd chunks)."""
    times = [time_ns(f.timestamp, f"{log.path}: frames[{i}]") for i, f in enumerate(log.frames)]
    context = foxglove.Context()
    options = MCAPWriteOptions(compression=MCAPCompression.Zstd)
    with foxglove.open_mcap(path, allow_overwrite=True, context=context, writer_options=options):
        rec = Recording(context)
        for ns, (frame, results) in zip(times, frames_and_results(inspection, log.frames, variants, layers=True)):
            log_sensors(rec, frame, names, ns)
            for variant, result in results.items():
                log_variant(rec, frame, names, variant, result, ns)
            if progress:
                progress()


def export_mcap(
    logs: list[Log], inspection: Inspection | None, variants: list[str], out: Path, progress=None
) -> list[Path]:
    """One ``<log>.mcap`` per log in the folder ``out``, every variant in it, and its Foxglove
    layout ``<log>.layout.json`` beside it; ``progress()`` after each frame."""
    written = []
    Path(out).mkdir(parents=True, exist_ok=True)
    for log in logs:
        path, layout_path = output_paths("mcap", [log.name], variants, Path(out))
        names = topic_names(log.rig.camera_names, variants, f"{log.path}: cameras")
        partial = scratch_file(path)  # renamed into place when complete
        try:
            write_recording(log, inspection, variants, names, partial, progress)
            os.replace(partial, path)
        finally:
            partial.unlink(missing_ok=True)
        atomic_write_text(layout_path, layout(names, log.rig.camera_names).to_json())
        written += [path, layout_path]
    return written
