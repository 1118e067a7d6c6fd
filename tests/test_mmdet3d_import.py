"""``priorlens import mmdet3d``: the real keyframe's v1.x info file, the same sample written in the
0.17 format gives the same log, a pickle that tries to run code runs nothing, and any mutation of
a small info file (500 cases) imports as a valid log or fails in one line, inside ``--out``."""

from __future__ import annotations

import copy
import math
import pickle
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import event, given
from hypothesis import strategies as st

from model.data.log import read_log
from model.geometry import quaternion_wxyz, rotation_z, transform_points
from model.safe_pickle import load_pickle
from tests.conftest import run_cli
from tests.support import DEMO, INFO, SETTINGS, PickledCall, import_info, json_paths, needs_demo, tree_snapshot


def run(argv: list[str]) -> tuple[int, list[str]]:
    rc, errors, _ = run_cli(argv)
    return rc, errors


def to_017(doc: dict) -> dict:
    """A v1.x info document written as 0.17 writes it (quaternions, w l h, SECOND's angle)."""
    names = {v: k for k, v in doc["metainfo"]["categories"].items()}
    infos = []
    for s in doc["data_list"]:
        lidar2ego, ego2global = np.array(s["lidar_points"]["lidar2ego"]), np.array(s["ego2global"])
        cams = {}
        for name, cam in s["images"].items():
            cam2ego = np.array(cam["cam2ego"])
            # 0.17 gives the camera's own ego pose; v1.x keeps it in lidar2cam.
            own = ego2global @ lidar2ego @ np.linalg.inv(np.array(cam["lidar2cam"])) @ np.linalg.inv(cam2ego)
            cams[name] = {"data_path": f"./data/nuscenes/samples/{name}/{cam['img_path']}", "type": name,
                          "cam_intrinsic": np.array(cam["cam2img"]), "sensor2ego_translation": cam2ego[:3, 3].tolist(),
                          "sensor2ego_rotation": quaternion_wxyz(cam2ego[:3, :3]).tolist(),
                          "ego2global_translation": own[:3, 3].tolist(),
                          "ego2global_rotation": quaternion_wxyz(own[:3, :3]).tolist(),
                          "timestamp": int(round(cam["timestamp"] * 1e6))}  # fmt: skip
        boxes = np.array([i["bbox_3d"] for i in s["instances"]], np.float64)
        gt = np.concatenate([boxes[:, :3], boxes[:, [4, 3, 5]], -boxes[:, 6:7] - np.pi / 2], 1)
        infos.append({
            "token": s["token"], "timestamp": int(round(s["timestamp"] * 1e6)),
            "lidar_path": f"./data/nuscenes/samples/LIDAR_TOP/{s['lidar_points']['lidar_path']}",
            "lidar2ego_translation": lidar2ego[:3, 3].tolist(),
            "lidar2ego_rotation": quaternion_wxyz(lidar2ego[:3, :3]),
            "ego2global_translation": ego2global[:3, 3].tolist(),
            "ego2global_rotation": quaternion_wxyz(ego2global[:3, :3]).tolist(), "cams": cams, "gt_boxes": gt,
            "gt_names": np.array([names.get(i["bbox_label_3d"], "ignore") for i in s["instances"]]),
            "num_lidar_pts": np.array([i["num_lidar_pts"] for i in s["instances"]]),
        })  # fmt: skip
    return {"infos": infos, "metadata": {"version": "v1.0-mini"}}


def nuscenes_root(tmp: Path) -> Path:
    """The demo files laid out as a nuScenes data root (samples/CHANNEL/file), as 0.17 names them."""
    root = tmp / "nuscenes"
    for file in DEMO.iterdir():
        if "__" in file.name:
            channel = file.name.split("__")[1]
            (root / "samples" / channel).mkdir(parents=True, exist_ok=True)
            shutil.copyfile(file, root / "samples" / channel / file.name)  # a link out would be refused
    return root


