"""The pure scene builders: boxes as segments, colours, camera frustum poses, info text."""

from __future__ import annotations

import numpy as np
import pytest

from inspector.camera_views import tile_grid
from inspector.colours import CLASS_COLORS, UNKNOWN_COLOR
from inspector.scene import (
    box_heading_segments,
    box_line_segments,
    camera_frustum_pose,
    class_colors,
    ego_segments,
    frame_summary,
    frustum_image,
    ground_truth_segments,
    lidar_colors,
)
from model.classes import HUMAN, VEHICLE
from model.data.log import Camera
from model.geometry import (
    BOX_EDGES,
    box_corners,
    camera_rotation,
    intrinsics_from_fov,
    make_transform,
    project_ego_points,
    rotation_from_wxyz,
    transform_points,
)

BOXES = np.array(
    [
        [10.0, 0.5, 0.75, 4.5, 1.8, 1.5, 0.1],
        [-8.0, -2.0, 0.85, 0.5, 0.6, 1.7, 1.2],
        [3.0, 7.0, 1.2, 10.0, 2.5, 3.0, -2.9],
    ]
)
COLORS = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], dtype=np.uint8)


def _camera(yaw: float, pitch: float, width: int = 448, height: int = 256) -> Camera:
    T = make_transform(camera_rotation(yaw, pitch), np.array([1.2, 0.4, 1.6]))
    return Camera("CAM", intrinsics_from_fov(np.deg2rad(70.0), width, height), width, height, T)


def test_box_segments_are_the_twelve_edges_between_corners():
    segments, colors = box_line_segments(BOXES, COLORS)
    assert segments.shape == (len(BOXES) * 12, 2, 3) and colors.shape == segments.shape
    corners = box_corners(BOXES)  # [N, 8, 3]
    np.testing.assert_allclose(segments.reshape(len(BOXES), 12, 2, 3), corners[:, BOX_EDGES], atol=1e-5)
    for i, color in enumerate(COLORS):
        assert (colors[12 * i : 12 * (i + 1)] == color).all()


def test_box_edge_lengths_are_four_lengths_four_widths_four_heights():
    segments, _ = box_line_segments(BOXES[:1], COLORS[:1])
    lengths = np.sort(np.linalg.norm(segments[:, 1] - segments[:, 0], axis=-1))
    np.testing.assert_allclose(lengths, np.sort(np.repeat(BOXES[0, 3:6], 4)), atol=1e-5)


def test_no_boxes_give_no_segments():
    segments, colors = ground_truth_segments(np.zeros((0, 7)), np.zeros(0, np.int64))
    assert segments.shape == (0, 2, 3) and colors.shape == (0, 2, 3)


def test_heading_segment_points_along_yaw_from_the_top_centre():
    segments, _ = box_heading_segments(BOXES, COLORS)
    start, end = segments[:, 0], segments[:, 1]
    top_centre = BOXES[:, :3] + np.outer(BOXES[:, 5] / 2, [0, 0, 1])
    np.testing.assert_allclose(start, top_centre, atol=1e-5)
    direction = end - start
    np.testing.assert_allclose(np.linalg.norm(direction, axis=-1), BOXES[:, 3] / 2, atol=1e-5)
    heading = np.stack([np.cos(BOXES[:, 6]), np.sin(BOXES[:, 6]), np.zeros(len(BOXES))], axis=-1)
    np.testing.assert_allclose(direction / np.linalg.norm(direction, axis=-1, keepdims=True), heading, atol=1e-5)


def test_ground_truth_boxes_are_coloured_by_class():
    classes = np.array([VEHICLE, HUMAN, VEHICLE])
    segments, colors = ground_truth_segments(BOXES, classes)
    assert len(segments) == 13 * len(BOXES)  # 12 edges and one heading line per box
    edge_colors = colors[: 12 * len(BOXES)].reshape(len(BOXES), 12 * 2, 3)
    for box_colors, cls in zip(edge_colors, classes):
        assert (box_colors == CLASS_COLORS[cls]).all()


def test_class_colors_tell_classes_apart_and_grey_unknown_ids():
    colors = class_colors(np.array([VEHICLE, HUMAN, 7, -1]))
    assert colors.dtype == np.uint8 and colors.shape == (4, 3)
    assert (colors[0] == CLASS_COLORS[VEHICLE]).all() and (colors[1] == CLASS_COLORS[HUMAN]).all()
    assert not (colors[0] == colors[1]).all()
    assert (colors[2:] == UNKNOWN_COLOR).all()


def test_ego_vehicle_stands_on_the_ground_at_the_origin():
    segments, _ = ego_segments()
    assert segments[..., 2].min() == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(segments[:12, :, :2].reshape(-1, 2).mean(axis=0), [0.0, 0.0], atol=1e-6)


