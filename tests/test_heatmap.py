"""CenterNet-style 2D targets and their decoder (model.priors.heatmap)."""

from __future__ import annotations

import math

import numpy as np
import torch

from model.classes import HUMAN, VEHICLE
from model.priors.heatmap import decode_detections, draw_gaussian, encode_targets, gaussian_radius, neighbourhood_max

H, W, S = 96, 160, 4


def random_boxes(rng, n: int):
    """Up to ``n`` boxes inside the image (-0.5 .. W - 0.5), sizes 2..60 px, at least S px apart so
    no two share a peak cell; plus boxes with centres on a cell border and at the image corner."""
    boxes = [[10.0, 20.0, 21.0, 31.0], [-0.5, -0.5, 5.5, 7.5]]  # centre u = 15.5: c = 3.5, offset -0.5
    while len(boxes) < n:
        w, h = rng.uniform(2, 60, 2)
        x0, y0 = rng.uniform(-0.5, W - 0.5 - w), rng.uniform(-0.5, H - 0.5 - h)
        b = np.array([x0, y0, x0 + w, y0 + h])
        grown = np.array(boxes) + [-S / 2, -S / 2, S / 2, S / 2]
        apart = (b[2] + S / 2 <= grown[:, 0]) | (b[0] - S / 2 >= grown[:, 2])
        apart |= (b[3] + S / 2 <= grown[:, 1]) | (b[1] - S / 2 >= grown[:, 3])
        if apart.all():
            boxes.append(b.tolist())
    boxes = np.array(boxes)
    return boxes, rng.integers(0, 2, len(boxes))


def logits_of(targets) -> torch.Tensor:
    """Heat-map logits [1, C, h, w] whose sigmoid is the target heat map (clamped off 0 and 1)."""
    return torch.logit(targets["heatmap"].clamp(1e-6, 1 - 1e-6))[None]


def test_decoder_recovers_boxes_drawn_from_known_targets_exactly():
    rng = np.random.default_rng(0)
    for _ in range(5):
        boxes, classes = random_boxes(rng, 12)
        t = encode_targets(boxes, classes, (H, W), stride=S)
        heads = (logits_of(t), t["size"][None], t["offset"][None])
        (det,) = decode_detections(*heads, stride=S, threshold=0.5, image_size=(H, W))
        assert len(det) == len(boxes)
        # Pair each ground-truth box with its nearest decoded box.
        nearest = torch.cdist(torch.as_tensor(boxes, dtype=torch.float32), det.boxes).argmin(1)
        assert sorted(nearest.tolist()) == list(range(len(boxes)))
        torch.testing.assert_close(det.boxes[nearest], torch.as_tensor(boxes, dtype=torch.float32), atol=1e-4, rtol=0)
        assert det.classes[nearest].tolist() == classes.tolist()
        torch.testing.assert_close(det.scores, torch.ones(len(boxes)), atol=1e-4, rtol=0)


def test_targets_peak_at_the_cell_containing_the_box_centre():
    # Centre u = 15.5 lies on the border of cells 3 (pixels 12..15) and 4 (16..19): cell 4, offset -0.5.
    # Centre v = 9.0 lies in cell 2 (pixels 8..11, centre 9.5): offset -0.125.
    t = encode_targets(np.array([[10.0, 4.0, 21.0, 14.0]]), np.array([HUMAN]), (H, W), stride=S)
    assert t["heatmap"][HUMAN, 2, 4] == 1.0 and t["heatmap"][VEHICLE].max() == 0.0
    assert t["mask"].sum() == 1.0 and t["mask"][2, 4] == 1.0
    assert t["size"][:, 2, 4].tolist() == [11.0, 10.0]
    assert t["offset"][:, 2, 4].tolist() == [-0.5, -0.125]


def test_gaussian_radius_follows_centernet():
    # A 10 x 10 cell box at overlap 0.7: r1 = 19.07, r2 = 36.73, r3 = (-28 + sqrt(28^2 + 4 * 2.8 * 30)) / 2.
    assert math.isclose(gaussian_radius(10, 10), (-28 + math.sqrt(1120)) / 2)
    np.testing.assert_allclose(gaussian_radius(np.array([10.0, 1.0]), np.array([10.0, 1.0]))[0], 2.7332, atol=1e-4)


def test_draw_gaussian_max_combines_and_is_cut_at_the_border():
    heat = draw_gaussian(np.zeros((8, 8), np.float32), (0, 0), 3)
    assert heat[0, 0] == 1.0 and heat[0, 1] < 1.0 and heat[7, 7] == 0.0
    before = heat.copy()
    draw_gaussian(heat, (2, 1), 1)
    assert heat[1, 2] == 1.0 and (heat >= before).all()


def test_peaks_of_nearby_boxes_of_different_classes_both_survive():
    boxes = np.array([[20.5, 20.5, 40.5, 40.5], [24.5, 20.5, 40.5, 40.5]])  # peaks in adjacent cells
    t = encode_targets(boxes, np.array([VEHICLE, HUMAN]), (H, W), stride=S)
    (det,) = decode_detections(logits_of(t), t["size"][None], t["offset"][None], stride=S, threshold=0.5)
    assert sorted(det.classes.tolist()) == [VEHICLE, HUMAN]
    torch.testing.assert_close(det.boxes[det.classes.argsort()], torch.as_tensor(boxes, dtype=torch.float32))


def test_k_limits_the_count_and_threshold_filters_by_score():
    logits = torch.full((2, 2, 24, 40), -20.0)
    logits[0, 1, 4, 4 + 6 * torch.arange(5)] = torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0])  # five isolated human peaks
    size, offset = torch.full((2, 2, 24, 40), 8.0), torch.zeros(2, 2, 24, 40)
    best_three = torch.sigmoid(torch.tensor([5.0, 4.0, 3.0]))
    first, _ = decode_detections(logits, size, offset, k=3, stride=S)
    torch.testing.assert_close(first.scores, best_three)
    assert first.classes.tolist() == [HUMAN] * 3
    first, second = decode_detections(
        logits, size, offset, k=100, stride=S, threshold=float(torch.sigmoid(torch.tensor(2.5)))
    )
    torch.testing.assert_close(first.scores, best_three)
    assert len(second) == 0


def test_decoded_boxes_are_clipped_to_the_image():
    logits = torch.full((1, 2, 24, 40), -20.0)
    logits[0, 0, 0, 0] = 5.0
    size, offset = torch.full((1, 2, 24, 40), 20.0), torch.zeros(1, 2, 24, 40)
    (det,) = decode_detections(logits, size, offset, stride=S, threshold=0.5, image_size=(H, W))
    assert det.boxes.tolist() == [[-0.5, -0.5, 11.5, 11.5]]


def test_the_neighbourhood_maximum_is_max_pooling_exactly_with_ties_edges_and_infinities():
    torch.manual_seed(0)
    maps = torch.rand(3, 2, 9, 13)
    maps[0, 0, 4, 4:7] = 0.99  # a plateau: every cell of it is a peak of its neighbours
    maps[1, 1, 0, 0] = float("inf")  # at a corner
    maps[2, 0] = 0.0  # a flat map
    maps[2, 1, :, 5] = -float("inf")
    expected = torch.nn.functional.max_pool2d(maps, 3, stride=1, padding=1)
    assert torch.equal(neighbourhood_max(maps), expected)
    assert torch.equal(neighbourhood_max(maps[0, 0]), expected[0, 0])  # any leading dimensions
    one = torch.tensor([[[[0.5]]]])
    assert torch.equal(neighbourhood_max(one), one)
