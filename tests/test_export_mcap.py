"""The MCAP export read back with the mcap reader and the protobuf decoders of its own schemas:
its channels, a message per frame and topic, the log's poses, intrinsics, boxes, lidar and JPEGs
as they are, each variant's drawings as the inspector computes them, its Foxglove layout, and
what Rerun's MCAP import makes of it."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from inspector.cli import main
from inspector.export.foxglove_mcap import export_mcap, time_ns, topic_names
from inspector.frame_view import DrawOptions, block_drawables, camera_overlays, result_drawables
from model.data.log import read_log
from model.detector.inspection import Inspection
from model.detector.kinds import files_by_kind, open_files
from model.detector.zoo import SAMPLE_LOGS
from model.errors import UserError
from model.geometry import rotation_from_wxyz, wrap_yaw
from tests.conftest import write_small_zoo, write_tiny_log
from tests.support import truth_as_results, write_ray_trace

DECODERS = ("none", "feat,loc,query")
VARIANTS = [*DECODERS, "traced", "truth"]
CAMERAS = ("CAM_FRONT", "CAM_BACK")
TOL = 1e-5


def read_mcap(path: Path):
    """The file's summary and its decoded messages by topic, in log order: ``(log_time, message)``."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    messages = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            messages[channel.topic].append((message.log_time, decoded))
    return summary, messages


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """The tiny log exported under two small untrained decoders, a trace file of queries on a
    camera ray and the log's truth as a results file (what draws predictions and rays without
    training), the inspection that ran them (float32, as the comparisons need) and the file read
    back. The 2D priors are the ground truth's (the oracle's): the untrained backbone finds no
    boxes, which would leave the prior boxes and the decoders' rays undrawn."""
    root = tmp_path_factory.mktemp("mcap")
    log = read_log(write_tiny_log(root / "tiny"))
    zoo = write_small_zoo(root / "zoo", DECODERS)
    trace, _ = write_ray_trace(root / "trace.safetensors", log)
    truth = root / "truth.json"
    truth.write_text(json.dumps(truth_as_results(log)))
    plugged = open_files(files_by_kind(results={"truth": str(truth)}, traces={"traced": str(trace)}), [log])
    inspection = Inspection(zoo / "backbone", zoo, plugged)
    inspection.source = inspection.oracle
    written = export_mcap([log], inspection, VARIANTS, root / "out")
    assert [p.name for p in written] == ["tiny.mcap", "tiny.layout.json"]
    summary, messages = read_mcap(written[0])
    return {"log": log, "inspection": inspection, "paths": written, "summary": summary, "messages": messages}


def _sensor_topics(cameras=CAMERAS) -> dict[str, str]:
    topics = {"/tf": "foxglove.FrameTransforms", "/LIDAR_TOP": "foxglove.PointCloud"}
    topics["/markers/annotations"] = "foxglove.SceneUpdate"
    for cam in cameras:
        topics[f"/{cam}/image_rect_compressed"] = "foxglove.CompressedImage"
        topics[f"/{cam}/camera_info"] = "foxglove.CameraCalibration"
        topics[f"/{cam}/annotations"] = "foxglove.ImageAnnotations"
    return topics


def _variant_topics(variant: str, blocks: int) -> dict[str, str]:
    v = variant.replace(",", "-")
    topics = {f"/{v}/{w}": "foxglove.SceneUpdate" for w in ("predictions", "query_paths", "rays")}
    topics[f"/{v}/reference_points"] = "foxglove.PointCloud"
    for cam in CAMERAS:
        topics[f"/{v}/{cam}/annotations"] = topics[f"/{v}/{cam}/prior_boxes"] = "foxglove.ImageAnnotations"
    for k in range(1, blocks + 1):
        topics[f"/{v}/layers/{k}/boxes"] = "foxglove.SceneUpdate"
        topics[f"/{v}/layers/{k}/reference_points"] = "foxglove.PointCloud"
    return topics


def _matrix(translation, rotation) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation_from_wxyz([rotation.w, rotation.x, rotation.y, rotation.z])
    T[:3, 3] = [translation.x, translation.y, translation.z]
    return T


