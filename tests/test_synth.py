"""The synthetic world's ground truth: determinism, masks, depth, occlusion, motion, presets."""

from __future__ import annotations

import numpy as np
import pytest

from inspector.cli import main
from model.data.log import read_log
from model.data.synth import assets
from model.data.synth.generate import PRESET_BASE, PRESET_SPAN, SynthOptions, generate_log, preset_seed
from model.data.synth.mesh import box
from model.data.synth.render import Renderer
from model.data.synth.rig import make_rig
from model.data.synth.world import Agent, Motion, StreetLayout, World, draw_lighting, draw_world
from model.geometry import box_corners, invert_transform, project_ego_points, transform_points

SMALL = dict(width=192, height=112)


@pytest.fixture(scope="module")
def rendered():
    """Three frames of a test-preset world at a small resolution."""
    seed = preset_seed("test", 5)
    world = draw_world(seed, 3)
    rig = make_rig(np.random.default_rng([seed, 1]), **SMALL)
    renderer = Renderer(world, rig)
    return rig, [renderer.render(i) for i in range(3)]


def test_same_seed_gives_byte_identical_logs(tmp_path):
    opts = SynthOptions(frames=2, width=128, height=80)
    a = generate_log("test", 3, tmp_path / "a", opts)
    b = generate_log("test", 3, tmp_path / "b", opts)
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert files_a == files_b and len(files_a) > 10
    for rel in files_a:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    c = generate_log("test", 4, tmp_path / "c", opts)
    assert (c / "manifest.json").read_bytes() != (a / "manifest.json").read_bytes()


def test_generated_log_reads_back_with_every_file(tmp_path):
    path = generate_log("val", 0, tmp_path, SynthOptions(frames=2, width=128, height=80))
    log = read_log(path)
    log.validate_files()
    assert len(log.rig.cameras) == 6 and len(log) == 2
    frame = log.frames[0]
    assert frame.lidar().shape[1] == 4 and len(frame.lidar()) > 1000
    assert frame.depth("CAM_FRONT").shape == (80, 128)


def test_2d_boxes_enclose_exactly_their_instance_pixels(rendered):
    rig, frames = rendered
    checked = 0
    for fr in frames:
        for cam in fr.cameras.values():
            ids_in_mask = set(np.unique(cam.instances)) - {0}
            assert {b["track_id"] for b in cam.boxes_2d} == ids_in_mask
            for b in cam.boxes_2d:
                rows, cols = np.nonzero(cam.instances == b["track_id"])
                assert b["pixels"] == len(rows) > 0
                assert b["xyxy"] == [cols.min() - 0.5, rows.min() - 0.5, cols.max() + 0.5, rows.max() + 0.5]
                checked += 1
    assert checked > 20


def test_projected_centre_of_unoccluded_objects_lies_in_their_mask_box(rendered):
    rig, frames = rendered
    checked = 0
    for fr in frames:
        boxes = {b["track_id"]: np.array(b["center"] + b["size"] + [b["yaw"]]) for b in fr.boxes}
        for cam in rig.cameras:
            for b in fr.cameras[cam.name].boxes_2d:
                if b["visible_fraction"] < 0.8 or b["track_id"] not in boxes:
                    continue
                uv, z = project_ego_points(boxes[b["track_id"]][:3], cam.K, cam.T_ego_cam)
                x0, y0, x1, y1 = b["xyxy"]
                assert z > 0 and x0 - 1 <= uv[0] <= x1 + 1 and y0 - 1 <= uv[1] <= y1 + 1
                checked += 1
    assert checked >= 3


def test_depth_at_instance_pixels_matches_the_object_distance(rendered):
    rig, frames = rendered
    checked = 0
    for fr in frames:
        boxes = {b["track_id"]: np.array(b["center"] + b["size"] + [b["yaw"]]) for b in fr.boxes}
        for cam in rig.cameras:
            out = fr.cameras[cam.name]
            for b in out.boxes_2d:
                if b["track_id"] not in boxes:
                    continue
                corners = transform_points(invert_transform(cam.T_ego_cam), box_corners(boxes[b["track_id"]]))
                d = out.depth[out.instances == b["track_id"]]
                assert corners[:, 2].min() - 0.05 <= d.min() and d.max() <= corners[:, 2].max() + 0.05
                checked += 1
    assert checked > 20


def _wall_world(seed: int = 1) -> World:
    """A hand-built world: a wall 10 m ahead, a car hidden behind it, a person in plain view."""
    rng = np.random.default_rng(seed)
    layout = StreetLayout(1, False, 3.0, (), -100.0, 100.0)
    wall = box((12.0, 0.0, 3.0), (0.5, 30.0, 6.0), (0.5, 0.5, 0.5))
    car = Agent(1, "car", Motion(20.0, 0.0, 0.0, 0.0, facing=0.0), assets.vehicle("car", rng), 1)
    person = Agent(2, "pedestrian", Motion(8.0, -0.8, 0.0, 0.0, facing=0.5), assets.human(rng, 1.8), 2)
    ego = Motion(0.0, 0.0, 0.0, 0.0, facing=0.0)
    return World(seed, layout, draw_lighting(rng), wall, np.zeros((0, 3)), [car, person], ego, 1)


