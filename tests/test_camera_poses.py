"""Cameras posed at their own time (log format version 2): the manifest field, the frame's posed
rig, and the real keyframe's projections against mmdetection3d's own ``cam_instances`` (each
object's projected centre and depth per camera, computed with each camera's own ego pose), through
the mmdet3d import and through the nuScenes tables that our export writes and our import reads."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from model.data.log import MANIFEST, CameraPose, LogFormatError, LogWriter, read_log
from model.data.nuscenes.importer import boxes_2d
from model.detector.zoo import SAMPLE_LOGS
from model.geometry import box_corners, make_transform, project_ego_points, rotation_z
from model.safe_pickle import load_pickle
from tests.conftest import run_cli, tiny_rig
from tests.support import DEMO, INFO, import_info, needs_demo

#: The classes of ours among mmdetection3d's ten (docs/nuscenes.md).
KEPT = ("car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian")


def _pose(x: float, yaw: float) -> np.ndarray:
    return make_transform(rotation_z(yaw), np.array([x, 0.5 * x, 0.0]))


def write_posed_log(path, poses: dict | None):
    rig = tiny_rig()
    with LogWriter(path, rig, name="posed") as w:
        image = {c.name: np.zeros((c.height, c.width, 3), np.uint8) for c in rig.cameras}
        w.add_frame(index=0, timestamp=0.0, T_world_ego=_pose(10.0, 0.3), boxes=[], images=image, camera_poses=poses)
    return read_log(path)


def test_a_camera_pose_moves_the_camera_by_the_ego_motion_and_is_version_2(tmp_path):
    name = tiny_rig().cameras[0].name
    own = CameraPose(0.04, _pose(10.4, 0.31))
    log = write_posed_log(tmp_path / "posed", {name: own})
    manifest = json.loads((tmp_path / "posed" / MANIFEST).read_text())
    assert manifest["version"] == 2 and set(manifest["frames"][0]["camera_poses"]) == {name}
    frame = log.frames[0]
    mount, posed = frame.mount_rig.camera(name), frame.rig.camera(name)
    expected = np.linalg.inv(frame.T_world_ego) @ own.T_world_ego @ mount.T_ego_cam
    assert np.allclose(posed.T_ego_cam, expected, atol=1e-9)
    assert not np.allclose(posed.T_ego_cam, mount.T_ego_cam, atol=1e-3)
    assert frame.camera_poses[name].timestamp == pytest.approx(0.04)
    other = frame.rig.cameras[1]  # a camera without its own pose stays as mounted
    assert np.array_equal(other.T_ego_cam, frame.mount_rig.cameras[1].T_ego_cam)
    # A log without camera poses is written as version 1, as before.
    plain = write_posed_log(tmp_path / "plain", None)
    assert json.loads((tmp_path / "plain" / MANIFEST).read_text())["version"] == 1
    assert plain.frames[0].rig is plain.rig


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda m: m.update(version=1), "camera_poses: expected no camera_poses in a version 1 log"),
        (lambda m: m["frames"][0]["camera_poses"].update(CAM_NOPE={}), "camera_poses.CAM_NOPE: expected a camera"),
        (lambda m: m["frames"][0].update(camera_poses=[1]), "camera_poses: expected an object"),
        (lambda m: _first(m).update(T_world_ego=[[1, 0], [0, 1]]), "T_world_ego: expected a 4x4 matrix"),
        (lambda m: _first(m).update(T_world_ego=(2 * np.eye(4)).tolist()), "T_world_ego: expected a rigid"),
        (lambda m: _first(m).update(timestamp="soon"), "timestamp: expected a finite number"),
        (lambda m: _first(m).pop("timestamp"), "timestamp: expected a value"),
    ],
)
def test_a_bad_camera_pose_is_one_line_naming_the_field(tmp_path, edit, needle):
    name = tiny_rig().cameras[0].name
    write_posed_log(tmp_path / "posed", {name: CameraPose(0.01, _pose(10.1, 0.3))})
    path = tmp_path / "posed" / MANIFEST
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest))
    with pytest.raises(LogFormatError) as info:
        read_log(tmp_path / "posed")
    assert needle in str(info.value) and "\n" not in str(info.value), str(info.value)


def _first(manifest: dict) -> dict:
    return next(iter(manifest["frames"][0]["camera_poses"].values()))


# --- the real keyframe --------------------------------------------------------------------------


def cam_instances() -> dict[str, list[dict]]:
    """mmdetection3d's ``cam_instances`` of the demo keyframe, vehicles and people only."""
    doc = load_pickle(INFO)
    labels = {v: k for k, v in doc["metainfo"]["categories"].items()}
    sample = doc["data_list"][0]
    rows = sample["cam_instances"].items()
    return {cam: [i for i in found if labels.get(i["bbox_label_3d"]) in KEPT] for cam, found in rows}