def _cubes(update) -> np.ndarray:
    """The cubes of a decoded SceneUpdate as boxes ``[N, 7]`` (x, y, z, l, w, h, yaw) and RGBA ``[N, 4]``."""
    cubes = [c for e in update.entities for c in e.cubes]
    boxes = [
        [c.pose.position.x, c.pose.position.y, c.pose.position.z, c.size.x, c.size.y, c.size.z,
         2 * np.arctan2(c.pose.orientation.z, c.pose.orientation.w)]
        for c in cubes
    ]  # fmt: skip
    rgba = [[c.color.r, c.color.g, c.color.b, c.color.a] for c in cubes]
    return np.array(boxes).reshape(-1, 7), np.array(rgba).reshape(-1, 4)


def _cloud(message) -> np.ndarray:
    """A decoded PointCloud as a structured array of its fields."""
    kinds = {1: "u1", 5: "<u4", 7: "<f4"}
    dtype = np.dtype(
        {"names": [f.name for f in message.fields], "formats": [kinds[f.type] for f in message.fields],
         "offsets": [f.offset for f in message.fields], "itemsize": message.point_stride}
    )  # fmt: skip
    return np.frombuffer(message.data, dtype)


def _segments(message) -> np.ndarray:
    """The line-list ends of a decoded SceneUpdate as segments ``[S, 2, 3]``."""
    ends = [[p.x, p.y, p.z] for e in message.entities for line in e.lines for p in line.points]
    return np.array(ends).reshape(-1, 2, 3)


def _box_error(a: np.ndarray, b: np.ndarray) -> float:
    """The largest difference of two box arrays ``[N, 7]``, yaw compared modulo 2 pi."""
    a, b = np.asarray(a, np.float64).reshape(-1, 7), np.asarray(b, np.float64).reshape(-1, 7)
    if a.shape != b.shape:
        return np.inf
    errors = np.concatenate([np.abs(a[:, :6] - b[:, :6]).ravel(), np.abs(wrap_yaw(a[:, 6] - b[:, 6]))])
    return float(errors.max(initial=0.0))


def _sorted_segments(segments: np.ndarray) -> np.ndarray:
    """Image segments ``[E, 2, 2]`` as rows ``[E, 4]`` in sorted order (annotations group them by colour)."""
    rows = np.asarray(segments, np.float64).reshape(-1, 4)
    return rows[np.lexsort(rows.T[::-1])]


def _image_lines(annotations, kind: int) -> np.ndarray:
    """The points of a decoded ImageAnnotations' annotations of ``kind`` (4 line list, 2 line
    loop, 1 points) in the inspector's pixels (centres at integers: Foxglove's origin is the
    top-left pixel's corner)."""
    points = [[p.x, p.y] for a in annotations.points if a.type == kind for p in a.points]
    return np.array(points).reshape(-1, 2) - 0.5


def test_every_topic_has_its_schema_and_a_message_per_frame_at_the_frames_times(exported):
    log, summary = exported["log"], exported["summary"]
    expected = _sensor_topics()
    for variant in VARIANTS:
        expected |= _variant_topics(variant, len(exported["inspection"].run(log.frames[0], variant).trace.layers))
    channels = {c.topic: c for c in summary.channels.values()}
    assert {t: summary.schemas[c.schema_id].name for t, c in channels.items()} == expected
    assert {c.message_encoding for c in channels.values()} == {"protobuf"}
    assert {summary.schemas[c.schema_id].encoding for c in channels.values()} == {"protobuf"}
    assert {i.compression for i in summary.chunk_indexes} == {"zstd"}
    times = [time_ns(f.timestamp, "") for f in log.frames]
    assert times == [0, 500_000_000, 1_000_000_000]
    for topic, messages in exported["messages"].items():
        assert [t for t, _ in messages] == times, topic


