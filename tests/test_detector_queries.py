"""Feature sampling, ray reference points and query-prior pooling of the decoder."""

from __future__ import annotations

import numpy as np
import torch

from model.detector.queries import query_prior_inputs, ray_reference_points
from model.detector.sampling import normalise_pixels, project_points, visible, weighted_samples
from model.detector.trace import FROM_RAY
from model.geometry import camera_rotation, intrinsics_from_fov, make_transform
from model.priors.interface import Detections2D


def _rig(n: int = 2, width: int = 64, height: int = 32):
    K, T = [], []
    for c in range(n):
        K.append(intrinsics_from_fov(np.deg2rad(70 + 10 * c), width, height))
        T.append(make_transform(camera_rotation(np.pi * c, 0.05, 0.02 * c), np.array([1.0 - 2 * c, 0.3, 1.5])))
    K = torch.tensor(np.stack(K), dtype=torch.float32)
    T = torch.tensor(np.stack(T), dtype=torch.float32)
    return K, T, torch.linalg.inv(T), (height, width)


def _bilinear(feat: np.ndarray, x: float, y: float) -> np.ndarray:
    """Brute-force bilinear sample of ``feat`` [C, h, w] at cell coordinates (x, y), zero outside."""
    c, h, w = feat.shape
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    out = np.zeros(c)
    for dx in (0, 1):
        for dy in (0, 1):
            xi, yi = x0 + dx, y0 + dy
            weight = (1 - abs(x - xi)) * (1 - abs(y - yi))
            if 0 <= xi < w and 0 <= yi < h:
                out += weight * feat[:, yi, xi]
    return out