def agreement(frame, rig) -> dict[str, tuple[float, float]]:
    """Per camera of ``rig``: the largest pixel distance between our projected box centres and
    mmdetection3d's ``center_2d``, and the largest depth difference (metres), each object matched
    to the box of ours whose projection is nearest."""
    out = {}
    for camera in rig.cameras:
        uv, z = project_ego_points(frame.boxes[:, :3], camera.K, camera.T_ego_cam)
        px, dz = [], []
        for inst in cam_instances()[camera.name]:
            j = int(np.argmin(np.hypot(*(uv - inst["center_2d"]).T) + 10 * np.abs(z - inst["depth"])))
            px.append(float(np.hypot(*(uv[j] - inst["center_2d"]))))
            dz.append(abs(float(z[j]) - inst["depth"]))
        out[camera.name] = (max(px), max(dz))
    return out


def assert_matches_mmdet3d(frame) -> None:
    counts = {cam: len(rows) for cam, rows in cam_instances().items()}
    assert all(counts.values()) and sum(counts.values()) >= 50, counts  # every camera sees some
    worst = agreement(frame, frame.rig)
    assert all(px <= 0.5 and dz <= 0.01 for px, dz in worst.values()), worst
    # The check can fail: the cameras as mounted (the sweep's ego pose) miss by up to 28 px.
    mounted = agreement(frame, frame.mount_rig)
    assert mounted["CAM_FRONT_LEFT"][0] > 10 and mounted["CAM_FRONT"][0] > 5, mounted


@needs_demo
def test_the_real_keyframe_projects_as_mmdet3d_does_in_every_camera(tmp_path):
    assert import_info(INFO, DEMO, tmp_path / "logs") == (0, [])
    (log_dir,) = (tmp_path / "logs").iterdir()
    frame = read_log(log_dir).frames[0]
    assert len(frame.camera_poses) == 6
    assert_matches_mmdet3d(frame)
    # The 2D boxes made from the 3D boxes are those of the posed cameras. mmdetection3d projects the
    # annotation's full rotation, the log keeps its yaw (the ego's pitch and roll of a degree or
    # less tilt the corners by a pixel or two), so the boxes agree to about a pixel, not exactly.
    posed = box_offsets(frame.boxes, frame.rig)
    mounted = box_offsets(frame.boxes, frame.mount_rig)
    assert len(posed) >= 30 and np.median(posed) <= 1.0 and np.percentile(posed, 90) <= 2.0, np.sort(posed)
    assert np.median(mounted) >= 2.0 and np.percentile(mounted, 90) >= 5.0, np.sort(mounted)
    assert all(len(frame.boxes_2d[c.name]) for c in frame.rig.cameras)
    ours = np.concatenate([frame.boxes_2d[c.name].xyxy for c in frame.rig.cameras])
    made = np.concatenate([np.array(planes_2d(frame.boxes, c)) for c in frame.rig.cameras])
    assert np.allclose(ours, made, atol=1e-3)  # the log's 2D boxes are those of the posed cameras
    doc = load_pickle(INFO)["data_list"][0]
    assert doc["images"]["CAM_FRONT"]["timestamp"] != doc["timestamp"]  # the cameras do fire apart


def planes_2d(boxes: np.ndarray, camera) -> list:
    return [b for c in box_corners(boxes) if (b := boxes_2d(c, camera)) is not None]


def box_offsets(boxes: np.ndarray, rig) -> np.ndarray:
    """For each of mmdetection3d's 2D boxes that lies inside its image: the largest edge offset
    (pixels) to the nearest 2D box of ours made from ``boxes`` in ``rig``'s cameras."""
    out = []
    for camera in rig.cameras:
        ours = np.array(planes_2d(boxes, camera))
        for inst in cam_instances()[camera.name]:
            x0, y0, x1, y1 = inst["bbox"]
            if 1 < x0 and 1 < y0 and x1 < camera.width - 2 and y1 < camera.height - 2:
                out.append(np.abs(ours - [x0, y0, x1, y1]).max(1).min())
    return np.array(out)