@needs_demo
def test_the_real_keyframe_imports_with_its_boxes_in_the_ego_frame(tmp_path):
    assert import_info(INFO, DEMO, tmp_path / "logs") == (0, [])
    (log_dir,) = (tmp_path / "logs").iterdir()
    log = read_log(log_dir)
    log.validate_files()
    doc = load_pickle(INFO)["data_list"][0]
    frame = log.frames[0]
    assert len(log.rig.cameras) == 6 and all((c.width, c.height) == (1600, 900) for c in log.rig.cameras)
    assert np.allclose(frame.T_world_ego, doc["ego2global"])
    labels = {v: k for k, v in load_pickle(INFO)["metainfo"]["categories"].items()}
    kept = ("car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian")
    ours = [i for i in doc["instances"] if labels.get(i["bbox_label_3d"]) in kept]
    assert len(frame.boxes) == len(ours) == 42
    centres = transform_points(np.array(doc["lidar_points"]["lidar2ego"]), np.array([i["bbox_3d"][:3] for i in ours]))
    assert np.allclose(frame.boxes[:, :3], centres, atol=1e-5)
    assert np.allclose(frame.boxes[:, 3:6], [i["bbox_3d"][3:6] for i in ours], atol=1e-6)
    for cam in log.rig.camera_names:
        name = doc["images"][cam]["img_path"]
        assert (log_dir / frame.image_files[cam]).read_bytes() == (DEMO / name).read_bytes()


@needs_demo
def test_the_017_format_of_the_same_keyframe_gives_the_same_log(tmp_path):
    old = tmp_path / "old.pkl"
    old.write_bytes(pickle.dumps(to_017(load_pickle(INFO))))
    assert import_info(INFO, DEMO, tmp_path / "v1") == (0, [])
    assert import_info(old, nuscenes_root(tmp_path), tmp_path / "v017") == (0, [])
    (a,), (b,) = (tmp_path / "v1").iterdir(), (tmp_path / "v017").iterdir()
    fa, fb = read_log(a).frames[0], read_log(b).frames[0]
    assert np.allclose(fa.T_world_ego, fb.T_world_ego, atol=1e-6)
    assert np.allclose(fa.boxes[:, :6], fb.boxes[:, :6], atol=1e-5)
    assert np.allclose(np.angle(np.exp(1j * (fa.boxes[:, 6] - fb.boxes[:, 6]))), 0, atol=1e-5)
    assert (fa.classes == fb.classes).all()
    for ca, cb in zip(read_log(a).rig.cameras, read_log(b).rig.cameras):
        assert ca.name == cb.name and np.allclose(ca.T_ego_cam, cb.T_ego_cam, atol=1e-6)
    assert set(fa.camera_poses) == set(fb.camera_poses) and len(fa.camera_poses) == 6
    for ca, cb in zip(fa.rig.cameras, fb.rig.cameras):  # each camera posed at its own time, both ways
        assert np.allclose(ca.T_ego_cam, cb.T_ego_cam, atol=1e-6)
        assert fa.camera_poses[ca.name].timestamp == pytest.approx(fb.camera_poses[ca.name].timestamp, abs=1e-6)


@pytest.mark.parametrize(
    "call",
    [
        lambda m: PickledCall(__import__("os").system, f"touch {m}"),
        lambda m: PickledCall(eval, f"open({str(m)!r}, 'w')"),
    ],
)
def test_an_info_file_that_tries_to_run_code_runs_nothing(tmp_path, call):
    marker = tmp_path / "ran"
    info = tmp_path / "infos.pkl"
    info.write_bytes(pickle.dumps({"metainfo": {"categories": {}}, "data_list": [call(marker)]}))
    rc, errors = import_info(info, tmp_path, tmp_path / "out")
    assert rc == 2 and len(errors) == 1 and "not on the allow-list" in errors[0]
    assert not marker.exists() and not (tmp_path / "out").exists()


# --- a small info file, mutated ----------------------------------------------------------------

SIZES = {"CAM_FRONT": (64, 48), "CAM_BACK": (80, 40)}
LIDAR2EGO = np.array([[1, 0, 0, 0.9], [0, 1, 0, 0], [0, 0, 1, 1.8], [0, 0, 0, 1]], float)


