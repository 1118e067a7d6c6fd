"""2D detection AP, semantic mIoU and depth error (model.priors.metrics2d)."""

from __future__ import annotations

import math

import numpy as np
import torch

from model.classes import HUMAN, VEHICLE
from model.data.log import Boxes2D
from model.priors.metrics2d import DepthError, SemanticConfusion, ap_2d, box_iou, ignore_mask

SQUARE = [0.0, 0.0, 10.0, 10.0]


def gt(boxes, classes, ignore=None):
    return np.array(boxes, float), np.array(classes), np.zeros(len(boxes), bool) if ignore is None else np.array(ignore)


def pred(boxes, scores, classes):
    return np.array(boxes, float).reshape(-1, 4), np.array(scores, float), np.array(classes)


def test_ap_on_a_hand_worked_example():
    # Image 0 has vehicles A and B, image 1 has vehicle C (all 10 x 10 px squares).
    a, b, c = SQUARE, [100.0, 0.0, 110.0, 10.0], SQUARE
    ground_truth = [gt([a, b], [VEHICLE, VEHICLE]), gt([c], [VEHICLE])]
    predictions = [
        # 0.9 on A (IoU 1): TP; 0.8 on B with IoU 0.4: FP; 0.6 on A again, already matched: FP.
        pred([a, [100.0, 0.0, 110.0, 4.0], [0.0, 0.0, 10.0, 9.0]], [0.9, 0.8, 0.6], [VEHICLE] * 3),
        pred([[0.0, 0.0, 10.0, 6.0]], [0.7], [VEHICLE]),  # 0.7 on C with IoU 0.6: TP
    ]
    assert math.isclose(box_iou(np.array([[100.0, 0.0, 110.0, 4.0]]), np.array([b]))[0, 0], 0.4)
    r = ap_2d(predictions, ground_truth)
    # By score: TP FP TP FP -> recall 1/3 1/3 2/3 2/3, precision 1 1/2 2/3 1/2; the envelope is 1 up to
    # recall 1/3 and 2/3 up to 2/3: AP = 1/3 * 1 + 1/3 * 2/3 = 5/9.
    assert math.isclose(r["ap"][VEHICLE], 5 / 9)
    np.testing.assert_allclose(r["recall"][VEHICLE], [1 / 3, 1 / 3, 2 / 3, 2 / 3])
    np.testing.assert_allclose(r["precision"][VEHICLE], [1, 1 / 2, 2 / 3, 1 / 2])
    np.testing.assert_allclose(r["scores"][VEHICLE], [0.9, 0.8, 0.7, 0.6])
    assert r["num_gt"].tolist() == [3, 0] and r["num_tp"].tolist() == [2, 0]
    assert math.isnan(r["ap"][HUMAN]) and math.isclose(r["mean_ap"], 5 / 9)


def test_perfect_predictions_give_ap_one():
    rng = np.random.default_rng(0)
    ground_truth, predictions = [], []
    for _ in range(4):
        xy = rng.uniform(0, 500, (6, 2))
        boxes = np.concatenate([xy, xy + rng.uniform(5, 50, (6, 2))], 1)
        classes = rng.integers(0, 2, 6)
        ground_truth.append(gt(boxes, classes))
        predictions.append(pred(boxes, rng.random(6), classes))
    r = ap_2d(predictions, ground_truth)
    assert r["ap"].tolist() == [1.0, 1.0] and r["num_tp"].sum() == 24


def test_a_prediction_of_the_wrong_class_is_a_false_positive():
    r = ap_2d([pred([SQUARE], [0.9], [HUMAN])], [gt([SQUARE], [VEHICLE])])
    assert r["ap"][VEHICLE] == 0.0 and r["num_tp"].tolist() == [0, 0]
    assert r["precision"][HUMAN].tolist() == [0.0] and math.isnan(r["ap"][HUMAN])


def test_ignored_ground_truth_is_neither_a_miss_nor_a_false_positive():
    far = [50.0, 50.0, 60.0, 60.0]
    ground_truth = [gt([SQUARE, far], [VEHICLE, VEHICLE], ignore=[False, True])]
    # Missing the ignored box costs nothing.
    r = ap_2d([pred([SQUARE], [0.5], [VEHICLE])], ground_truth)
    assert r["ap"][VEHICLE] == 1.0 and r["num_gt"][VEHICLE] == 1
    # Predictions on the ignored box, even two of them and above the real one, are dropped.
    r = ap_2d([pred([far, far, SQUARE], [0.9, 0.8, 0.5], [VEHICLE] * 3)], ground_truth)
    assert r["ap"][VEHICLE] == 1.0 and r["scores"][VEHICLE].tolist() == [0.5]
    # Counted as real, the same boxes give AP 1/2 and then 1.
    assert ap_2d([pred([SQUARE], [0.5], [VEHICLE])], [gt([SQUARE, far], [VEHICLE] * 2)])["ap"][VEHICLE] == 0.5
    # A prediction overlapping both a real and an ignored box matches the real one.
    r = ap_2d([pred([SQUARE], [0.9], [VEHICLE])], [gt([SQUARE, SQUARE], [VEHICLE] * 2, ignore=[True, False])])
    assert r["num_tp"][VEHICLE] == 1 and r["ap"][VEHICLE] == 1.0


def test_ignore_mask_drops_short_and_mostly_hidden_boxes():
    xyxy = np.array([[0.0, 0.0, 20.0, 7.5], [0.0, 0.0, 20.0, 8.0], [0.0, 0.0, 20.0, 40.0], [0.0, 0.0, 20.0, 40.0]])
    boxes = Boxes2D(np.arange(4), np.zeros(4, np.int64), xyxy, np.array([1.0, 0.2, 0.19, np.nan]), np.full(4, 100))
    assert ignore_mask(boxes).tolist() == [True, False, True, False]


def test_semantic_miou_on_a_tiny_map():
    target = torch.tensor([[[0, 1], [1, 2]]])  # (1, 2, 2) labels
    labels = torch.tensor([[[0, 1], [2, 2]]])
    # Background 1/1, vehicle 1 / (1 + 1 missed), human 1 / (1 + 1 false): mIoU = (1 + 1/2 + 1/2) / 3.
    for p, t in ((labels, target), (torch.nn.functional.one_hot(labels, 3).permute(0, 3, 1, 2) * 0.6, target)):
        m = SemanticConfusion()
        m.update(p, torch.nn.functional.one_hot(t, 3).permute(0, 3, 1, 2).float() * 0.7 + 0.1)
        np.testing.assert_allclose(m.per_class_iou(), [1.0, 0.5, 0.5])
        assert math.isclose(m.miou(), 2 / 3)
    assert m.matrix.tolist() == [[1, 0, 0], [0, 1, 1], [0, 0, 1]]


def test_depth_abs_rel_and_rmse_on_valid_cells():
    target = torch.tensor([0.5, 0.25, 1.0, 0.0, 0.005], dtype=torch.float64).reshape(
        1, 1, 1, 5
    )  # 30 m, 15 m; sky, 0 m, 0.3 m left out
    pred = torch.tensor([0.55, 0.2, 0.3, 0.7, 0.9], dtype=torch.float64).reshape(1, 1, 1, 5)  # 33 m, 12 m
    m = DepthError(max_depth=60.0)
    m.update(pred, target)
    assert m.count == 2
    assert math.isclose(m.abs_rel(), (3 / 30 + 3 / 15) / 2)
    assert math.isclose(m.rmse(), 3.0)
