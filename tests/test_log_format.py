"""Log format v1: round trip, atomic writes, one-line errors for bad logs, and ``priorlens info``."""

from __future__ import annotations

import copy
import io
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from inspector.cli import main
from inspector.info import DISTANCE_BANDS, log_statistics, statistics_markdown
from model.data.log import DEPTH_SCALE, MANIFEST, LogFormatError, LogWriter, read_log
from tests.conftest import tiny_rig, write_tiny_log

# --- helpers ------------------------------------------------------------------------------------


def edit_manifest(log, edit) -> None:
    """Load ``log``'s manifest, let ``edit(manifest)`` change it in place, write it back."""
    path = log / MANIFEST
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest))  # NaN and Infinity are written as JSON's extensions


def load_error(log, files: bool = True) -> str:
    """The one-line message of the LogFormatError that reading (and checking the files of) ``log``
    raises."""
    with pytest.raises(LogFormatError) as info:
        loaded = read_log(log)
        if files:
            loaded.validate_files()
    message = str(info.value)
    assert "\n" not in message
    return message


def assert_cli_error(log, capsys, *needles: str) -> str:
    """``priorlens info LOG`` exits 2 with exactly one stderr line, the error, naming ``needles``."""
    capsys.readouterr()
    assert main(["info", str(log)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("priorlens: error: ")
    for needle in needles:
        assert needle in lines[0]
    return lines[0]


def write_jpeg(path, rgb: np.ndarray) -> None:
    ok, buf = cv2.imencode(".jpg", rgb)
    assert ok
    path.write_bytes(buf.tobytes())


# --- round trip ---------------------------------------------------------------------------------


def smooth_image(h: int, w: int, phase: float) -> np.ndarray:
    """A smooth RGB image [h, w, 3] uint8 (JPEG keeps it within a few grey levels)."""
    v, u = np.mgrid[0:h, 0:w]
    channels = [128 + 100 * np.sin(u / 9.0 + phase + k) * np.cos(v / 11.0 - k) for k in range(3)]
    return np.stack(channels, -1).astype(np.uint8)


def test_written_log_reads_back_the_same(tmp_path):
    rig = tiny_rig()
    rng = np.random.default_rng(1)
    written = []
    with LogWriter(tmp_path / "rt", rig, name="round-trip", source={"kind": "test", "seed": 1}) as w:
        for i in range(3):
            boxes = [
                {
                    "track_id": int(10 + j),
                    "class": "vehicle" if j % 2 == 0 else "human",
                    "subtype": "van" if j % 2 == 0 else "pedestrian",
                    "center": [float(v) for v in rng.uniform(-40, 40, 3)],
                    "size": [float(v) for v in rng.uniform(0.3, 5.0, 3)],
                    "yaw": float(rng.uniform(-np.pi, np.pi)),
                    "visibility": float(rng.uniform()),
                    "lidar_points": int(rng.integers(0, 500)),
                }
                for j in range(4)
            ]
            images = {c.name: smooth_image(c.height, c.width, i) for c in rig.cameras}
            depth = {c.name: rng.uniform(0.5, 250.0, (c.height, c.width)).astype(np.float32) for c in rig.cameras}
            depth["CAM_FRONT"][:5] = 0.0  # no return
            inst = {c.name: rng.integers(0, 65536, (c.height, c.width)).astype(np.uint16) for c in rig.cameras}
            # float32 [P, 4] on even frames, float16 [P, 3] (intensity implied) on odd ones
            lidar = rng.normal(0, 20, (50 + i, 4)).astype(np.float32)
            lidar[:, 3] = rng.uniform(0, 1, len(lidar))
            if i % 2:
                lidar = lidar[:, :3].astype(np.float16)
            boxes_2d = {
                "CAM_FRONT": [
                    {"track_id": 10, "class": "vehicle", "xyxy": [2.5, 3.5, 20.5, 30.5], "visible_fraction": 0.75,
                     "pixels": 321}
                ],
                "CAM_BACK": [],
            }  # fmt: skip
            T = np.eye(4)
            T[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
            T[:3, 3] = [100.0 + i, -3.25, 0.5]
            w.add_frame(i, 0.1 * i, T, boxes, images, lidar=lidar, depth=depth, instances=inst, boxes_2d=boxes_2d)
            written.append((boxes, images, depth, inst, lidar, T))

    log = read_log(tmp_path / "rt")
    assert log.name == "round-trip" and log.source == {"kind": "test", "seed": 1}
    assert len(log) == 3
    for cam, ref in zip(log.rig.cameras, rig.cameras, strict=True):
        assert (cam.name, cam.width, cam.height) == (ref.name, ref.width, ref.height)
        np.testing.assert_allclose(cam.K, ref.K, atol=1e-9)
        np.testing.assert_allclose(cam.T_ego_cam, ref.T_ego_cam, atol=1e-9)
    np.testing.assert_allclose(log.rig.T_ego_lidar, rig.T_ego_lidar, atol=1e-9)

    for fr, (boxes, images, depth, inst, lidar, T) in zip(log.frames, written, strict=True):
        expected = np.array([b["center"] + b["size"] + [b["yaw"]] for b in boxes])
        np.testing.assert_array_equal(fr.boxes, expected)
        assert fr.classes.tolist() == [0, 1, 0, 1]
        assert fr.track_ids.tolist() == [b["track_id"] for b in boxes]
        assert fr.subtypes == tuple(b["subtype"] for b in boxes)
        np.testing.assert_array_equal(fr.visibility, [b["visibility"] for b in boxes])
        assert fr.lidar_points.tolist() == [b["lidar_points"] for b in boxes]
        np.testing.assert_allclose(fr.T_world_ego, T, atol=1e-9)
        assert fr.timestamp == pytest.approx(0.1 * fr.index)
        for cam in rig.cameras:
            img = fr.image(cam.name)
            assert img.shape == (cam.height, cam.width, 3) and img.dtype == np.uint8
            assert np.abs(img.astype(float) - images[cam.name]).mean() < 3.0  # lossy, but the same picture
            d = fr.depth(cam.name)
            assert d.dtype == np.float32
            assert np.abs(d - depth[cam.name]).max() <= 0.5 / DEPTH_SCALE + 1e-5
            np.testing.assert_array_equal(d[depth[cam.name] == 0], 0.0)
            np.testing.assert_array_equal(fr.instances(cam.name), inst[cam.name])
        points = fr.lidar()
        assert points.dtype == np.float32 and points.shape == (len(lidar), 4)
        np.testing.assert_array_equal(points[:, : lidar.shape[1]], lidar.astype(np.float32))
        if lidar.shape[1] == 3:
            np.testing.assert_array_equal(points[:, 3], 1.0)
        b2d = fr.boxes_2d["CAM_FRONT"]
        assert b2d.track_ids.tolist() == [10] and b2d.classes.tolist() == [0]
        np.testing.assert_array_equal(b2d.xyxy, [[2.5, 3.5, 20.5, 30.5]])
        assert b2d.visible_fraction.tolist() == [0.75] and b2d.pixels.tolist() == [321]
        assert len(fr.boxes_2d["CAM_BACK"]) == 0


def test_log_without_dense_maps_or_lidar_reads_back_none(tmp_path):
    log = read_log(write_tiny_log(tmp_path / "bare", frames=2, dense=False, lidar=False))
    log.validate_files()
    fr = log.frames[0]
    assert fr.depth("CAM_FRONT") is None and fr.instances("CAM_FRONT") is None and fr.lidar() is None


# --- atomic writer ------------------------------------------------------------------------------


def snapshot(folder) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_writer_that_raises_leaves_the_old_log_untouched_and_no_staging_folder(tmp_path):
    log = write_tiny_log(tmp_path / "tiny")
    before = snapshot(log)
    rig = tiny_rig()
    images = {c.name: np.zeros((c.height, c.width, 3), np.uint8) for c in rig.cameras}
    with pytest.raises(RuntimeError, match="importer failed"), LogWriter(log, rig, name="replacement") as w:
        w.add_frame(0, 0.0, np.eye(4), [], images)
        raise RuntimeError("importer failed")
    assert snapshot(log) == before
    assert [p.name for p in tmp_path.iterdir()] == ["tiny"]  # no staging folder left over
    assert read_log(log).name == "tiny"


def test_writer_whose_manifest_cannot_be_written_leaves_the_old_log_untouched(tmp_path):
    log = write_tiny_log(tmp_path / "tiny")
    before = snapshot(log)
    rig = tiny_rig()
    images = {c.name: np.zeros((c.height, c.width, 3), np.uint8) for c in rig.cameras}
    box = {"track_id": 1, "class": "vehicle", "center": [1.0, 2.0, 0.5], "size": [4.0, 2.0, 1.5],
           "yaw": np.float32(0.5)}  # fmt: skip
    with pytest.raises(TypeError), LogWriter(log, rig, name="replacement") as w:
        w.add_frame(0, 0.0, np.eye(4), [box], images)  # float32 is not JSON: close() fails
    assert snapshot(log) == before
    assert [p.name for p in tmp_path.iterdir()] == ["tiny"]


def test_writer_replaces_an_old_log_in_one_piece(tmp_path):
    write_tiny_log(tmp_path / "tiny", frames=3)
    write_tiny_log(tmp_path / "tiny", frames=2, dense=False, lidar=False)
    log = read_log(tmp_path / "tiny")
    assert len(log) == 2
    assert not (tmp_path / "tiny" / "depth").exists() and not (tmp_path / "tiny" / "lidar").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["tiny"]


# --- bad logs: one line naming the file and the field, from the reader and from the CLI ----------


def test_missing_manifest_is_reported_with_its_path(tiny_log, capsys):
    (tiny_log / MANIFEST).unlink()
    message = load_error(tiny_log)
    assert str(tiny_log / MANIFEST) in message and "manifest is missing" in message
    assert_cli_error(tiny_log, capsys, str(tiny_log / MANIFEST), "manifest is missing")


def test_folder_that_does_not_exist_is_reported(tmp_path, capsys):
    assert "not a log folder" in load_error(tmp_path / "nowhere")
    assert_cli_error(tmp_path / "nowhere", capsys, str(tmp_path / "nowhere"), "not a log folder")


def test_manifest_that_is_not_json_is_reported(tiny_log, capsys):
    (tiny_log / MANIFEST).write_text('{"format": "priorlens-log", ')
    assert "not valid JSON" in load_error(tiny_log)
    assert_cli_error(tiny_log, capsys, str(tiny_log / MANIFEST), "not valid JSON")


@pytest.mark.parametrize("version", [3, 0, "1", None, 1.0, True])
def test_unknown_schema_version_is_reported(tiny_log, capsys, version):
    edit_manifest(tiny_log, lambda m: m.update(version=version))
    message = load_error(tiny_log)
    assert message.startswith(f"{tiny_log / MANIFEST}: version: expected schema version 1 or 2")
    assert message.endswith(f"got {json.dumps(version)}")
    assert_cli_error(tiny_log, capsys, str(tiny_log / MANIFEST), "version: expected schema version 1 or 2")


def test_depth_scale_other_than_256_is_refused(tiny_log, capsys):
    edit_manifest(tiny_log, lambda m: m.update(depth_scale=1000))
    assert load_error(tiny_log).startswith(f"{tiny_log / MANIFEST}: depth_scale: expected 256")
    assert_cli_error(tiny_log, capsys, "depth_scale: expected 256", "got 1000")


def test_missing_image_is_reported_with_its_path_and_field(tiny_log, capsys):
    image = tiny_log / "images" / "CAM_BACK" / "000001.jpg"
    image.unlink()
    message = load_error(tiny_log)
    assert message == f"{image}: file is missing (named by manifest.json frames[1].images.CAM_BACK)"
    assert_cli_error(tiny_log, capsys, str(image), "file is missing", "frames[1].images.CAM_BACK")


def test_truncated_jpeg_is_reported_with_its_path(tiny_log, capsys):
    image = tiny_log / "images" / "CAM_FRONT" / "000002.jpg"
    data = image.read_bytes()
    image.write_bytes(data[: len(data) // 2])
    message = load_error(tiny_log)
    assert (
        message
        == f"{image}: truncated JPEG (no end-of-image marker) (named by manifest.json frames[2].images.CAM_FRONT)"
    )
    assert_cli_error(tiny_log, capsys, str(image), "truncated JPEG", "frames[2].images.CAM_FRONT")


def test_file_that_is_not_a_jpeg_is_reported_with_its_path(tiny_log, capsys):
    image = tiny_log / "images" / "CAM_FRONT" / "000000.jpg"
    image.write_bytes(b"GIF89a" + bytes(100))
    assert load_error(tiny_log).startswith(f"{image}: not a JPEG")
    assert_cli_error(tiny_log, capsys, str(image), "not a JPEG", "frames[0].images.CAM_FRONT")


def test_image_of_another_size_than_the_rig_is_reported_with_its_path(tiny_log, capsys):
    image = tiny_log / "images" / "CAM_BACK" / "000002.jpg"
    write_jpeg(image, np.zeros((48, 32, 3), np.uint8))
    message = load_error(tiny_log)
    assert message == (
        f"{image}: image is 32x48 but rig camera CAM_BACK is 64x48 (named by manifest.json frames[2].images.CAM_BACK)"
    )
    assert_cli_error(tiny_log, capsys, str(image), "image is 32x48 but rig camera CAM_BACK is 64x48")


def test_rig_size_that_disagrees_with_the_images_is_reported(tiny_log, capsys):
    edit_manifest(tiny_log, lambda m: m["rig"]["cameras"][0].update(height=50))
    image = tiny_log / "images" / "CAM_FRONT" / "000000.jpg"
    assert load_error(tiny_log).startswith(f"{image}: image is 64x48 but rig camera CAM_FRONT is 64x50")
    assert_cli_error(tiny_log, capsys, str(image), "rig camera CAM_FRONT is 64x50", "frames[0].images.CAM_FRONT")


@pytest.mark.parametrize("field", ["K", "T_ego_cam"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, None])
def test_non_finite_calibration_is_reported_with_its_field(tiny_log, capsys, field, bad):
    def poison(m):
        m["rig"]["cameras"][1][field][0][1] = bad

    edit_manifest(tiny_log, poison)
    message = load_error(tiny_log, files=False)
    assert message == f"{tiny_log / MANIFEST}: rig.cameras[1].{field}: expected finite numbers (found NaN or infinity)"
    assert_cli_error(tiny_log, capsys, str(tiny_log / MANIFEST), f"rig.cameras[1].{field}: expected finite numbers")


def scaled(R):
    return (1.05 * np.asarray(R)).tolist()


def sheared(R):
    return (np.asarray(R) + [[0, 0.1, 0], [0, 0, 0], [0, 0, 0]]).tolist()


def mirrored(R):
    return (np.asarray(R) @ np.diag([1.0, 1.0, -1.0])).tolist()  # orthonormal, determinant -1


@pytest.mark.parametrize("spoil", [scaled, sheared, mirrored])
@pytest.mark.parametrize(
    ("where", "get"),
    [
        ("rig.cameras[0].T_ego_cam", lambda m: m["rig"]["cameras"][0]["T_ego_cam"]),
        ("rig.T_ego_lidar", lambda m: m["rig"]["T_ego_lidar"]),
        ("frames[1].T_world_ego", lambda m: m["frames"][1]["T_world_ego"]),
    ],
)
def test_rotation_that_is_not_orthonormal_is_reported_with_its_field(tiny_log, capsys, spoil, where, get):
    def edit(m):
        T = get(m)
        R = spoil([row[:3] for row in T[:3]])
        for i in range(3):
            T[i][:3] = R[i]

    edit_manifest(tiny_log, edit)
    expected = f"{where}: expected a rigid transform whose rotation is orthonormal with determinant +1"
    assert load_error(tiny_log, files=False) == f"{tiny_log / MANIFEST}: {expected}"
    assert_cli_error(tiny_log, capsys, str(tiny_log / MANIFEST), expected)


def test_transform_with_a_wrong_last_row_is_reported(tiny_log, capsys):
    edit_manifest(tiny_log, lambda m: m["frames"][0]["T_world_ego"].__setitem__(3, [0, 0, 1, 1]))
    assert "frames[0].T_world_ego: expected last row [0, 0, 0, 1]" in load_error(tiny_log, files=False)
    assert_cli_error(tiny_log, capsys, "frames[0].T_world_ego: expected last row")


@pytest.mark.parametrize("size", [[0.0, 1.8, 1.5], [4.5, -1.8, 1.5], [4.5, 1.8, -0.0], [4.5, 1.8, -2.0]])
def test_box_with_a_non_positive_size_is_reported_with_its_field(tiny_log, capsys, size):
    edit_manifest(tiny_log, lambda m: m["frames"][1]["boxes"][0].update(size=size))
    expected = f"frames[1].boxes[0].size: expected positive [l, w, h], got {json.dumps(size)}"
    assert load_error(tiny_log, files=False) == f"{tiny_log / MANIFEST}: {expected}"
    assert_cli_error(tiny_log, capsys, str(tiny_log / MANIFEST), expected)


@pytest.mark.parametrize("cls", ["bicycle", "Vehicle", "", 0, ["vehicle"], None])
def test_unknown_class_is_reported_with_its_field(tiny_log, capsys, cls):
    edit_manifest(tiny_log, lambda m: m["frames"][0]["boxes"][1].update({"class": cls}))
    expected = f"frames[0].boxes[1].class: expected one of ['vehicle', 'human'], got {json.dumps(cls)}"
    assert load_error(tiny_log, files=False) == f"{tiny_log / MANIFEST}: {expected}"
    assert_cli_error(tiny_log, capsys, str(tiny_log / MANIFEST), expected)


def test_unknown_class_of_a_2d_box_is_reported_with_its_field(tiny_log, capsys):
    edit_manifest(tiny_log, lambda m: m["frames"][2]["boxes_2d"]["CAM_FRONT"][0].update({"class": "bicycle"}))
    expected = "frames[2].boxes_2d.CAM_FRONT[0].class: expected one of ['vehicle', 'human'], got \"bicycle\""
    assert load_error(tiny_log, files=False) == f"{tiny_log / MANIFEST}: {expected}"
    assert_cli_error(tiny_log, capsys, expected)


@pytest.mark.parametrize(
    ("rel", "content", "problem"),
    [
        ("depth/CAM_FRONT/000001.png", lambda b: b[: len(b) // 2], "truncated PNG"),
        ("instances/CAM_BACK/000000.png", lambda b: b"not a png", "not a PNG"),
        ("lidar/000002.npy", lambda b: b"", "not a numeric .npy array"),
        ("lidar/000001.npy", lambda b: b[: len(b) // 2], "not a numeric .npy array"),
    ],
)
def test_broken_dense_map_or_lidar_file_is_reported_with_its_path(tiny_log, capsys, rel, content, problem):
    path = tiny_log / rel
    path.write_bytes(content(path.read_bytes()))
    message = load_error(tiny_log)
    assert message.startswith(f"{path}: {problem}") and "named by manifest.json frames[" in message
    assert_cli_error(tiny_log, capsys, str(path), problem)


@pytest.mark.parametrize(
    ("points", "problem"),
    [
        (np.zeros((10, 4), np.float64), "expected float16/float32 points"),
        (np.zeros((10, 5), np.float32), "expected float16/float32 points"),
        (np.full((10, 4), np.nan, np.float32), "NaN or infinite"),
    ],
)
def test_lidar_of_the_wrong_kind_is_reported_with_its_path(tiny_log, capsys, points, problem):
    path = tiny_log / "lidar" / "000000.npy"
    buf = io.BytesIO()
    np.save(buf, points)
    path.write_bytes(buf.getvalue())
    assert problem in load_error(tiny_log)
    assert_cli_error(tiny_log, capsys, str(path), problem)


def test_pickled_lidar_is_refused(tiny_log, capsys):
    path = tiny_log / "lidar" / "000000.npy"
    buf = io.BytesIO()
    np.save(buf, np.array([{"x": 1}], dtype=object), allow_pickle=True)
    path.write_bytes(buf.getvalue())
    assert "not a numeric .npy array" in load_error(tiny_log)
    assert_cli_error(tiny_log, capsys, str(path))


def test_missing_2d_visible_fraction_reads_as_unknown(tiny_log):
    edit_manifest(tiny_log, lambda m: m["frames"][0]["boxes_2d"]["CAM_FRONT"][0].pop("visible_fraction"))
    assert np.isnan(read_log(tiny_log).frames[0].boxes_2d["CAM_FRONT"].visible_fraction).all()


def manifest_fields(obj, prefix=()):
    """Every path into a JSON value (keys of objects, the first two items of lists)."""
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from manifest_fields(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:2]):
            yield from manifest_fields(v, (*prefix, i))


def test_any_mistyped_manifest_field_is_a_one_line_error_not_a_crash(tmp_path):
    log = write_tiny_log(tmp_path / "tiny", frames=1)
    original = json.loads((log / MANIFEST).read_text())
    replacements = [None, True, -1, 0.5, math.nan, "x", [], [1.0], {}, {"CAM_FRONT": 1}, ["vehicle"]]
    for path in list(manifest_fields(original))[1:]:
        for value in replacements:
            manifest = copy.deepcopy(original)
            parent = manifest
            for key in path[:-1]:
                parent = parent[key]
            parent[path[-1]] = value
            (log / MANIFEST).write_text(json.dumps(manifest))
            try:
                read_log(log)
            except LogFormatError as e:
                assert "\n" not in str(e), (path, value)
            except Exception as e:  # noqa: BLE001 - the point is that nothing else escapes
                pytest.fail(f"{'.'.join(map(str, path))} = {value!r} raised {type(e).__name__}: {e}")


# --- priorlens info -----------------------------------------------------------------------------


def test_quick_checks_the_manifest_only(tiny_log, capsys):
    image = tiny_log / "images" / "CAM_FRONT" / "000000.jpg"
    data = image.read_bytes()
    image.write_bytes(data[: len(data) // 2])
    capsys.readouterr()
    assert main(["info", str(tiny_log), "--quick"]) == 0
    out = capsys.readouterr()
    assert "manifest only (--quick)" in out.out and out.err == ""
    assert_cli_error(tiny_log, capsys, str(image), "truncated JPEG")


def test_info_prints_the_rig_frames_and_objects(tiny_log, capsys):
    capsys.readouterr()
    assert main(["info", str(tiny_log)]) == 0
    out, err = capsys.readouterr()
    assert err == ""  # no progress bar when stderr is not a terminal
    assert "every file" in out and "3 over 1.00 s (2.0 Hz)" in out
    front = next(line for line in out.splitlines() if line.strip().startswith("CAM_FRONT"))
    assert front.split() == ["CAM_FRONT", "64x48", "32.0", "32.0", "31.5", "23.5", "1.50", "0.00", "1.50", "0.0", "0.0"]
    back = next(line for line in out.splitlines() if line.strip().startswith("CAM_BACK"))
    assert back.split()[6:10] == ["-1.50", "0.00", "1.50", "-180.0"]
    assert "mount at x=0.00 y=0.00 z=1.90 m" in out
    vehicle = next(line for line in out.splitlines() if line.strip().startswith("vehicle"))
    assert vehicle.split() == ["vehicle", "1", "3", "0", "0", "0", "0", "0", "3", "3"]
    assert "100.0 points per sweep (mean of 3 sweeps)" in out
    assert "depth 3/3 frames, instances 3/3 frames" in out


def write_log_with_boxes(path, centers_per_frame, classes_per_frame, tracks_per_frame):
    rig = tiny_rig()
    images = {c.name: np.zeros((c.height, c.width, 3), np.uint8) for c in rig.cameras}
    with LogWriter(path, rig, name=path.name) as w:
        for i, (centers, classes, tracks) in enumerate(
            zip(centers_per_frame, classes_per_frame, tracks_per_frame, strict=True)
        ):
            boxes = [
                {"track_id": t, "class": c, "center": list(xyz), "size": [1.0, 1.0, 1.0], "yaw": 0.0}
                for xyz, c, t in zip(centers, classes, tracks, strict=True)
            ]
            w.add_frame(i, 0.1 * i, np.eye(4), boxes, images)
    return path


def test_statistics_count_box_instances_by_class_and_bev_distance_band(tmp_path):
    # BEV distance hypot(x, y): z does not count; a band holds lower <= d < upper.
    frame0 = [(5.0, 0.0, 30.0), (12.0, 16.0, 0.0), (-19.99, 0.0, 0.0), (0.0, -45.0, 0.0), (60.0, 0.0, 0.0)]
    frame1 = [(6.0, 0.0, 0.0), (0.0, 100.0, 0.0)]
    log = read_log(
        write_log_with_boxes(
            tmp_path / "bands",
            [frame0, frame1],
            [["vehicle", "vehicle", "human", "vehicle", "human"], ["vehicle", "human"]],
            [[1, 2, 3, 4, 5], [1, 6]],
        )
    )
    stats = log_statistics(log)
    assert stats["distance_bands"] == list(DISTANCE_BANDS)
    assert stats["boxes"]["vehicle"] == {"0-20": 2, "20-30": 1, "30-40": 0, "40-50": 1, "50-60": 0, ">60": 0}
    assert stats["boxes"]["human"] == {"0-20": 1, "20-30": 0, "30-40": 0, "40-50": 0, "50-60": 0, ">60": 2}
    assert stats["tracks"] == {"vehicle": 3, "human": 3}
    span = log.frames[-1].timestamp - log.frames[0].timestamp  # from the manifest's timestamps, not a clock
    assert stats["frames"] == 2 and stats["duration_s"] == pytest.approx(span) and span == pytest.approx(0.1)
    assert stats["boxes_2d"] is None and stats["lidar_sweeps"] == 0 and stats["lidar_points_mean"] is None
    assert stats["dense"] == {"depth": 0, "instances": 0}
    json.dumps(stats)  # plain values only


def test_statistics_of_the_tiny_log(tiny_log):
    stats = log_statistics(read_log(tiny_log))
    assert stats["boxes_2d"] == {"vehicle": 3, "human": 0}
    assert stats["lidar_points_mean"] == 100.0 and stats["dense"] == {"depth": 3, "instances": 3}
    front, back = stats["cameras"]
    assert (front["fx"], front["cx"], front["cy"], front["heading_deg"]) == (32.0, 31.5, 23.5, 0.0)
    assert back["position"] == [-1.5, 0.0, 1.5] and back["heading_deg"] == -180.0
    assert stats["lidar_mount"] == [0.0, 0.0, 1.9]
    assert log_statistics(read_log(tiny_log), count_lidar=False)["lidar_points_mean"] is None


def test_statistics_markdown_has_a_row_per_class_and_a_total(tiny_log):
    table = statistics_markdown(log_statistics(read_log(tiny_log))).splitlines()
    assert table[0] == "| class | tracks | 0-20 m | 20-30 m | 30-40 m | 40-50 m | 50-60 m | >60 m | boxes | 2D boxes |"
    assert table[1].startswith("|:---|---:|")
    assert table[2:] == [
        "| vehicle | 1 | 3 | 0 | 0 | 0 | 0 | 0 | 3 | 3 |",
        "| human | 1 | 3 | 0 | 0 | 0 | 0 | 0 | 3 | 0 |",
        "| all | 2 | 6 | 0 | 0 | 0 | 0 | 0 | 6 | 3 |",
    ]


def test_a_copied_log_reads_from_its_new_place(tiny_log, tmp_path):
    moved = shutil.copytree(tiny_log, tmp_path / "elsewhere")
    log = read_log(moved)
    log.validate_files()
    assert log.frames[0].log_dir == moved


def _first_image(log_dir):
    doc = json.loads((log_dir / "manifest.json").read_text())
    return log_dir / doc["frames"][0]["images"]["CAM_FRONT"]


@pytest.mark.parametrize("target", ["fifo", "device", "outside"])
def test_a_symlink_that_is_not_a_regular_file_of_the_log_is_refused_without_hanging(tmp_path, target):
    log_dir = write_tiny_log(tmp_path / "log")
    image = _first_image(log_dir)
    if target == "fifo":  # inside the log folder, but a read would wait for a writer forever
        os.mkfifo(log_dir / "fifo")
        aim = log_dir / "fifo"
    elif target == "device":
        aim = Path("/dev/zero")
    else:
        aim = tmp_path / "elsewhere.jpg"
        aim.write_bytes(image.read_bytes())
    image.unlink()
    image.symlink_to(aim)
    cmd = [sys.executable, "-m", "inspector.cli", "info", str(log_dir)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and image.name in lines[0]
    assert ("not a regular file" if target == "fifo" else "outside the log folder") in lines[0]


def test_a_lidar_header_that_declares_a_huge_array_is_refused_before_allocating(tmp_path):
    log_dir = write_tiny_log(tmp_path / "log")
    doc = json.loads((log_dir / "manifest.json").read_text())
    lidar = log_dir / doc["frames"][0]["lidar"]
    header = "{'descr': '<f4', 'fortran_order': False, 'shape': (50000000000, 4), }"
    header += " " * (117 - len(header)) + "\n"
    lidar.write_bytes(b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode() + b"\0" * 64)
    log = read_log(log_dir)
    with pytest.raises(LogFormatError, match="points declared, more than"):
        log.frames[0].lidar()
    lidar.write_bytes(b"\x93NUMPY\x01\x00\x10\x00{'descr': '<f4'" + b"\xff" * 40)  # a broken header
    with pytest.raises(LogFormatError, match="header does not parse"):
        log.frames[0].lidar()


def test_a_nul_or_control_character_in_a_file_path_is_refused(tmp_path):
    log_dir = write_tiny_log(tmp_path / "log")
    manifest = log_dir / "manifest.json"
    doc = json.loads(manifest.read_text())
    doc["frames"][0]["images"]["CAM_FRONT"] = "images/CAM_FRONT/\u0000.jpg"
    manifest.write_text(json.dumps(doc))
    with pytest.raises(LogFormatError, match="printable characters") as e:
        read_log(log_dir)
    assert "frames[0].images.CAM_FRONT" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("entry", [True, "1.0", [1.0], 10**400])
def test_a_matrix_entry_that_is_not_a_json_number_is_refused(tiny_log, entry):
    edit_manifest(tiny_log, lambda m: m["rig"]["cameras"][0]["K"][0].__setitem__(0, entry))
    with pytest.raises(LogFormatError, match=r"rig.cameras\[0\].K: expected a 3x3 matrix of numbers") as e:
        read_log(tiny_log)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("path", ["images/CAM_FRONT/000000.jpg/", "images//CAM_FRONT/000000.jpg", "./x.jpg", "/x"])
def test_a_file_path_with_a_trailing_slash_or_empty_parts_is_refused(tiny_log, path):
    edit_manifest(tiny_log, lambda m: m["frames"][0]["images"].__setitem__("CAM_FRONT", path))
    with pytest.raises(LogFormatError, match="a path inside the log folder") as e:
        read_log(tiny_log)
    assert "frames[0].images.CAM_FRONT" in str(e.value) and "\n" not in str(e.value)


def test_a_manifest_linked_to_another_logs_manifest_is_refused(tmp_path):
    a, b = write_tiny_log(tmp_path / "a"), write_tiny_log(tmp_path / "b")
    (b / MANIFEST).unlink()
    (b / MANIFEST).symlink_to(a / MANIFEST)
    with pytest.raises(LogFormatError, match="outside the log folder") as e:
        read_log(b)
    assert "\n" not in str(e.value)


def test_a_jpeg_decodes_reduced_in_its_dct_to_the_picture_scaled_down():
    from model.data.codecs import reduction

    log = read_log(Path(__file__).resolve().parents[1] / "sample_logs" / "nuscenes-demo")
    frame = log.frames[0]
    full = frame.image("CAM_FRONT")
    quarter = frame.image("CAM_FRONT", 4)
    assert full.shape == (900, 1600, 3) and quarter.shape == (225, 400, 3)
    scaled = cv2.resize(full, (400, 225), interpolation=cv2.INTER_AREA)
    assert np.abs(quarter.astype(int) - scaled.astype(int)).mean() < 4  # the same picture
    assert reduction(1600, 900, (320, 1)) == 4 and reduction(1600, 900, (352, 192)) == 4
    assert reduction(384, 224, (320, 1)) == 1 and reduction(64, 48, (320, 1)) == 1
    assert reduction(1600, 900, (100, 100)) == 8 and reduction(1600, 900, (401, 1)) == 2
