"""``priorlens import nuscenes`` on a hand-made dataset in the devkit's layout: the rig, the poses,
the boxes in the ego frame, the lidar, the projected 2D boxes, and one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from inspector.cli import main
from model.data.log import read_log
from model.data.nuscenes.results import sample_tokens
from model.data.nuscenes.tables import TABLES
from tests.support import K_FRONT, R_FRONT, write_mini_nuscenes


def test_a_nuscenes_scene_becomes_a_log_in_the_ego_frame(tmp_path):
    files = write_mini_nuscenes(tmp_path / "nus")
    out = tmp_path / "logs"
    assert main(["import", "nuscenes", str(tmp_path / "nus"), "--version", "v1.0-test", "--out", str(out)]) == 0
    log = read_log(out / "scene-0001")
    assert log.rig.camera_names == ("CAM_FRONT", "CAM_BACK")
    front, back = log.rig.cameras
    assert (front.width, front.height, back.width, back.height) == (64, 48, 80, 40)
    assert np.allclose(front.K, K_FRONT) and np.allclose(front.T_ego_cam[:3, :3], R_FRONT, atol=1e-6)
    assert np.allclose(back.T_ego_cam[:3, 3], [-1.0, 0.0, 1.6])
    assert len(log) == 2 and [f.timestamp for f in log.frames] == [0.0, 0.5]
    assert sample_tokens(log) == ["sa-0", "sa-1"]  # results files name the frames by them
    first, second = log.frames
    assert np.allclose(first.T_world_ego[:3, 3], [100.0, 50.0, 0.0])  # the lidar sweep's pose
    # The car and the pedestrian, in the ego frame; the barrier is not one of the classes.
    assert len(first.boxes) == 2 and len(second.boxes) == 1
    car = first.boxes[first.classes == 0][0]
    assert np.allclose(car, [10.0, 0.0, 0.8, 4.5, 1.8, 1.5, 0.3], atol=1e-4)
    ped = first.boxes[first.classes == 1][0]
    assert np.allclose(ped[:3], [-6.0, 1.0, 0.9], atol=1e-4)
    assert np.allclose(second.boxes[0][:3], [7.0, 0.0, 0.8], atol=1e-4)
    assert second.track_ids[0] == first.track_ids[first.classes == 0][0]  # one instance, one track
    assert sorted(first.visibility.tolist()) == [0.5, 0.9] and (first.lidar_points == 12).all()
    # The lidar in the ego frame (LIDAR_TOP is turned -90 degrees about z), intensity / 255.
    assert np.allclose(first.lidar(), [[10.9, 0.0, 1.8, 1.0], [0.9, -1.0, 0.8, 0.2]], atol=1e-5)
    # The car is seen by the front camera only, the pedestrian by the back camera only.
    seen = {cam: set(first.boxes_2d[cam].track_ids.tolist()) for cam in log.rig.camera_names}
    car_id, ped_id = first.track_ids[first.classes == 0][0], first.track_ids[first.classes == 1][0]
    assert seen == {"CAM_FRONT": {car_id}, "CAM_BACK": {ped_id}}
    x0, y0, x1, y1 = first.boxes_2d["CAM_FRONT"].xyxy[0]
    assert -0.5 <= x0 < 31.5 < x1 <= 63.5 and y0 < 23.5 + 40 * 0.8 / 8.5 < y1  # around the centre's image
    # The images are the dataset's files, byte for byte.
    assert (out / "scene-0001" / first.image_files["CAM_BACK"]).read_bytes() == files["samples/CAM_BACK/0.jpg"]


@pytest.mark.parametrize(
    "change, expected",
    [
        (lambda root: (root / "v1.0-test" / "sample.json").unlink(), "sample.json: missing"),
        (lambda root: (root / "v1.0-test" / "scene.json").write_text("{not json"), "scene.json: not valid JSON"),
        (lambda root: (root / "samples" / "CAM_FRONT" / "1.jpg").unlink(), "1.jpg: file is missing"),
    ],
)
def test_a_broken_dataset_fails_in_one_line_and_writes_no_log(tmp_path, capsys, change, expected):
    write_mini_nuscenes(tmp_path / "nus")
    change(tmp_path / "nus")
    rc = main(["import", "nuscenes", str(tmp_path / "nus"), "--version", "v1.0-test", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    errors = [line for line in err.replace("\r", "\n").splitlines() if "error" in line]  # not the progress bar
    assert rc == 2 and len(errors) == 1 and expected in errors[0] and "Traceback" not in err
    assert not (tmp_path / "out" / "scene-0001").exists()


def test_an_unknown_scene_is_named_with_the_scenes_there_are(tmp_path, capsys):
    write_mini_nuscenes(tmp_path / "nus")
    argv = ["import", "nuscenes", str(tmp_path / "nus"), "--version", "v1.0-test", "--scenes", "scene-9999"]
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "--scenes: no scene scene-9999" in err and "scene-0001" in err


def test_the_inspector_names_a_rig_of_mixed_image_sizes_before_serving_a_model(tmp_path, capsys):
    write_mini_nuscenes(tmp_path / "nus")
    out = tmp_path / "logs"
    assert main(["import", "nuscenes", str(tmp_path / "nus"), "--version", "v1.0-test", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["inspect", str(out / "scene-0001"), "--host", "127.0.0.1", "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert "CAM_FRONT 64x48, CAM_BACK 80x40" in err and "--no-model" in err and "Traceback" not in err


def test_an_export_to_nuscenes_imports_back_to_the_same_frames(tiny_log, tmp_path):
    assert main(["export", str(tiny_log), "--format", "nuscenes", "--out", str(tmp_path / "root")]) == 0
    root = tmp_path / "root"
    for name in TABLES:
        assert isinstance(json.loads((root / "v1.0-priorlens" / f"{name}.json").read_text()), list), name
    assert json.loads((root / "v1.0-priorlens" / "splits.json").read_text())["priorlens"] == [read_log(tiny_log).name]
    argv = ["import", "nuscenes", str(root), "--version", "v1.0-priorlens", "--out", str(tmp_path / "back")]
    assert main(argv) == 0
    before, after = read_log(tiny_log), read_log(tmp_path / "back" / read_log(tiny_log).name)
    assert after.rig.camera_names == before.rig.camera_names and len(after) == len(before)
    for cam_a, cam_b in zip(before.rig.cameras, after.rig.cameras):
        assert np.allclose(cam_a.K, cam_b.K) and np.allclose(cam_a.T_ego_cam, cam_b.T_ego_cam, atol=1e-5)
    for a, b in zip(before.frames, after.frames):
        assert abs(a.timestamp - b.timestamp + before.frames[0].timestamp) < 1e-5
        assert np.allclose(a.T_world_ego, b.T_world_ego, atol=1e-5)
        order_a, order_b = np.lexsort(a.boxes[:, :2].T), np.lexsort(b.boxes[:, :2].T)
        boxes_a, boxes_b = a.boxes[order_a], b.boxes[order_b]
        yaw = np.angle(np.exp(1j * (boxes_a[:, 6] - boxes_b[:, 6])))
        assert (
            len(boxes_a) and np.allclose(boxes_a[:, :6], boxes_b[:, :6], atol=1e-5) and np.allclose(yaw, 0, atol=1e-5)
        )
        assert (a.classes[order_a] == b.classes[order_b]).all()
        for cam in before.rig.camera_names:
            assert (tiny_log / a.image_files[cam]).read_bytes() == (after.path / b.image_files[cam]).read_bytes()
        if a.lidar_file:
            assert np.allclose(a.lidar(), b.lidar(), atol=1e-4)