def mini_info(root: Path) -> dict:
    """A v1.x info document of two samples (two cameras, a lidar sweep, a car and a person), its
    files written under ``root`` as bare names (v1.x style)."""
    root.mkdir(parents=True, exist_ok=True)
    front = np.array([[0, 0, 1, 1.5], [-1, 0, 0, 0], [0, -1, 0, 1.6], [0, 0, 0, 1]], float)
    back = np.array([[0, 0, -1, -1.0], [1, 0, 0, 0], [0, -1, 0, 1.6], [0, 0, 0, 1]], float)
    samples = []
    for k in range(2):
        images = {}
        for name, T in (("CAM_FRONT", front), ("CAM_BACK", back)):
            w, h = SIZES[name]
            file = f"log__{name}__{k}.jpg"
            cv2.imwrite(str(root / file), np.full((h, w, 3), 30 * k, np.uint8))
            lidar2cam = np.linalg.inv(T) @ LIDAR2EGO  # the camera fires with the sweep
            K = [[40.0, 0, w / 2 - 0.5], [0, 40.0, h / 2 - 0.5], [0, 0, 1]]
            images[name] = {"img_path": file, "cam2img": K, "cam2ego": T.tolist(), "lidar2cam": lidar2cam.tolist(),
                            "timestamp": 1.0 + 0.5 * k}  # fmt: skip
        lidar = f"log__LIDAR_TOP__{k}.pcd.bin"
        (root / lidar).write_bytes(np.array([[5.0, 0, 0, 100, 0], [0, 5.0, 0, 50, 1]], np.float32).tobytes())
        yaw = rotation_z(0.2 * k)
        ego = np.eye(4)
        ego[:3, :3], ego[:3, 3] = yaw, [10.0 * k, 0, 0]
        samples.append({
            "sample_idx": k, "token": f"tok-{k}", "timestamp": 1.0 + 0.5 * k, "ego2global": ego.tolist(),
            "images": images,
            "lidar_points": {"num_pts_feats": 5, "lidar_path": lidar,
                             "lidar2ego": LIDAR2EGO.tolist()},
            "instances": [
                {"bbox_3d": [8.0, 0.5, -1.0, 4.5, 1.8, 1.5, 0.1], "bbox_label_3d": 0, "num_lidar_pts": np.int64(12)},
                {"bbox_3d": [-6.0, 1.0, -0.9, 0.6, 0.6, 1.7, 1.0], "bbox_label_3d": 7, "num_lidar_pts": np.int64(3)},
                {"bbox_3d": [3.0, 3.0, -1.0, 0.5, 0.5, 1.0, 0.0], "bbox_label_3d": 9, "num_lidar_pts": np.int64(1)},
            ],
        })  # fmt: skip
    categories = {n: i for i, n in enumerate(["car", "truck", "trailer", "bus", "construction_vehicle", "bicycle",
                                              "motorcycle", "pedestrian", "traffic_cone", "barrier"])}  # fmt: skip
    return {"metainfo": {"categories": categories, "dataset": "nuscenes", "info_version": "1.1"}, "data_list": samples}


def test_a_small_info_file_imports_as_expected(tmp_path):
    doc = mini_info(tmp_path / "root")
    (tmp_path / "info.pkl").write_bytes(pickle.dumps(doc))
    assert import_info(tmp_path / "info.pkl", tmp_path / "root", tmp_path / "out") == (0, [])
    (log_dir,) = (tmp_path / "out").iterdir()
    log = read_log(log_dir)
    log.validate_files()
    assert log.rig.camera_names == ("CAM_FRONT", "CAM_BACK") and len(log) == 2
    car = log.frames[0].boxes[0]
    assert np.allclose(car, [8.9, 0.5, 0.8, 4.5, 1.8, 1.5, 0.1], atol=1e-6)  # moved by the lidar mount
    assert log.frames[0].classes.tolist() == [0, 1]  # the barrier is not one of the classes
    assert np.allclose(log.frames[0].lidar()[:, :3], [[5.9, 0, 1.8], [0.9, 5.0, 1.8]], atol=1e-5)
    for frame in log.frames:  # the cameras fire with the sweep here: posed where they are mounted
        assert set(frame.camera_poses) == {"CAM_FRONT", "CAM_BACK"}
        assert all(np.allclose(p.T_world_ego, frame.T_world_ego, atol=1e-6) for p in frame.camera_poses.values())
        assert all(np.allclose(c.T_ego_cam, m.T_ego_cam, atol=1e-6) for c, m in zip(frame.rig.cameras, log.rig.cameras))