@needs_demo
def test_the_nuscenes_export_writes_the_camera_poses_and_its_import_reads_them(tmp_path):
    assert import_info(INFO, DEMO, tmp_path / "logs") == (0, [])
    (log_dir,) = (tmp_path / "logs").iterdir()
    rc, errors, _ = run_cli(["export", str(log_dir), "--format", "nuscenes", "--out", str(tmp_path / "ns")])
    assert (rc, errors) == (0, [])
    rc, errors, _ = run_cli(["import", "nuscenes", str(tmp_path / "ns"), "--version", "v1.0-priorlens",
                             "--out", str(tmp_path / "back")])  # fmt: skip
    assert (rc, errors) == (0, [])
    (back_dir,) = (tmp_path / "back").iterdir()
    a, b = read_log(log_dir).frames[0], read_log(back_dir).frames[0]
    assert set(b.camera_poses) == set(a.camera_poses)
    for name, pose in a.camera_poses.items():
        assert np.allclose(b.camera_poses[name].T_world_ego, pose.T_world_ego, atol=1e-4)
        assert b.camera_poses[name].timestamp == pytest.approx(pose.timestamp, abs=1e-6)
    assert np.allclose(a.T_world_ego, b.T_world_ego, atol=1e-4)
    assert len(a.boxes) == len(b.boxes)  # the same boxes, in the order of their annotation tokens
    assert all(np.abs(b.boxes[:, :6] - box[:6]).max(1).min() <= 1e-4 for box in a.boxes)
    assert_matches_mmdet3d(b)


@needs_demo
def test_the_decoder_samples_where_the_posed_cameras_see(tmp_path):
    """The decoder's inputs are the posed cameras: the sampling locations of its trace are the
    reference points projected with each camera's own pose (not with its mount)."""
    import dataclasses

    import torch

    from model.detector.decoder import PriorDETR3D
    from model.detector.interface import run_on_frame
    from model.priors.backbone import MultiTaskBackbone
    from model.priors.sources import backbone_priors
    from model.priors.training import frame_images
    from tests.conftest import SMALL, small_config

    assert import_info(INFO, DEMO, tmp_path / "logs") == (0, [])
    (log_dir,) = (tmp_path / "logs").iterdir()
    frame = read_log(log_dir).frames[0]
    torch.manual_seed(0)
    priors = backbone_priors(MultiTaskBackbone(SMALL).eval(), frame_images(frame, frame.rig.camera_names))
    config = dataclasses.replace(small_config("none"), num_queries=400)
    _, trace = run_on_frame(PriorDETR3D(config).eval(), frame, priors, trace="full")
    layer = trace.layers[0]
    ref = layer.reference.numpy()
    moved, seen = 0.0, 0
    for k, (camera, mount) in enumerate(zip(frame.rig.cameras, frame.mount_rig.cameras)):
        uv, z = project_ego_points(ref, camera.K, camera.T_ego_cam)
        front = (z > 1.0) & (np.abs(uv[:, 0] - 800) < 2000)
        seen += int(front.sum())
        assert np.allclose(layer.uv[k][front].numpy(), uv[front], atol=0.05)
        moved = max(moved, float(np.abs(project_ego_points(ref, mount.K, mount.T_ego_cam)[0][front] - uv[front]).max()))
    assert seen >= 50 and moved > 5  # the mounts would have sampled elsewhere


def test_the_rerun_export_poses_each_camera_a_frame_where_the_log_has_camera_poses(tmp_path):
    from rerun.chunk import RrdReader

    log_dir = next(Path(p) for p in SAMPLE_LOGS if p.endswith("nuscenes-demo"))
    rc, errors, _ = run_cli(["export", str(log_dir), "--format", "rrd", "--out", str(tmp_path), "--variants"])
    assert (rc, errors) == (0, [])
    frame = read_log(log_dir).frames[0]
    (path,) = tmp_path.glob("*.rrd")
    placed: dict[str, list] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        if "Transform3D:translation" in batch.schema.names and str(chunk.entity_path).startswith("/world/ego/CAM"):
            assert not chunk.is_static  # a static mount would hide the per-frame pose
            placed.setdefault(str(chunk.entity_path), []).extend(batch.column("Transform3D:translation").to_pylist())
    assert set(placed) == {f"/world/ego/{c.name}" for c in frame.rig.cameras}
    for camera in frame.rig.cameras:
        (translation,) = placed[f"/world/ego/{camera.name}"]
        assert np.allclose(translation[0], camera.T_ego_cam[:3, 3], atol=1e-5)
