"""The conventions of model/geometry.py: frames, projection, box corner order, yaw, quaternions."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry import (
    BOX_CORNER_SIGNS,
    BOX_EDGES,
    bev_polygons,
    box_corners,
    camera_rotation,
    intrinsics_from_fov,
    invert_transform,
    is_rotation,
    make_transform,
    pixel_rays,
    points_in_image,
    project,
    project_ego_points,
    quaternion_wxyz,
    quaternion_xyzw,
    rotation_from_wxyz,
    rotation_z,
    transform_boxes,
    transform_points,
    unproject,
    wrap_yaw,
    yaw_of_rotation,
    yaw_quaternions_xyzw,
)

#: (yaw, pitch, roll) radians and mount position (metres, ego frame) of a few test cameras.
CAMERAS = [
    ((0.0, 0.0, 0.0), (1.5, 0.0, 1.6)),
    ((np.pi / 2, 0.1, 0.0), (0.5, 0.9, 1.6)),
    ((np.pi, -0.05, 0.03), (-1.8, 0.0, 1.7)),
    ((-2.2, 0.3, -0.2), (-1.0, -0.9, 1.5)),
]
K_FOV = intrinsics_from_fov(np.radians(70.0), 448, 256)
K_ODD = np.array([[400.0, 0.5, 210.3], [0.0, 380.0, 130.7], [0.0, 0.0, 1.0]])  # fx != fy, skew


def mount(yaw_pitch_roll, position) -> np.ndarray:
    return make_transform(camera_rotation(*yaw_pitch_roll), np.asarray(position))


def random_rotations(rng, n: int) -> np.ndarray:
    """``[n, 3, 3]`` rotations from uniformly random unit quaternions."""
    return np.stack([rotation_from_wxyz(q) for q in rng.normal(size=(n, 4))])


def half_turns(rng) -> list[np.ndarray]:
    """180-degree rotations about the axes, diagonals and random axes (trace -1, w = 0)."""
    axes = [np.eye(3)[i] for i in range(3)] + [np.array([1.0, 1.0, 0.0]), np.array([1.0, -1.0, 1.0])]
    axes += list(rng.normal(size=(5, 3)))
    out = []
    for a in axes:
        a = a / np.linalg.norm(a)
        out.append(2.0 * np.outer(a, a) - np.eye(3))  # Rodrigues at angle pi
    return out


# --- projection ---------------------------------------------------------------------------------


@pytest.mark.parametrize("K", [K_FOV, K_ODD], ids=["fov", "skewed"])
@pytest.mark.parametrize(("ypr", "position"), CAMERAS)
def test_projected_point_unprojected_at_its_depth_comes_back(K, ypr, position):
    rng = np.random.default_rng(0)
    T_ego_cam = mount(ypr, position)
    points_cam = np.column_stack([rng.uniform(-30, 30, (500, 2)), rng.uniform(0.5, 80, 500)])
    points_ego = transform_points(T_ego_cam, points_cam)
    uv, depth = project_ego_points(points_ego, K, T_ego_cam)
    assert uv.shape == (500, 2) and depth.shape == (500,)
    np.testing.assert_allclose(depth, points_cam[:, 2], atol=1e-9)
    back = transform_points(T_ego_cam, unproject(uv, depth, K))
    np.testing.assert_allclose(back, points_ego, atol=1e-8)


def test_project_and_unproject_keep_leading_batch_dimensions():
    rng = np.random.default_rng(1)
    points = np.concatenate([rng.normal(size=(2, 3, 2)), rng.uniform(1, 5, (2, 3, 1))], axis=-1)
    uv, depth = project(points, K_ODD)
    assert uv.shape == (2, 3, 2) and depth.shape == (2, 3)
    np.testing.assert_allclose(unproject(uv, depth, K_ODD), points, atol=1e-10)


def test_principal_point_is_the_projection_of_the_optical_axis():
    uv, depth = project(np.array([0.0, 0.0, 7.0]), K_ODD)
    np.testing.assert_allclose(uv, [210.3, 130.7])
    assert depth == 7.0


@pytest.mark.parametrize(("ypr", "position"), CAMERAS)
def test_ray_through_a_projected_box_centre_passes_through_the_centre(ypr, position):
    rng = np.random.default_rng(2)
    T_ego_cam = mount(ypr, position)
    centres = transform_points(
        T_ego_cam, np.column_stack([rng.uniform(-20, 20, (200, 2)), rng.uniform(1.0, 60.0, 200)])
    )
    uv, depth = project_ego_points(centres, K_FOV, T_ego_cam)
    origin, directions = pixel_rays(uv, K_FOV, T_ego_cam)
    assert origin.shape == (3,) and directions.shape == (200, 3)
    np.testing.assert_allclose(origin, position)
    np.testing.assert_allclose(origin + depth[:, None] * directions, centres, atol=1e-8)
    # directions are scaled to unit camera z, so the camera-frame z of origin + d * direction is d
    z_axis = T_ego_cam[:3, 2]
    np.testing.assert_allclose(directions @ z_axis, 1.0, atol=1e-12)


def test_points_in_image_covers_pixel_edges_from_minus_half_to_size_minus_half():
    uv = np.array([[-0.5, -0.5], [447.49, 255.49], [447.5, 10.0], [10.0, 255.5], [-0.51, 10.0], [10.0, 10.0]])
    depth = np.array([1.0, 1.0, 1.0, 1.0, 1.0, -1.0])
    assert points_in_image(uv, depth, 448, 256).tolist() == [True, True, False, False, False, False]


# --- cameras ------------------------------------------------------------------------------------


def test_camera_rotation_zero_looks_along_ego_x_with_image_x_to_ego_minus_y_and_image_y_to_ego_minus_z():
    R = camera_rotation(0.0)
    np.testing.assert_allclose(R @ [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])  # optical axis: forward
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, -1.0, 0.0])  # image right: ego right
    np.testing.assert_allclose(R @ [0.0, 1.0, 0.0], [0.0, 0.0, -1.0])  # image down: ego down


def test_camera_yaw_turns_counter_clockwise_and_positive_pitch_looks_down():
    np.testing.assert_allclose(camera_rotation(np.pi / 2)[:, 2], [0.0, 1.0, 0.0], atol=1e-12)  # looks left
    axis = camera_rotation(0.0, pitch=0.2)[:, 2]
    np.testing.assert_allclose(axis, [np.cos(0.2), 0.0, -np.sin(0.2)], atol=1e-12)
    # roll turns the image about the optical axis and keeps the axis
    rolled = camera_rotation(0.4, 0.1, 0.3)
    np.testing.assert_allclose(rolled[:, 2], camera_rotation(0.4, 0.1)[:, 2], atol=1e-12)


@pytest.mark.parametrize(("ypr", "position"), CAMERAS)
def test_camera_rotation_is_a_rotation(ypr, position):
    assert is_rotation(camera_rotation(*ypr))


def test_ego_point_ahead_of_a_front_camera_projects_right_of_centre_when_it_is_to_the_right():
    K = intrinsics_from_fov(np.pi / 2, 64, 48)
    T = mount((0.0, 0.0, 0.0), (1.5, 0.0, 1.5))
    uv, depth = project_ego_points(np.array([[11.5, -1.0, 0.5]]), K, T)  # 10 m ahead, 1 m right, 1 m down
    assert depth[0] == pytest.approx(10.0)
    assert uv[0, 0] > K[0, 2] and uv[0, 1] > K[1, 2]


def test_intrinsics_from_fov_spans_the_image_edges_with_the_field_of_view():
    hfov, width, height = np.radians(80.0), 448, 256
    K = intrinsics_from_fov(hfov, width, height)
    assert K[0, 0] == K[1, 1] == pytest.approx(0.5 * width / np.tan(0.5 * hfov))
    assert (K[0, 2], K[1, 2]) == (223.5, 127.5)  # (size - 1) / 2: pixel centres at integers
    np.testing.assert_array_equal(K[2], [0.0, 0.0, 1.0])
    # rays at +-hfov/2 land on the outer edges of the outer pixels, u = -0.5 and u = width - 0.5
    edges = np.array([[np.tan(-0.5 * hfov), 0.0, 1.0], [np.tan(0.5 * hfov), 0.0, 1.0]])
    uv, _ = project(edges, K)
    np.testing.assert_allclose(uv[:, 0], [-0.5, width - 0.5])


# --- rigid transforms ---------------------------------------------------------------------------


def test_invert_transform_undoes_a_transform_and_matches_the_general_inverse():
    rng = np.random.default_rng(3)
    Rs = random_rotations(rng, 20)
    T = np.stack([make_transform(R, t) for R, t in zip(Rs, rng.normal(0, 50, (20, 3)), strict=True)])
    T_inv = invert_transform(T)  # batched [20, 4, 4]
    assert T_inv.shape == (20, 4, 4)
    np.testing.assert_allclose(T_inv @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-10)
    np.testing.assert_allclose(T_inv, np.linalg.inv(T), atol=1e-10)
    p = rng.normal(size=(7, 3))
    np.testing.assert_allclose(transform_points(T_inv[0], transform_points(T[0], p)), p, atol=1e-10)


def test_transform_convention_maps_points_of_b_into_a():
    T_a_b = make_transform(rotation_z(np.pi / 2), np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(transform_points(T_a_b, [1.0, 0.0, 0.0]), [1.0, 3.0, 3.0], atol=1e-12)


def test_is_rotation_refuses_scaled_mirrored_and_non_finite_matrices():
    R = camera_rotation(0.3, 0.2, 0.1)
    assert is_rotation(R)
    assert not is_rotation(1.01 * R)
    assert not is_rotation(R @ np.diag([1.0, 1.0, -1.0]))
    bad = R.copy()
    bad[0, 0] = np.nan
    assert not is_rotation(bad)
    assert not is_rotation(np.eye(4))


# --- yaw ----------------------------------------------------------------------------------------


def test_wrap_yaw_maps_to_minus_pi_inclusive_pi_exclusive():
    assert wrap_yaw(np.pi) == -np.pi
    assert wrap_yaw(-np.pi) == -np.pi
    assert wrap_yaw(3 * np.pi) == -np.pi
    assert wrap_yaw(0.0) == 0.0
    assert wrap_yaw(2 * np.pi + 0.25) == pytest.approx(0.25)
    edge = np.array([np.nextafter(-np.pi, -np.inf), np.nextafter(np.pi, 0.0), np.nextafter(np.pi, np.inf)])
    wrapped = wrap_yaw(edge)
    assert np.all((wrapped >= -np.pi) & (wrapped < np.pi))
    rng = np.random.default_rng(4)
    yaw = rng.uniform(-100, 100, 100_000)
    wrapped = wrap_yaw(yaw)
    assert np.all((wrapped >= -np.pi) & (wrapped < np.pi))
    np.testing.assert_allclose(np.cos(wrapped), np.cos(yaw), atol=1e-9)
    np.testing.assert_allclose(np.sin(wrapped), np.sin(yaw), atol=1e-9)


def test_yaw_of_rotation_z_is_the_wrapped_yaw():
    yaw = np.linspace(-7.0, 7.0, 57)
    np.testing.assert_allclose(yaw_of_rotation(rotation_z(yaw)), wrap_yaw(yaw), atol=1e-12)


# --- boxes --------------------------------------------------------------------------------------


def test_box_corners_start_front_left_bottom_and_follow_the_documented_order():
    box = np.array([1.0, 2.0, 3.0, 4.0, 2.0, 1.0, 0.0])  # x, y, z, l, w, h, yaw
    corners = box_corners(box)
    assert corners.shape == (8, 3)
    expected = [
        [3.0, 3.0, 2.5],  # front-left-bottom: +l/2 along the heading (+x), +w/2 to its left (+y)
        [3.0, 1.0, 2.5],  # front-right-bottom
        [-1.0, 1.0, 2.5],  # back-right-bottom
        [-1.0, 3.0, 2.5],  # back-left-bottom
        [3.0, 3.0, 3.5],  # then the top face in the same order
        [3.0, 1.0, 3.5],
        [-1.0, 1.0, 3.5],
        [-1.0, 3.0, 3.5],
    ]
    np.testing.assert_allclose(corners, expected)
    np.testing.assert_allclose(corners, box[:3] + 0.5 * box[3:6] * BOX_CORNER_SIGNS)


def test_box_with_yaw_half_pi_has_its_front_corners_at_plus_y():
    box = np.array([0.0, 0.0, 0.0, 4.0, 2.0, 1.0, np.pi / 2])
    corners = box_corners(box)
    front = corners[[0, 1, 4, 5]]
    np.testing.assert_allclose(front[:, 1], 2.0, atol=1e-12)  # front: +l/2 along the heading +y
    np.testing.assert_allclose(corners[[2, 3, 6, 7], 1], -2.0, atol=1e-12)
    # left of a heading +y is -x
    np.testing.assert_allclose(corners[[0, 3, 4, 7], 0], -1.0, atol=1e-12)


def test_box_edges_join_corners_that_differ_along_one_axis():
    diff = np.abs(BOX_CORNER_SIGNS[BOX_EDGES[:, 0]] - BOX_CORNER_SIGNS[BOX_EDGES[:, 1]])
    assert BOX_EDGES.shape == (12, 2)
    assert (np.count_nonzero(diff, axis=1) == 1).all()
    assert len({tuple(sorted(e)) for e in BOX_EDGES.tolist()}) == 12
    assert (diff[:8, 2] == 0).all() and (diff[8:, 2] == 2).all()  # rings, then pillars


def test_bev_polygons_are_counter_clockwise_from_the_front_left_corner():
    rng = np.random.default_rng(5)
    boxes = np.column_stack([rng.uniform(-50, 50, (300, 3)), rng.uniform(0.2, 12.0, (300, 3)), rng.uniform(-4, 4, 300)])
    polys = bev_polygons(boxes)
    assert polys.shape == (300, 4, 2)
    x, y = polys[..., 0], polys[..., 1]
    signed_area = 0.5 * np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1)
    np.testing.assert_allclose(signed_area, boxes[:, 3] * boxes[:, 4], rtol=1e-9)  # positive: CCW
    np.testing.assert_allclose(polys[:, 0], box_corners(boxes)[:, 0, :2])


def test_bev_polygons_keep_leading_batch_dimensions():
    boxes = np.zeros((2, 5, 7))
    boxes[..., 3:6] = 1.0
    assert bev_polygons(boxes).shape == (2, 5, 4, 2)
    assert box_corners(boxes).shape == (2, 5, 8, 3)


def test_transform_boxes_moves_corners_with_the_transform_and_wraps_yaw():
    rng = np.random.default_rng(6)
    boxes = np.column_stack([rng.uniform(-30, 30, (50, 3)), rng.uniform(0.5, 5, (50, 3)), rng.uniform(-3, 3, 50)])
    T = make_transform(rotation_z(2.5), np.array([100.0, -20.0, 0.3]))
    moved = transform_boxes(T, boxes)
    np.testing.assert_allclose(box_corners(moved), transform_points(T, box_corners(boxes)), atol=1e-9)
    assert np.all((moved[:, 6] >= -np.pi) & (moved[:, 6] < np.pi))
    np.testing.assert_array_equal(moved[:, 3:6], boxes[:, 3:6])


# --- quaternions --------------------------------------------------------------------------------


def test_quaternions_round_trip_random_rotations_and_half_turns():
    rng = np.random.default_rng(7)
    rotations = list(random_rotations(rng, 200)) + half_turns(rng) + [np.eye(3), rotation_z(np.pi)]
    for R in rotations:
        wxyz = quaternion_wxyz(R)
        xyzw = quaternion_xyzw(R)
        assert np.linalg.norm(wxyz) == pytest.approx(1.0)
        assert wxyz[0] >= 0.0
        np.testing.assert_array_equal(xyzw, [wxyz[1], wxyz[2], wxyz[3], wxyz[0]])  # same quaternion, reordered
        np.testing.assert_allclose(rotation_from_wxyz(wxyz), R, atol=1e-9)


def test_quaternion_of_a_rotation_from_a_quaternion_is_that_quaternion_up_to_sign():
    rng = np.random.default_rng(8)
    for q in rng.normal(size=(100, 4)):
        q = q / np.linalg.norm(q)
        back = quaternion_wxyz(rotation_from_wxyz(q))
        np.testing.assert_allclose(back, q if q[0] >= 0 else -q, atol=1e-9)


def test_quaternion_of_a_quarter_turn_about_z():
    s = np.sqrt(0.5)
    np.testing.assert_allclose(quaternion_wxyz(rotation_z(np.pi / 2)), [s, 0.0, 0.0, s], atol=1e-12)
    np.testing.assert_allclose(quaternion_xyzw(rotation_z(np.pi / 2)), [0.0, 0.0, s, s], atol=1e-12)
    # a half turn about z is (0, 0, 0, 1) in wxyz, up to sign
    np.testing.assert_allclose(np.abs(quaternion_wxyz(rotation_z(np.pi))), [0.0, 0.0, 0.0, 1.0], atol=1e-12)


def test_yaw_quaternions_match_the_quaternion_of_each_rotation_about_z():
    yaws = np.concatenate([np.random.default_rng(0).uniform(-3 * np.pi, 3 * np.pi, 200), [0.0, np.pi, -np.pi]])
    many = yaw_quaternions_xyzw(yaws)
    one_by_one = np.array([quaternion_xyzw(rotation_z(y)) for y in yaws])
    assert many.shape == (len(yaws), 4) and (many[:, 3] >= 0).all()
    # Equal, or (at a half turn, where w is 0) the same rotation with the opposite sign.
    same = np.isclose(many, one_by_one, atol=1e-9).all(axis=1) | np.isclose(many, -one_by_one, atol=1e-9).all(axis=1)
    assert same.all()
