"""Scene builders of the decoder, the BEV and the camera views: the arrays are what the geometry says."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from inspector.bev import BEV_RANGE, BEV_SIZE, bev_layers, bev_pixels, draw_bev
from inspector.camera_views import CameraLayers, camera_layers, draw_camera, project_box_edges
from inspector.colours import BEV_BACKGROUND, COMPARE_COLOR
from inspector.decoder_scene import (
    query_colors,
    query_paths,
    ray_ids,
    reference_points,
    score_shaded_colors,
    source_rays,
)
from model.data.log import read_log
from model.detector.inspection import Inspection
from model.detector.trace import FROM_LIDAR, FROM_RAY, QueryOrigins
from model.detector.what_ifs import WhatIf
from model.geometry import project_ego_points
from model.priors.oracle import OracleKnobs
from tests.conftest import write_small_zoo


@pytest.fixture
def run(tmp_path, tiny_log):
    """A feat,loc decoder run on the tiny log with the oracle's boxes: one ray, in CAM_FRONT."""
    zoo = write_small_zoo(tmp_path / "zoo", ("feat,loc", "none"))
    inspection = Inspection(zoo / "backbone", zoo)
    frame = read_log(tiny_log).frames[0]
    return frame, inspection.run(frame, "feat,loc", WhatIf(oracle=OracleKnobs()))


def test_reference_points_project_where_the_geometry_puts_them(run):
    frame, result = run
    camera = frame.rig.cameras[0]
    for layer in range(len(result.trace.layers)):
        points, colors = reference_points(result.trace, layer)
        assert points.shape == (len(result.trace.origins), 3) and colors.shape == points.shape
        layers = camera_layers(camera, np.zeros((0, 7)), [], np.zeros((0, 7)), [], points=points, point_colors=colors)
        uv, depth = project_ego_points(points.astype(np.float64), camera.K, camera.T_ego_cam)
        inside = (depth > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] < camera.width - 0.5)
        inside &= (uv[:, 1] >= -0.5) & (uv[:, 1] < camera.height - 0.5)
        np.testing.assert_allclose(layers.points, uv[inside], atol=1e-6)


def test_source_rays_start_at_the_camera_and_pass_through_the_box_centroid(run):
    frame, result = run
    trace = result.trace
    T = np.stack([c.T_ego_cam for c in frame.rig.cameras])
    segments, colors, ids = source_rays(trace, T)
    assert len(segments) == 1 and ids.tolist() == [0]  # camera 0, detection 0
    np.testing.assert_allclose(segments[0, 0], T[0][:3, 3], atol=1e-6)
    cam = frame.rig.cameras[0]
    members = trace.initial_reference.numpy()[ray_ids(trace.origins) == 0].astype(np.float64)
    far = members[np.argmax(np.linalg.norm(members - T[0][:3, 3], axis=1))]
    np.testing.assert_allclose(segments[0, 1], far, atol=1e-5)
    # Points inside the decoder's range (|x| < 60 m) lie exactly on the ray through the centroid.
    uv, depth = project_ego_points(members[np.abs(members[:, 0]) < 59.9], cam.K, cam.T_ego_cam)
    x0, y0, x1, y1 = frame.boxes_2d["CAM_FRONT"].xyxy[0]
    np.testing.assert_allclose(uv, np.tile([(x0 + x1) / 2, (y0 + y1) / 2], (len(uv), 1)), atol=1e-3)
    np.testing.assert_allclose(np.diff(np.sort(depth)), 5.0, atol=1e-3)
    assert (colors[0] == query_colors(trace.origins)[ray_ids(trace.origins) == 0][0]).all()