def test_the_poses_intrinsics_boxes_and_lidar_decode_to_what_the_log_holds(exported):
    log, messages = exported["log"], exported["messages"]
    for i, frame in enumerate(log.frames):
        tree = {(t.parent_frame_id, t.child_frame_id): t for t in messages["/tf"][i][1].transforms}
        assert set(tree) == {("map", "base_link"), ("base_link", "LIDAR_TOP")} | {("base_link", c) for c in CAMERAS}
        pose = tree["map", "base_link"]
        assert np.abs(_matrix(pose.translation, pose.rotation) - frame.T_world_ego).max() < TOL
        lidar = tree["base_link", "LIDAR_TOP"]
        assert np.abs(_matrix(lidar.translation, lidar.rotation) - frame.rig.T_ego_lidar).max() < TOL
        for cam in frame.rig.cameras:
            mount = tree["base_link", cam.name]
            assert np.abs(_matrix(mount.translation, mount.rotation) - cam.T_ego_cam).max() < TOL
            info = messages[f"/{cam.name}/camera_info"][i][1]
            assert (info.frame_id, info.width, info.height) == (cam.name, cam.width, cam.height)
            assert np.abs(np.reshape(info.K, (3, 3)) - cam.K).max() < TOL
            assert np.abs(np.reshape(info.P, (3, 4)) - np.hstack([cam.K, np.zeros((3, 1))])).max() < TOL
            assert np.array_equal(np.reshape(info.R, (3, 3)), np.eye(3))
        boxes, rgba = _cubes(messages["/markers/annotations"][i][1])
        assert _box_error(boxes, frame.boxes) < TOL  # size x = length, y = width, z = height
        cloud = _cloud(messages["/LIDAR_TOP"][i][1])
        assert np.array_equal(np.stack([cloud[k] for k in ("x", "y", "z", "intensity")], 1), frame.lidar())


def test_the_images_are_the_logs_jpegs_and_the_ground_truth_is_drawn_on_them(exported):
    log, messages = exported["log"], exported["messages"]
    for i, frame in enumerate(log.frames):
        for c, cam in enumerate(frame.rig.cameras):
            image = messages[f"/{cam.name}/image_rect_compressed"][i][1]
            assert (image.format, image.frame_id, image.data) == ("jpeg", cam.name, frame.jpeg(cam.name))
            drawn = messages[f"/{cam.name}/annotations"][i][1]
            edges = camera_overlays(frame, c, None, DrawOptions(), gt=True).gt_edges
            assert len(edges)  # the car ahead and the person behind are each in view of one camera
            assert np.abs(_sorted_segments(_image_lines(drawn, 4).reshape(-1, 4)) - _sorted_segments(edges)).max() < TOL
            assert [t.text for t in drawn.texts] == ["vehicle" if cam.name == "CAM_FRONT" else "human"]


@pytest.mark.parametrize("variant", VARIANTS)
def test_each_variant_holds_what_the_inspector_draws(exported, variant):
    log, messages, inspection = exported["log"], exported["messages"], exported["inspection"]
    v = variant.replace(",", "-")
    options = DrawOptions()
    for i, frame in enumerate(log.frames):
        result = inspection.run(frame, variant)
        drawn = result_drawables(frame, result, options)
        boxes, rgba = _cubes(messages[f"/{v}/predictions"][i][1])
        assert _box_error(boxes, drawn.pred["boxes"]) < TOL
        assert np.abs(rgba[:, 3] - drawn.pred["scores"]).max(initial=0) < TOL  # faded by score
        assert np.abs(rgba[:, :3] * 255 - drawn.pred_colors).max(initial=0) < 1e-3
        refs = _cloud(messages[f"/{v}/reference_points"][i][1])
        assert np.array_equal(np.stack([refs["x"], refs["y"], refs["z"]], 1), drawn.refs)
        assert np.array_equal(np.stack([refs["red"], refs["green"], refs["blue"]], 1), drawn.ref_colors)
        assert np.array_equal(refs["query"], np.arange(len(drawn.refs)))
        assert np.abs(_segments(messages[f"/{v}/rays"][i][1]) - drawn.rays).max(initial=0) < TOL
        paths = _segments(messages[f"/{v}/query_paths"][i][1])
        assert len(paths) == len(drawn.pred["queries"]) * len(result.trace.layers)
        for k in range(len(result.trace.layers)):
            block = block_drawables(drawn, k, options)
            assert _box_error(_cubes(messages[f"/{v}/layers/{k + 1}/boxes"][i][1])[0], block.pred["boxes"]) < TOL
            points = _cloud(messages[f"/{v}/layers/{k + 1}/reference_points"][i][1])
            assert np.array_equal(np.stack([points["x"], points["y"], points["z"]], 1), block.refs)
        for c, cam in enumerate(frame.rig.cameras):
            layers = camera_overlays(frame, c, drawn, options, gt=False)
            shown = messages[f"/{v}/{cam.name}/annotations"][i][1]
            pred_edges = _image_lines(shown, 4).reshape(-1, 4)
            assert np.abs(_sorted_segments(pred_edges) - _sorted_segments(layers.pred_edges)).max(initial=0) < TOL
            assert np.abs(_image_lines(shown, 1) - layers.points).max(initial=0) < TOL
            priors = _image_lines(messages[f"/{v}/{cam.name}/prior_boxes"][i][1], 2).reshape(-1, 4, 2)
            det = result.priors.detections[c].boxes.numpy()
            assert np.abs(priors[:, [0, 2]].reshape(-1, 4) - det).max(initial=0) < TOL  # corners (x0, y0), (x1, y1)