def test_weighted_feature_sampling_agrees_with_a_brute_force_loop():
    torch.manual_seed(0)
    K, T_ego_cam, T_cam_ego, size = _rig()
    features = [torch.randn(2, 5, size[0] // s, size[1] // s) for s in (8, 16)]
    points = torch.randn(40, 3) * torch.tensor([8.0, 8.0, 1.0]) + torch.tensor([0.0, 0.0, 1.0])
    uv, depth = project_points(points, K, T_cam_ego)
    mask = visible(uv, depth, size)
    weights = torch.rand(40, 2, 2) * mask.T[..., None]  # (q, n, l), zero where not visible
    out = weighted_samples([f[None] for f in features], uv[None], weights[None], size)[0]  # (q, c)
    assert mask.any() and (~mask).any() and out.shape == (40, 5)
    for q in range(len(points)):
        expected = np.zeros(5)
        for n in range(2):
            for level, (feat, s) in enumerate(zip(features, (8, 16))):
                u, v = uv[n, q].tolist()
                # Pixel u lies at cell coordinate (u - (s - 1) / 2) / s: cell j is centred at s*j + (s-1)/2.
                sample = _bilinear(feat[n].numpy(), (u - (s - 1) / 2) / s, (v - (s - 1) / 2) / s)
                expected += float(weights[q, n, level]) * sample
        assert np.allclose(out[q].numpy(), expected, atol=1e-5)


def _dense_weighted_samples(features, uv, weights, image_size):
    """Every camera sampled for every query, weighted and summed over the cameras level by level."""
    import torch.nn.functional as F

    b, n, q = uv.shape[:3]
    grid = normalise_pixels(uv, image_size).reshape(b * n, q, 1, 2)
    total = None
    for level, feat in enumerate(features):
        s = F.grid_sample(feat.reshape(b * n, *feat.shape[-3:]), grid, align_corners=False)
        s = s.reshape(b, n, feat.shape[-3], q)
        part = (s * weights[..., level].transpose(1, 2)[:, :, None, :]).sum(1)
        total = part if total is None else total + part
    return total.transpose(1, 2)


def test_sampling_only_the_weighted_projections_is_the_dense_sum_bit_for_bit_and_its_gradients_within_rounding():
    torch.manual_seed(1)
    K, _, T_cam_ego, size = _rig(3)  # the third camera looks the first's way: points seen twice
    b, q = 3, 60
    features = [torch.randn(b, 3, 7, size[0] // s, size[1] // s, requires_grad=True) for s in (8, 16, 32)]
    points = torch.randn(b, q, 3) * torch.tensor([8.0, 8.0, 1.0]) + torch.tensor([0.0, 0.0, 1.0])
    points.requires_grad_()  # learned reference points: the gradient reaches them through the pixels
    uv, depth = project_points(points, K.expand(b, -1, -1, -1), T_cam_ego.expand(b, -1, -1, -1))
    mask = visible(uv.detach(), depth.detach(), size)  # (b, n, q)
    mask[1] = False  # a frame that sees none of its points
    logits = torch.randn(b, q, 3, 3, requires_grad=True)
    weights = torch.sigmoid(logits) * mask.transpose(1, 2)[..., None]
    seen = mask.sum(1)
    assert (seen[0] == 0).any() and (seen[0] == 1).any() and (seen[0] == 2).any()

    sparse = weighted_samples(features, uv, weights, size)
    dense = _dense_weighted_samples(features, uv, weights, size)
    assert sparse.shape == (b, q, 7) and torch.equal(sparse, dense)
    assert torch.equal(sparse[1], torch.zeros(q, 7))
    upstream = torch.randn(b, q, 7)
    grads = [
        torch.autograd.grad((out * upstream).sum(), [logits, points, *features], retain_graph=True)
        for out in (sparse, dense)
    ]
    for g_sparse, g_dense in zip(*grads):
        assert torch.allclose(g_sparse, g_dense, rtol=0, atol=1e-6)
    none = weighted_samples(features, uv, torch.zeros_like(weights), size)
    assert torch.equal(none, torch.zeros(b, q, 7))


def test_projection_agrees_with_model_geometry():
    from model.geometry import project_ego_points

    K, T_ego_cam, T_cam_ego, _ = _rig()
    points = torch.tensor([[10.0, 2.0, 1.0], [-7.0, -1.0, 0.5]])
    uv, depth = project_points(points, K, T_cam_ego)
    for n in range(2):
        ref_uv, ref_depth = project_ego_points(
            points.double().numpy(), K[n].double().numpy(), T_ego_cam[n].double().numpy()
        )
        assert np.allclose(uv[n].numpy()[ref_depth > 0], ref_uv[ref_depth > 0], atol=1e-3)
        assert np.allclose(depth[n].numpy(), ref_depth, atol=1e-4)
    assert np.allclose(
        normalise_pixels(torch.tensor([[-0.5, -0.5], [63.5, 31.5]]), (32, 64)).numpy(), [[-1, -1], [1, 1]]
    )


def test_ray_reference_points_project_onto_their_box_centroid_5_m_apart():
    K, T_ego_cam, T_cam_ego, _ = _rig()
    dets = [
        Detections2D(
            torch.tensor([[10.0, 8.0, 20.0, 20.0], [40.0, 2.0, 44.0, 12.0]]),
            torch.tensor([0, 1]),
            torch.tensor([0.9, 0.5]),
        ),
        Detections2D(torch.tensor([[30.0, 10.0, 34.0, 30.0]]), torch.tensor([1]), torch.tensor([0.7])),
    ]
    points, origins = ray_reference_points(dets, K, T_ego_cam, step=5.0, max_depth=60.0, max_rays=10)
    assert len(points) == 3 * 12 and (origins.kind == FROM_RAY).all()
    uv, depth = project_points(points, K, T_cam_ego)
    for q in range(len(points)):
        cam, det, step = int(origins.camera[q]), int(origins.detection[q]), int(origins.step[q])
        box = dets[cam].boxes[det]
        centre = 0.5 * (box[:2] + box[2:])
        assert torch.allclose(uv[cam, q], centre, atol=1e-3)
        assert abs(float(depth[cam, q]) - 5.0 * (step + 1)) < 1e-4
    # max_rays keeps the best-scoring detections.
    points, origins = ray_reference_points(dets, K, T_ego_cam, max_rays=2)
    assert set(zip(origins.camera.tolist(), origins.detection.tolist())) == {(0, 0), (1, 0)}


def test_query_prior_pooling_equals_a_hand_computed_weighted_mean():
    torch.manual_seed(1)
    h, w = 4, 6  # feature grid at stride 8 of a 32 x 48 image
    features = torch.randn(1, 2, h, w)
    semantic = torch.softmax(torch.randn(1, 3, 2 * h, 2 * w), dim=1)  # stride 4
    depth = torch.rand(1, 1, 2 * h, 2 * w)
    box = torch.tensor([[8.0, 4.0, 30.0, 20.0]])  # covers cell centres x in {11.5, 19.5, 27.5}, y in {11.5, 19.5}
    det = Detections2D(box, torch.tensor([1]), torch.tensor([0.8]))
    row = query_prior_inputs([det], semantic, depth, features, (32, 48))[0]
    sem8 = torch.nn.functional.avg_pool2d(semantic, 2)[0]
    dep8 = torch.nn.functional.avg_pool2d(depth, 2)[0]
    cells = [(i, j) for i in (1, 2) for j in (1, 2, 3)]
    weights = torch.tensor([sem8[2, i, j] for i, j in cells])  # human channel = 1 + class 1
    maps = torch.cat([features[0], sem8, dep8])
    expected = sum(wt * maps[:, i, j] for wt, (i, j) in zip(weights, cells)) / weights.sum()
    assert torch.allclose(row[:6], expected, atol=1e-4)
    assert torch.equal(row[6:8], torch.tensor([0.0, 1.0]))  # class one-hot
    assert torch.isclose(row[8], torch.tensor(0.8))  # objectness
    assert torch.allclose(row[9:], torch.tensor([19.0 / 48, 12.0 / 32, 22.0 / 48, 16.0 / 32]))


def test_lidar_reference_points_spread_over_the_ground_plane_not_the_densest_returns():
    from model.detector.queries import lidar_reference_points
    from model.detector.trace import FROM_LIDAR

    g = torch.Generator().manual_seed(1)
    dense = torch.rand(5000, 3, generator=g) * torch.tensor([4.0, 4.0, 0.2])  # the road next to the car
    far = torch.tensor([[30.0 + 2.5 * k, 10.0, 1.0] for k in range(8)])  # one return each on 8 distant objects
    points = torch.cat([dense, far])
    ref, origins = lidar_reference_points(points, 12)
    assert len(ref) == 12 and (origins.kind == FROM_LIDAR).all()
    assert torch.equal(ref, points[origins.lidar_index])
    assert (ref[:, 0] >= 30).sum() == 8  # every distant return's cell is kept; the dense patch has 4 cells
    again, _ = lidar_reference_points(points, 12)
    assert torch.equal(ref, again)
    assert len(lidar_reference_points(points[:0], 12)[0]) == 0


def test_rays_among_equal_scores_go_to_the_larger_boxes_of_every_camera():
    from model.detector.queries import ray_reference_points
    from model.priors.interface import Detections2D

    def dets(sizes):
        boxes = torch.tensor([[10.0, 10.0, 10.0 + s, 10.0 + s] for s in sizes])
        return Detections2D(boxes, torch.zeros(len(sizes), dtype=torch.long), torch.ones(len(sizes)))

    K = torch.tensor([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]]).repeat(2, 1, 1)
    T = torch.eye(4).repeat(2, 1, 1)
    _, origins = ray_reference_points([dets([4.0, 5.0, 6.0]), dets([30.0, 40.0])], K, T, 5.0, 10.0, max_rays=3)
    kept = sorted(set(zip(origins.camera.tolist(), origins.detection.tolist())))
    assert kept == [(0, 2), (1, 0), (1, 1)]  # not the first three boxes of camera 0


def test_depth_guided_points_sit_on_the_same_rays_at_the_depth_priors_depth():
    from model.detector.queries import MIN_SPREAD, depth_offsets, depth_reference_points
    from model.priors.interface import MAX_DEPTH

    K, T_ego_cam, T_cam_ego, size = _rig()
    boxes = [torch.tensor([[10.0, 4.0, 30.0, 20.0], [40.0, 10.0, 50.0, 30.0]]), torch.tensor([[5.0, 5.0, 15.0, 25.0]])]
    dets = [Detections2D(b, torch.zeros(len(b), dtype=torch.long), torch.tensor([0.9, 0.5][: len(b)])) for b in boxes]
    # A depth map (stride 4) at 12 m under camera 0's first box, 30 m elsewhere, with a border of
    # background (the box's outer quarter) that the central half must not see.
    depth = torch.full((2, 1, size[0] // 4, size[1] // 4), 30.0 / MAX_DEPTH)
    depth[0, 0, 1:6, 2:8] = 50.0 / MAX_DEPTH  # the cells of box [10, 4, 30, 20] (centres 10 to 30 px, 6 to 18 px)
    depth[0, 0, 2:5, 3:7] = 12.0 / MAX_DEPTH  # those of its central half (15 to 25 px, 8 to 16 px)
    points, origins = depth_reference_points(dets, depth, size, K, T_ego_cam, points=4)
    rays, ray_origins = ray_reference_points(dets, K, T_ego_cam)
    assert len(points) == 3 * 4 and (origins.kind == FROM_RAY).all()
    # The same rays in the same order: each depth-guided point projects onto its box centroid.
    steps = len(rays) // 3
    assert torch.equal(origins.camera[::4], ray_origins.camera[::steps])
    assert torch.equal(origins.detection[::4], ray_origins.detection[::steps])
    uv, z = project_points(points, K, T_cam_ego)
    for q in range(len(points)):
        c, k = int(origins.camera[q]), int(origins.detection[q])
        centre = (boxes[c][k, :2] + boxes[c][k, 2:]) / 2
        assert torch.allclose(uv[c, q], centre, atol=1e-3)
    first = z[0, :4]  # camera 0's first box: 12 m, the least spread (0.08 * 12 m ~ 0.96 m)
    spread = max(MIN_SPREAD * 12.0, 0.5)
    assert torch.allclose(first, 12.0 + spread * depth_offsets(4), atol=1e-3)


def test_the_decoder_with_depth_guided_rays_makes_depth_points_queries_a_ray():
    from model.detector.decoder import PriorDETR3D
    from tests.conftest import small_config

    config = small_config("feat,loc,depth,query")
    model = PriorDETR3D(config).eval()
    assert config.priors.name == "feat,loc,depth,query" and config.depth_points == 4
    K, T_ego_cam, _, size = _rig()
    boxes = torch.tensor([[10.0, 4.0, 30.0, 20.0]])
    dets = [Detections2D(boxes, torch.zeros(1, dtype=torch.long), torch.ones(1)), Detections2D.empty()]
    from model.priors.interface import PriorOutputs

    h, w = size
    priors = PriorOutputs(
        features=[torch.randn(2, 16, h // s, w // s) for s in (8, 16, 32)], detections=dets,
        semantic=torch.rand(2, 3, h // 4, w // 4), depth=torch.full((2, 1, h // 4, w // 4), 0.3), image_size=size,
    )  # fmt: skip
    cameras = {"K": K, "T_ego_cam": T_ego_cam, "T_cam_ego": torch.linalg.inv(T_ego_cam)}
    with torch.no_grad():
        outputs, trace = model.forward_frame(priors, cameras, trace=True)
    assert len(trace.origins) == 4 and outputs[-1]["boxes"].shape == (4, 7)


def test_train_depth_points_flag_is_checked_in_one_line(capsys):
    from inspector.cli import main

    for priors, points, expected in (
        ("feat,loc", "6", "--depth-points: only for --priors with depth"),
        ("feat,loc,depth,query", "20", "depth_points: expected whole numbers from 1 to 12, got 20"),
    ):
        assert main(["train", "--priors", priors, "--depth-points", points, "--logs", "x", "--out", "y"]) == 2
        err = capsys.readouterr().err.strip()
        assert expected in err and len(err.splitlines()) == 1