def test_source_rays_end_at_each_rays_farthest_reference_over_many_rays():
    """Several cameras and detections, queries of a ray interleaved with others and in no order
    of depth: each ray still runs from its camera to its farthest initial reference point."""
    rng = np.random.default_rng(3)
    q = 90
    kind = np.where(rng.random(q) < 0.8, FROM_RAY, FROM_LIDAR)
    camera, detection = rng.integers(0, 4, q), rng.integers(0, 5, q)
    camera[kind != FROM_RAY] = -1
    initial = rng.normal(0, 20, (q, 3)).astype(np.float32)
    initial[7] = initial[8]  # two members at the same distance: the first is taken
    camera[8], detection[8], kind[7:9] = camera[7], detection[7], FROM_RAY
    T = np.tile(np.eye(4), (4, 1, 1))
    T[:, :3, 3] = rng.normal(0, 2, (4, 3))
    origins = QueryOrigins(
        torch.as_tensor(kind), torch.as_tensor(camera), torch.as_tensor(detection),
        torch.zeros(q, dtype=torch.long), torch.full((q,), -1, dtype=torch.long),
    )  # fmt: skip
    trace = SimpleNamespace(origins=origins, initial_reference=torch.as_tensor(initial))
    segments, colors, ids = source_rays(trace, T)
    every = ray_ids(origins)
    assert ids.tolist() == sorted(set(every[every >= 0].tolist())) and len(ids) > 10
    for segment, rid in zip(segments, ids):
        members = np.flatnonzero(every == rid)
        centre = T[rid // 100000][:3, 3]
        far = members[np.argmax(np.linalg.norm(initial[members] - centre, axis=1))]
        np.testing.assert_allclose(segment, [centre, initial[far]], atol=1e-6)
    assert (colors[:, 0] == colors[:, 1]).all() and len(colors) == len(ids)
    empty = SimpleNamespace(origins=QueryOrigins.learned(4), initial_reference=torch.zeros(4, 3))
    assert [a.shape for a in source_rays(empty, T)] == [(0, 2, 3), (0, 2, 3), (0,)]


def test_query_paths_run_from_the_first_reference_to_the_predicted_centre(run):
    _, result = run
    trace = result.trace
    queries = np.array([0, 3])
    segments, colors = query_paths(trace, queries)
    steps = len(trace.layers)
    assert segments.shape == (2 * steps, 2, 3) and colors.shape == (2 * steps, 2, 3)
    path0 = segments[:steps]
    np.testing.assert_allclose(path0[0, 0], trace.layers[0].reference[0].numpy(), atol=1e-6)
    np.testing.assert_allclose(path0[-1, 1], trace.layers[-1].boxes[0, :3].numpy(), atol=1e-6)
    np.testing.assert_allclose(path0[1:, 0], path0[:-1, 1])  # a connected path
    short, _ = query_paths(trace, queries, upto=0)
    assert len(short) == 2
    np.testing.assert_allclose(short[0, 1], trace.layers[0].boxes[0, :3].numpy(), atol=1e-6)


def test_bev_circles_sit_at_the_predicted_centres(run):
    frame, result = run
    trace = result.trace
    last = trace.layers[-1]
    centres, scores = last.boxes[:, :3].numpy(), last.scores.max(1).values.numpy()
    pred = {k: v[:5] for k, v in result.layer_predictions(len(trace.layers) - 1).items()}
    layers = bev_layers(
        frame.boxes, frame.classes, pred["boxes"], score_shaded_colors(pred["classes"], pred["scores"]),
        centres, scores, np.zeros((0, 2, 3)), np.zeros((0, 3)),
    )  # fmt: skip
    np.testing.assert_allclose(layers.query_centres, bev_pixels(centres[:, :2]))
    # Forward is up the image, left is left; pixel centres at integers.
    per_px = 2 * BEV_RANGE / BEV_SIZE
    np.testing.assert_allclose(bev_pixels([[10.0, 0.0]]), [[BEV_SIZE / 2 - 0.5, BEV_SIZE / 2 - 0.5 - 10 / per_px]])
    np.testing.assert_allclose(bev_pixels([[0.0, 5.0]]), [[BEV_SIZE / 2 - 0.5 - 5 / per_px, BEV_SIZE / 2 - 0.5]])
    image = draw_bev(layers)
    assert image.shape == (BEV_SIZE, BEV_SIZE, 3)
    col, row = bev_pixels(frame.boxes[0, :2]).round().astype(int)  # the car ahead is filled in
    assert (image[row, col] != BEV_BACKGROUND).any()


def test_box_edges_are_projected_and_clipped_at_the_near_plane(run):
    frame, _ = run
    camera = frame.rig.cameras[0]  # front camera at x = 1.5 m looking along +x
    ahead = np.array([[10.0, 0.0, 1.0, 2.0, 2.0, 2.0, 0.0]])
    edges, owner = project_box_edges(ahead, camera)
    assert len(edges) == 12 and (owner == 0).all()
    behind = np.array([[-10.0, 0.0, 1.0, 2.0, 2.0, 2.0, 0.0]])
    assert len(project_box_edges(behind, camera)[0]) == 0
    across = np.array([[1.5, 0.0, 1.0, 4.0, 2.0, 2.0, 0.0]])  # straddles the camera plane
    edges, _ = project_box_edges(across, camera)
    assert 0 < len(edges) <= 12 and np.isfinite(edges).all()


def test_sampling_locations_are_drawn_where_they_are(run):
    frame, _ = run
    camera = frame.rig.cameras[0]
    image = np.zeros((camera.height, camera.width, 3), np.uint8)
    layers = CameraLayers(np.zeros((0, 2, 2)), np.zeros((0, 3)), np.zeros((0, 2, 2)), np.zeros((0, 3)))
    layers.samples = np.array([[31.0, 23.0]])
    tile = draw_camera(image, "", layers, tile_width=camera.width * 2)  # scale 2
    cx, cy = (31.0 + 0.5) * 2 - 0.5, (23.0 + 0.5) * 2 - 0.5
    ring = tile[int(round(cy)) - 6 : int(round(cy)) + 7, int(round(cx)) - 6 : int(round(cx)) + 7].max(axis=2)
    assert ring.max() > 100 and ring[6, 6] == 0  # a ring around the location, hollow in the middle


def test_a_click_ray_picks_the_nearest_reference_point_in_front():
    from inspector.decoder_scene import nearest_to_ray

    points = np.array([[10.0, 0.5, 0.0], [10.0, -3.0, 0.0], [-10.0, 0.0, 0.0]])
    origin, direction = np.zeros(3), np.array([2.0, 0.0, 0.0])
    assert nearest_to_ray(points, origin, direction, 2.0) == 0
    assert nearest_to_ray(points, origin, -direction, 2.0) == 2  # only what lies ahead of the eye
    assert nearest_to_ray(points[1:2], origin, direction, 2.0) == -1  # too far from the ray
    assert nearest_to_ray(np.zeros((0, 3)), origin, direction, 2.0) == -1


def test_frame_views_compose_the_cameras_and_the_bev(run):
    from inspector.frame_view import DrawOptions, bev_view, camera_tiles, camera_views, result_drawables

    frame, result = run
    images = [frame.image(c.name) for c in frame.rig.cameras]
    bases = camera_tiles(frame, images, tile_width=128)
    options = DrawOptions(min_score=0.0)
    mosaic = camera_views(frame, images, bases, result_drawables(frame, result, options), options, columns=2)
    assert mosaic.shape == (96, 256, 3)  # two 64 x 48 cameras at 128 px wide, side by side
    options = DrawOptions(min_score=1.1)  # nothing above the threshold
    drawn = result_drawables(frame, result, options)
    plain = bev_view(frame, drawn, options)
    box = np.array([[20.0, 20.0, 1.0, 6.0, 3.0, 2.0, 0.0]])
    drawn.compare = {"boxes": box}
    with_overlay = bev_view(frame, drawn, options, overlay=True)
    col, row = bev_pixels(box[0, :2] + [3.0, 0.0]).round().astype(int)  # the front edge's middle
    near = with_overlay[row - 1 : row + 2, col - 1 : col + 2].reshape(-1, 3)
    assert (np.abs(near.astype(int) - COMPARE_COLOR).sum(1) < 60).any()
    assert not (
        np.abs(plain[row - 1 : row + 2, col - 1 : col + 2].reshape(-1, 3).astype(int) - COMPARE_COLOR).sum(1) < 60
    ).any()


def test_shown_predictions_follow_the_duplicate_suppression_toggle(run):
    import dataclasses

    import torch

    from inspector.frame_view import DrawOptions, shown_predictions

    frame, result = run
    last = result.trace.layers[-1]
    # Two confident vehicles half a metre apart: one object found twice.
    boxes, scores = last.boxes.clone(), torch.zeros_like(last.scores)
    boxes[1, :3] = boxes[0, :3] + torch.tensor([0.5, 0.0, 0.0])
    scores[0, 0], scores[1, 0] = 0.9, 0.8
    layers = [*result.trace.layers[:-1], dataclasses.replace(last, boxes=boxes, scores=scores)]
    result = dataclasses.replace(result, trace=dataclasses.replace(result.trace, layers=layers))
    raw = shown_predictions(result, DrawOptions(min_score=0.5, nms=False))
    kept = shown_predictions(result, DrawOptions(min_score=0.5))
    assert raw["queries"].tolist() == [0, 1] and kept["queries"].tolist() == [0]
    # Without suppression the frame's outcomes count every raw pair of the last block.
    assert len(result.outcomes(frame, 0.5, nms=False)["pred_match"]) == last.scores.numel()


def test_ground_truth_drawn_once_on_the_tiles_gives_the_same_views(run):
    from inspector.frame_view import DrawOptions, camera_tiles, camera_views, result_drawables

    frame, result = run
    images = [frame.image(c.name) for c in frame.rig.cameras]
    options = DrawOptions(min_score=0.0)
    drawn = result_drawables(frame, result, options)
    per_redraw = camera_views(frame, images, camera_tiles(frame, images, 128), drawn, options)
    once = camera_views(frame, images, camera_tiles(frame, images, 128, gt=True), drawn, options, gt_on_bases=True)
    assert np.array_equal(per_redraw, once)
    assert not np.array_equal(
        once, camera_views(frame, images, camera_tiles(frame, images, 128), drawn, options, gt_on_bases=True)
    )


def test_tiles_scaled_from_the_frustum_pictures_are_the_tiles_and_resize_nothing_again(run, monkeypatch):
    import cv2

    from inspector.frame_view import camera_tiles
    from inspector.scene import frustum_image

    frame, _ = run
    images = [frame.image(c.name) for c in frame.rig.cameras]
    width = min(img.shape[1] for img in images) // 2
    scaled = [frustum_image(img, max_width=width) for img in images]
    resizes = []
    resize = cv2.resize
    monkeypatch.setattr(cv2, "resize", lambda *a, **k: (resizes.append(1), resize(*a, **k))[1])
    for gt in (False, True):
        resizes.clear()
        again = camera_tiles(frame, images, width, gt=gt, scaled=scaled)
        assert not resizes
        for a, b in zip(again, camera_tiles(frame, images, width, gt=gt)):
            assert np.array_equal(a, b)
        assert len(resizes) == len(images)  # without them, each tile is scaled from its image
    resizes.clear()
    other = camera_tiles(frame, images, width + 8, scaled=scaled)  # another width: from the images
    assert [t.shape[1] for t in other] == [width + 8] * len(images) and len(resizes) == len(images)


@pytest.fixture
def two_slots(run):
    """``(server, nodes, frame, result)``: a viser server whose scene has two result slots, and the
    run's frame and decoder result."""
    import viser

    from inspector.export.viser_recording import free_port
    from inspector.scene_nodes import SceneNodes

    frame, result = run
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        yield server, SceneNodes(server.scene, frame.rig, slots=2), frame, result
    finally:
        server.stop()


def _two_blocks(frame, result, options):
    """The drawables of blocks 0 and 1 of ``result`` under ``options``."""
    import dataclasses

    from inspector.frame_view import result_drawables

    return [result_drawables(frame, result, dataclasses.replace(options, layer=k)) for k in range(2)]


def test_a_live_tab_keeps_every_blocks_layers_and_a_block_change_only_switches_visibility(two_slots):
    from inspector.frame_view import DrawOptions
    from inspector.scene_nodes import PER_BLOCK, PER_SLOT, SceneNodes

    server, nodes, frame, result = two_slots
    options = DrawOptions(layer=0, min_score=0.0)
    blocks = _two_blocks(frame, result, options)
    nodes.show_result(frame, blocks[0], options, blocks)
    assert not any(nodes.nodes[name].visible for name in PER_BLOCK + PER_SLOT)  # the single nodes stand aside
    held = nodes._slots[0].blocks
    for k in range(2):
        np.testing.assert_allclose(held[k]["refs"].points, result.trace.layers[k].reference.numpy(), atol=1e-3)
    assert nodes.shown("refs") is held[0]["refs"] and nodes.shown("refs").visible
    assert nodes.shown("rays") is nodes._slots[0].nodes["rays"]
    assert not held[1]["refs"].visible
    before = held[1]["refs"].points.copy()
    nodes.show_block(1)  # the block changes, nothing is redrawn
    assert nodes.shown("refs") is held[1]["refs"] and nodes.shown("refs").visible
    assert not held[0]["refs"].visible and np.array_equal(nodes.shown("refs").points, before)
    nodes.show_result(frame, blocks[1], dataclasses.replace(options, refs=False), blocks)  # a layer off stays off
    nodes.show_block(0)
    assert not held[0]["refs"].visible and not held[1]["refs"].visible
    # The shown block first, the other left out, then drawn hidden: a redraw's two batches.
    nodes.show_result(frame, blocks[0], options, [blocks[0], None], slot=1)
    later = nodes._slots[1].blocks[1]["refs"]
    assert nodes.shown("refs").visible and not later.visible and not nodes._slots[1].wanted[1]["refs"]
    nodes.fill_blocks(1, {1: blocks[1]}, options)
    assert not later.visible
    np.testing.assert_allclose(later.points, result.trace.layers[1].reference.numpy(), atol=1e-3)
    nodes.show_block(1)
    assert nodes.shown("refs") is later and later.visible
    with pytest.raises(ValueError, match="slot: expected 0 to 1, got 2"):
        nodes.show_result(frame, blocks[0], options, blocks, slot=2)
    # A recording draws the shown block alone, in the single nodes.
    single = SceneNodes(server.scene, frame.rig)
    single.show_result(frame, blocks[1], options)
    assert single.shown("refs") is single.nodes["refs"] and single.nodes["refs"].visible


def test_a_staged_result_stays_hidden_until_shown_and_showing_it_only_switches_visibility(two_slots):
    import dataclasses

    from inspector.frame_view import DrawOptions

    _, nodes, frame, result = two_slots
    options = DrawOptions(layer=1, min_score=0.0)
    shown = _two_blocks(frame, result, options)
    # Another result: the same trace with its reference points moved by a metre.
    moved = [dataclasses.replace(d, refs=d.refs + 1.0) for d in shown]
    nodes.show_result(frame, shown[1], options, shown, slot=0)
    with pytest.raises(ValueError, match="slot: 0 is shown"):
        nodes.stage(0, moved[1], options, moved)
    nodes.stage(1, moved[1], options, moved)
    staged = nodes._slots[1]
    assert not any(n.visible for block in staged.blocks for n in block.values())
    assert not staged.nodes["rays"].visible
    np.testing.assert_allclose(staged.blocks[1]["refs"].points, shown[1].refs + 1.0, atol=1e-5)
    assert nodes.shown("refs") is nodes._slots[0].blocks[1]["refs"]
    points = staged.blocks[1]["refs"].points
    nodes.show_staged(frame, moved[1], options, 1)
    assert nodes.shown("refs") is staged.blocks[1]["refs"] and staged.blocks[1]["refs"].visible
    assert staged.blocks[1]["refs"].points is points  # shown as staged, not drawn again
    assert not any(n.visible for block in nodes._slots[0].blocks for n in block.values())
    assert staged.nodes["rays"].visible == (len(shown[1].rays) > 0)


def _spread_scores(result, low: float, high: float):
    """``result`` with the best predictions of every block (suppressed and raw) scored evenly from
    ``low`` to ``high``: an untrained decoder scores them all about alike."""
    import dataclasses

    memo = {}
    for layer in range(len(result.trace.layers)):
        for nms in (True, False):
            pred = dict(result.layer_predictions(layer, nms=nms))
            pred["scores"] = np.linspace(low, high, len(pred["scores"])).astype(np.float32)
            memo[(layer, nms)] = pred
    spread = dataclasses.replace(result)
    spread.layer_memo = memo
    return spread


def _shown_segments(nodes, block: int) -> np.ndarray:
    """The predicted boxes' segments the shown slot shows for ``block``, rows sorted ``[S, 6]``."""
    from inspector.scene_nodes import BAND_LAYERS

    held = nodes._slots[nodes._shown[0]].blocks[block]
    shown = [held[n].points.reshape(-1, 6) for n in ("pred",) + BAND_LAYERS if held[n].visible]
    rows = np.concatenate(shown) if shown else np.zeros((0, 6))
    return rows[np.lexsort(rows.T[::-1])]


def test_a_threshold_within_the_score_bands_only_switches_visibility(two_slots):
    import dataclasses

    from inspector.decoder_scene import prediction_segments
    from inspector.frame_view import SCORE_BANDS, SCORE_STEP, DrawOptions, result_drawables
    from inspector.scene_nodes import BAND_LAYERS

    _, nodes, frame, result = two_slots
    result = _spread_scores(result, 0.1, 0.6)
    options = DrawOptions(layer=1, min_score=0.3)
    blocks = [result_drawables(frame, result, dataclasses.replace(options, layer=k)) for k in range(2)]
    nodes.show_result(frame, blocks[1], options, blocks)
    held = nodes._slots[0].blocks[1]
    sent = {name: held[name].points for name in ("pred",) + BAND_LAYERS}
    assert all(nodes._slots[0].wanted[1][name] for name in sent)  # every band holds some
    for steps in range(-SCORE_BANDS, SCORE_BANDS + 1):
        drawn = result_drawables(frame, result, dataclasses.replace(options, min_score=0.3 + steps * SCORE_STEP))
        nodes.show_staged(frame, drawn, options, 0)
        pred = drawn.pred
        expected = prediction_segments(pred["boxes"], pred["classes"], pred["scores"], 0.0)[0].reshape(-1, 6)
        np.testing.assert_allclose(_shown_segments(nodes, 1), expected[np.lexsort(expected.T[::-1])], atol=1e-4)
        assert all(held[name].points is points for name, points in sent.items())  # nothing sent again
    nodes.show_block(0)  # another block shows at the same threshold
    drawn = result_drawables(frame, result, DrawOptions(layer=0, min_score=0.3 + SCORE_BANDS * SCORE_STEP))
    expected = prediction_segments(drawn.pred["boxes"], drawn.pred["classes"], drawn.pred["scores"], 0.0)[0]
    assert len(_shown_segments(nodes, 0)) == len(expected.reshape(-1, 6)) > 0
    outside = result_drawables(frame, result, dataclasses.replace(options, min_score=0.3 + 3 * SCORE_STEP))
    with pytest.raises(ValueError, match="outside the score bands of slot 0"):
        nodes.show_staged(frame, outside, options, 0)
    # Drawn again around the threshold shown (0.4), the bands reach two steps either side of it; what shows
    # does not change, the block left out waits for a fill.
    at = dataclasses.replace(options, min_score=0.4)
    nodes.show_staged(frame, result_drawables(frame, result, at), at, 0)
    before = _shown_segments(nodes, 1)
    nodes.reband(0, {1: result_drawables(frame, result, at)}, at)
    np.testing.assert_array_equal(_shown_segments(nodes, 1), before)
    assert nodes.missing_blocks(0, 2) == [0]
    for threshold in (0.3, 0.45, 0.5):
        drawn = result_drawables(frame, result, dataclasses.replace(options, min_score=threshold))
        nodes.show_staged(frame, drawn, options, 0)
        pred = drawn.pred
        expected = prediction_segments(pred["boxes"], pred["classes"], pred["scores"], 0.0)[0].reshape(-1, 6)
        np.testing.assert_allclose(_shown_segments(nodes, 1), expected[np.lexsort(expected.T[::-1])], atol=1e-4)
    assert not nodes.shows_threshold(0, 0.25) and not nodes.shows_threshold(0, 0.55)