def test_the_comparisons_are_not_empty(exported):
    """Some variant draws predictions, rays and query paths, and on each camera predictions and
    (where the log has 2D boxes: the front camera) prior boxes."""
    messages = exported["messages"]

    def total(topic, count) -> int:
        return sum(count(m) for v in VARIANTS for _, m in messages[topic.format(v=v.replace(",", "-"))])

    assert total("/{v}/predictions", lambda m: len(_cubes(m)[0]))
    assert total("/{v}/rays", lambda m: len(_segments(m))) and total("/{v}/query_paths", lambda m: len(_segments(m)))
    assert total("/{v}/CAM_FRONT/prior_boxes", lambda m: len(m.points))
    for cam in CAMERAS:
        assert total(f"/{{v}}/{cam}/annotations", lambda m: len(_image_lines(m, 4)))


def test_the_layout_shows_the_3d_view_a_top_view_and_every_camera_with_its_annotations(exported):
    doc = json.loads(exported["paths"][1].read_text())
    topics = {c.topic for c in exported["summary"].channels.values()}
    panels = []

    def walk(node):
        if node.get("type") == "panel":
            panels.append(node)
        for item in node.get("items", []):
            walk(item["content"])

    walk(doc["content"])
    three_d = [p for p in panels if p["panelType"] == "ThreeDee"]
    images = [p["config"]["imageMode"] for p in panels if p["panelType"] == "Image"]
    assert [p["config"]["cameraState"]["perspective"] for p in three_d] == [True, False]  # 3D, and looking down
    for p in three_d:
        assert p["config"]["followTf"] == "base_link" and set(p["config"]["topics"]) <= topics
        assert p["config"]["topics"]["/none/predictions"]["visible"]  # the first variant asked for
        assert not p["config"]["topics"]["/feat-loc-query/predictions"]["visible"]
    assert sorted(m["imageTopic"] for m in images) == sorted(f"/{c}/image_rect_compressed" for c in CAMERAS)
    for mode in images:
        assert mode["calibrationTopic"] in topics and set(mode["annotations"]) <= topics
        assert len(mode["annotations"]) == 1 + 2 * len(VARIANTS)


def test_the_logs_alone_export_the_sensors_and_an_existing_layout_needs_force(tmp_path, capsys):
    log = write_tiny_log(tmp_path / "tiny")
    out = tmp_path / "out"
    assert main(["export", str(log), "--format", "mcap", "--out", str(out), "--variants"]) == 0
    summary, messages = read_mcap(out / "tiny.mcap")
    assert {c.topic for c in summary.channels.values()} == set(_sensor_topics())
    assert all(len(m) == 3 for m in messages.values())
    (out / "tiny.mcap").unlink()
    assert main(["export", str(log), "--format", "mcap", "--out", str(out), "--variants"]) == 2
    assert "tiny.layout.json exists; pass --force" in capsys.readouterr().err