def test_fully_occluded_object_has_a_3d_box_but_no_2d_box():
    world = _wall_world()
    frame = Renderer(world, make_rig(None, **SMALL)).render(0)
    assert {b["track_id"] for b in frame.boxes} == {1, 2}
    for cam in frame.cameras.values():
        assert 1 not in {b["track_id"] for b in cam.boxes_2d}
        assert not (cam.instances == 1).any()
    car = next(b for b in frame.boxes if b["track_id"] == 1)
    assert car["visibility"] == 0.0
    person = [b for b in frame.cameras["CAM_FRONT"].boxes_2d if b["track_id"] == 2]
    assert len(person) == 1 and person[0]["visible_fraction"] > 0.9


def test_lidar_hits_objects_and_counts_points_in_their_boxes():
    frame = Renderer(_wall_world(), make_rig(None, **SMALL)).render(0)
    person = next(b for b in frame.boxes if b["track_id"] == 2)
    car = next(b for b in frame.boxes if b["track_id"] == 1)
    assert person["lidar_points"] > 5
    assert car["lidar_points"] == 0  # behind the wall
    assert np.abs(frame.lidar[:, :3]).max() <= 100.5


def test_objects_move_smoothly_and_keep_their_track_ids(tmp_path):
    seed = preset_seed("train", 2)
    world = draw_world(seed, 4)
    renderer = Renderer(world, make_rig(None, 96, 64), lidar_beams=0)
    frames = [renderer.render(i) for i in range(4)]
    world_centres = []
    for fr in frames:
        world_centres.append({b["track_id"]: transform_points(fr.T_world_ego, np.array(b["center"])) for b in fr.boxes})
    common = set(world_centres[0]) & set(world_centres[-1])
    assert len(common) > 10
    for a, b in zip(world_centres, world_centres[1:]):
        for tid in set(a) & set(b):
            assert np.linalg.norm(a[tid] - b[tid]) < 0.5 * 15.0  # at most 15 m/s over 0.5 s
    ego_steps = np.diff([fr.T_world_ego[0, 3] for fr in frames])
    assert (ego_steps > 0).all() and np.ptp(ego_steps) < 0.5


def test_world_has_the_promised_mix_of_objects_and_clutter():
    world = draw_world(preset_seed("test", 0), 40)
    subtypes = {a.subtype for a in world.agents}
    assert {"car", "van", "truck", "pedestrian"} <= subtypes
    heights = [a.model.size[2] for a in world.agents if a.subtype == "pedestrian"]
    assert 1.5 <= min(heights) and max(heights) <= 1.95 and np.ptp(heights) > 0.3
    for kind in ("building", "street_light", "tree"):
        assert world.clutter_counts[kind] > 0
    vehicle_parts = world.agents[0].model.mesh.num_triangles
    assert vehicle_parts > 12  # more than one box


def test_presets_never_share_seeds():
    ranges = sorted((base, base + PRESET_SPAN) for base in PRESET_BASE.values())
    for (_, hi), (lo, _) in zip(ranges, ranges[1:]):
        assert hi <= lo
    with pytest.raises(ValueError, match="--seed"):
        preset_seed("train", PRESET_SPAN)


def test_rig_calibration_differs_between_logs():
    a = make_rig(np.random.default_rng([preset_seed("test", 0), 1]))
    b = make_rig(np.random.default_rng([preset_seed("test", 1), 1]))
    assert [c.name for c in a.cameras] == [
        "CAM_FRONT", "CAM_FRONT_LEFT", "CAM_FRONT_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT"
    ]  # fmt: skip
    assert not np.allclose(a.cameras[0].T_ego_cam, b.cameras[0].T_ego_cam)
    assert np.abs(a.cameras[0].T_ego_cam - b.cameras[0].T_ego_cam).max() < 0.2


def test_visible_fraction_silhouette_agrees_with_ray_casting():
    world = _wall_world()
    renderer = Renderer(world, make_rig(None, 384, 224))
    frame = renderer.render(0)
    cam = renderer.rig.camera("CAM_FRONT")
    mesh, _ = renderer._scene_mesh(0.0, invert_transform(frame.T_world_ego))
    filled = renderer._silhouette_pixels(cam, mesh, mesh.triangles[mesh.instance == 2])
    cast = renderer._silhouette_by_rays(cam, mesh, mesh.triangles[mesh.instance == 2], budget=200_000)
    visible = (frame.cameras["CAM_FRONT"].instances == 2).sum()
    assert abs(filled - cast) / cast < 0.1
    assert visible <= filled * 1.05


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--logs", "0"], "--logs: expected an integer >= 1"),
        (["--frames", "0"], "--frames: expected an integer >= 1"),
        (["--seed", "999999", "--logs", "2"], "--seed/--logs"),
        (["--seed", "-1"], "--seed: expected 0 <= seed"),
        (["--width", "8"], "--width/--height"),
    ],
)
def test_synth_rejects_bad_flags_in_one_line(tmp_path, capsys, flags, message):
    code = main(["synth", "--preset", "test", "--out", str(tmp_path / "out"), *flags])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith(f"priorlens: error: {message}") and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_synth_command_writes_logs_with_a_progress_bar(tmp_path, capsys):
    args = ["synth", "--preset", "val", "--logs", "1", "--frames", "2", "--seed", "7"]
    code = main([*args, "--out", str(tmp_path), "--width", "96", "--height", "64", "--no-dense"])
    err = capsys.readouterr().err
    assert code == 0
    assert "2/2" in err and "frame" in err  # tqdm's bar on stderr
    log = read_log(tmp_path / "val-000007")
    assert log.source["seed"] == preset_seed("val", 7)
    assert not log.frames[0].depth_files and log.frames[0].lidar_file