BAD = st.sampled_from([
    None, "", "x", -1, 0, 2**70, 1e308, math.nan, math.inf, True, [], {}, [1.0, 2.0], [[1.0]], "1.0",
    np.zeros((2, 2)), np.array(["a"]), np.array([1.0, np.nan]), "../../secret.jpg", "/etc/hostname",
    "samples/../../x.jpg", "log__CAM_FRONT__0.jpg/", b"bytes", (1, 2),
])  # fmt: skip


@SETTINGS
@given(data=st.data())
def test_a_mutated_info_file_imports_or_fails_in_one_line_and_stays_inside(tmp_path_factory, data):
    top = tmp_path_factory.mktemp("mm")
    root = top / "root"
    doc = mini_info(root)
    (top / "secret.jpg").write_bytes((root / "log__CAM_FRONT__0.jpg").read_bytes())
    for _ in range(data.draw(st.integers(1, 3))):
        places = [p for p, _ in json_paths(doc) if p]
        if not places:  # every key deleted already
            break
        path = data.draw(st.sampled_from(places))
        parent = doc
        for key in path[:-1]:
            parent = parent[key]
        if data.draw(st.booleans()):
            del parent[path[-1]]
        else:
            parent[path[-1]] = copy.deepcopy(data.draw(BAD))
    if data.draw(st.booleans()):  # a sample file replaced by a link or a FIFO
        victim = root / data.draw(st.sampled_from(sorted(p.name for p in root.iterdir())))
        victim.unlink()
        target = data.draw(st.sampled_from(["/dev/zero", "/dev/urandom", str(top / "secret.jpg"), "fifo"]))
        __import__("os").mkfifo(victim) if target == "fifo" else victim.symlink_to(target)
    info = top / "info.pkl"
    info.write_bytes(pickle.dumps(doc))
    out = top / "out"
    before = tree_snapshot(top, skip=out)
    rc, errors = import_info(info, root, out)
    event(f"exit {rc}")
    assert rc == 0 or (rc == 2 and len(errors) == 1), errors
    assert tree_snapshot(top, skip=out) == before
    if rc == 2:
        assert not out.exists() or not any(out.iterdir())
    else:
        for log in out.iterdir():
            read_log(log).validate_files()


def test_a_second_import_into_the_same_out_needs_force(tmp_path):
    doc = mini_info(tmp_path / "root")
    (tmp_path / "info.pkl").write_bytes(pickle.dumps(doc))
    args = (tmp_path / "info.pkl", tmp_path / "root", tmp_path / "out")
    assert import_info(*args) == (0, [])
    rc, errors = import_info(*args)
    assert rc == 2 and "--force" in errors[0]
    shutil.rmtree(tmp_path / "out")


@pytest.mark.parametrize("scene", [".", "..", "../../x", "/etc/x", "x" * 300, ".hidden", "a/b"])
def test_a_hostile_scene_token_names_a_log_folder_inside_out(tmp_path, scene):
    doc = mini_info(tmp_path / "root")
    for sample in doc["data_list"]:
        sample["scene_token"] = scene
    (tmp_path / "info.pkl").write_bytes(pickle.dumps(doc))
    out = tmp_path / "out"
    before = tree_snapshot(tmp_path, skip=out)
    assert import_info(tmp_path / "info.pkl", tmp_path / "root", out) == (0, [])
    assert tree_snapshot(tmp_path, skip=out) == before
    (log_dir,) = out.iterdir()
    assert log_dir.parent == out and not log_dir.name.startswith(".") and read_log(log_dir).name == scene