def test_each_camera_sits_at_its_own_pose_where_the_log_has_camera_poses(tmp_path):
    log_dir = next(Path(p) for p in SAMPLE_LOGS if p.endswith("nuscenes-demo"))
    assert main(["export", str(log_dir), "--format", "mcap", "--out", str(tmp_path), "--variants"]) == 0
    frame = read_log(log_dir).frames[0]
    _, messages = read_mcap(next(tmp_path.glob("*.mcap")))
    tree = {t.child_frame_id: t for t in messages["/tf"][0][1].transforms}
    for posed, mounted in zip(frame.rig.cameras, frame.mount_rig.cameras):
        T = _matrix(tree[posed.name].translation, tree[posed.name].rotation)
        assert np.abs(T - posed.T_ego_cam).max() < TOL and np.abs(T - mounted.T_ego_cam).max() > 1e-3


def test_names_from_the_log_become_safe_topics_and_bad_times_fail_in_one_line():
    names = topic_names(("CAM/../FRONT", "cam back"), ["feat,loc", "x/y"])
    assert names.cameras == ("CAM_.._FRONT", "cam_back")
    assert names.annotations("cam_back", "x/y") == "/x_y/cam_back/annotations"
    assert names.of_block("feat,loc", 0, "boxes") == "/feat-loc/layers/1/boxes"
    with pytest.raises(UserError, match="cameras: 'a/b' and 'a b' both become 'a_b'"):
        topic_names(("a/b", "a b"), [])
    for own in ("base_link", "markers"):  # the ego's frame, the ground truth's topic
        with pytest.raises(UserError, match=f"log: cameras: a camera named '{own}'"):
            topic_names(("CAM_FRONT", own), [], "log: cameras")
    for bad in (-0.5, 2.0**32, float("nan")):
        with pytest.raises(UserError) as error:
            time_ns(bad, "log: frames[0]")
        assert str(error.value).startswith("log: frames[0]: timestamp") and "\n" not in str(error.value)


def test_rerun_reads_the_images_calibrations_points_and_transforms_and_keeps_the_rest_raw(exported, tmp_path):
    """What docs/exports.md says of Rerun's MCAP import: images, pinholes, point clouds and the
    transform tree become archetypes; SceneUpdate and ImageAnnotations stay undecoded messages."""
    from rerun.chunk import RrdReader

    rrd = tmp_path / "tiny.rrd"
    cli = Path(sys.executable).with_name("rerun")
    done = subprocess.run(
        [str(cli), "mcap", "convert", str(exported["paths"][0]), "-o", str(rrd)], capture_output=True, timeout=120
    )
    assert done.returncode == 0, done.stderr.decode()
    columns: dict[str, set[str]] = defaultdict(set)
    jpegs = []
    for chunk in RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        columns[str(chunk.entity_path)].update(batch.schema.names)
        if str(chunk.entity_path) == "/CAM_FRONT/image_rect_compressed" and "EncodedImage:blob" in batch.schema.names:
            jpegs += [bytes(b[0]) for b in batch.column("EncodedImage:blob").to_pylist()]
    frames = exported["log"].frames
    assert sorted(jpegs) == sorted(f.jpeg("CAM_FRONT") for f in frames)
    assert {"Pinhole:image_from_camera", "Pinhole:resolution"} <= columns["/CAM_FRONT/camera_info"]
    assert "Points3D:positions" in columns["/LIDAR_TOP"] and "Points3D:colors" in columns["/none/reference_points"]
    assert {"Transform3D:parent_frame", "Transform3D:child_frame", "Transform3D:translation"} <= columns["/tf"]
    for topic, schema in (("/markers/annotations", "SceneUpdate"), ("/CAM_FRONT/annotations", "ImageAnnotations")):
        assert f"foxglove.{schema}:message" in columns[topic]
        assert not any(c.startswith(("Boxes3D", "LineStrips", "Points2D")) for c in columns[topic])