@pytest.mark.parametrize("yaw, pitch", [(0.0, 0.0), (np.pi / 2, 0.1), (np.pi, 0.0), (-2.0, -0.2)])
def test_frustum_axes_are_the_camera_axes_in_the_ego_frame(yaw, pitch):
    camera = _camera(yaw, pitch)
    wxyz, position, _, _ = camera_frustum_pose(camera)
    R = rotation_from_wxyz(wxyz)
    # viser's frustum looks along its +z with +y down, as the OpenCV camera frame does.
    np.testing.assert_allclose(R @ [0, 0, 1], camera.T_ego_cam[:3, :3] @ [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(R @ [0, 1, 0], camera.T_ego_cam[:3, :3] @ [0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(position, camera.T_ego_cam[:3, 3])


def test_frustum_corners_project_onto_the_image_corners():
    camera = _camera(0.7, 0.05)
    wxyz, position, fov_y, aspect = camera_frustum_pose(camera)
    # viser draws the image plane corners at (+-tan(fov/2) * aspect, +-tan(fov/2), 1) in its frame.
    y = np.tan(fov_y / 2)
    corners_frustum = np.array([[-aspect * y, -y, 1.0], [aspect * y, y, 1.0]])  # top-left, bottom-right
    corners_ego = transform_points(make_transform(rotation_from_wxyz(wxyz), position), 5.0 * corners_frustum)
    uv, depth = project_ego_points(corners_ego, camera.K, camera.T_ego_cam)
    assert (depth > 0).all()
    # The image spans pixel edges -0.5 .. size - 0.5 (pixel centres at integers).
    np.testing.assert_allclose(uv, [[-0.5, -0.5], [camera.width - 0.5, camera.height - 0.5]], atol=1e-6)


def test_frustum_aspect_is_width_over_height_for_square_pixels():
    _, _, fov_y, aspect = camera_frustum_pose(_camera(0.0, 0.0, width=640, height=360))
    assert aspect == pytest.approx(640 / 360)
    assert np.tan(fov_y / 2) * aspect == pytest.approx(np.tan(np.deg2rad(35.0)))  # half of the 70 degree hfov


def test_lidar_colors_change_with_height_and_saturate_outside_the_range():
    points = np.array([[0, 0, -5.0, 1], [0, 0, -0.5, 1], [5, 0, 1.0, 1], [0, 0, 3.0, 1], [0, 0, 9.0, 1]], np.float32)
    colors = lidar_colors(points)
    assert colors.dtype == np.uint8 and colors.shape == (5, 3)
    assert (colors[0] == colors[1]).all() and (colors[3] == colors[4]).all()
    assert not (colors[1] == colors[2]).all() and not (colors[2] == colors[3]).all()
    np.testing.assert_array_equal(lidar_colors(points[:, :3]), colors)


def test_frustum_image_downscales_to_max_width_keeping_aspect():
    rgb = np.zeros((256, 448, 3), np.uint8)
    small = frustum_image(rgb, max_width=224)
    assert small.shape == (128, 224, 3) and small.dtype == np.uint8
    assert frustum_image(small, max_width=320) is small


def test_frame_summary_names_frame_time_and_objects_per_class():
    text = frame_summary(1, 2, 7, 0.5, np.array([VEHICLE, HUMAN, VEHICLE]))
    assert "Frame 1** / 2" in text and "index 7" in text and "t = 0.50 s" in text
    assert "vehicle: 2" in text and "human: 1" in text


def test_camera_views_lay_out_the_rig_and_mark_prior_boxes_in_class_colours():
    from inspector.camera_views import CameraLayers, draw_camera
    from inspector.scene import MOSAIC_ORDER, mosaic_order

    names = ("CAM_FRONT", "CAM_FRONT_LEFT", "CAM_FRONT_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")
    order = mosaic_order(names)
    assert [names[i] for i in order] == list(MOSAIC_ORDER)
    assert mosaic_order(("A", "B")) == [0, 1]
    empty = CameraLayers(np.zeros((0, 2, 2)), np.zeros((0, 3)), np.zeros((0, 2, 2)), np.zeros((0, 3)))
    marked = CameraLayers(np.zeros((0, 2, 2)), np.zeros((0, 3)), np.zeros((0, 2, 2)), np.zeros((0, 3)))
    marked.prior_boxes = np.array([[19.5, 39.5, 59.5, 79.5]])  # a human box over pixels 20..59 x 40..79
    marked.prior_colors = class_colors(np.array([1]))
    tiles = [draw_camera(np.zeros((100, 200, 3), np.uint8), "", marked if i == 0 else empty, 100) for i in range(5)]
    out = tile_grid(tiles, columns=3)
    assert out.shape == (100, 300, 3)  # two rows of three tiles of 100 x 50, the last one blank
    colour = class_colors(np.array([1]))[0]
    # At half scale the box covers tile pixels 10..29 x 20..39: its corners are marked there.
    assert (out[20, 10:14] == colour).all() and (out[39, 26:30] == colour).all()
    assert (out[20:24, 10] == colour).all() and (out[36:40, 29] == colour).all()
    assert (out[21:39, 11:29] == 0).all()
    assert (out[:, 200:][50:] == 0).all()


def test_cameras_of_other_sizes_share_the_mosaic_each_in_a_cell_of_the_largest():
    tiles = [
        np.full((240, 320, 3), 1, np.uint8),
        np.full((160, 320, 3), 2, np.uint8),
        np.full((100, 200, 3), 3, np.uint8),
    ]
    grid = tile_grid(tiles, columns=2)
    assert grid.shape == (480, 640, 3)
    assert (grid[:240, :320] == 1).all() and (grid[:160, 320:] == 2).all() and (grid[160:240, 320:] == 0).all()
    assert (grid[240:340, :200] == 3).all() and (grid[340:, :] == 0).all() and (grid[240:, 320:] == 0).all()
