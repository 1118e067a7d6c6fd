"""Rotated BEV IoU, centre distance and 3D detection AP (model.detector.metrics3d)."""

from __future__ import annotations

import math

import numpy as np
from shapely.geometry import Polygon

from model.classes import HUMAN, VEHICLE
from model.detector.metrics3d import (
    ap_3d,
    ap_bev_iou,
    ap_centre_distance,
    bev_iou,
    centre_distance,
)
from model.geometry import bev_polygons


def box(x, y, l=4.0, w=2.0, yaw=0.0, z=0.8, h=1.6):
    return [x, y, z, l, w, h, yaw]


def gt(boxes, classes, ignore=None):
    boxes = np.array(boxes, float).reshape(-1, 7)
    return (boxes, np.array(classes)) if ignore is None else (boxes, np.array(classes), np.array(ignore))


def pred(boxes, scores, classes):
    return np.array(boxes, float).reshape(-1, 7), np.array(scores, float), np.array(classes)


def random_boxes(rng, n, spread=3.0, yaw=None):
    xy = rng.uniform(-spread, spread, (n, 2))
    lw = rng.uniform(0.3, 6.0, (n, 2))
    yaw = rng.uniform(-np.pi, np.pi, n) if yaw is None else yaw
    return np.column_stack([xy, rng.uniform(0, 2, n), lw, rng.uniform(0.5, 3, n), yaw])


def shapely_iou(a, b):
    """Reference IoU [N, M] from shapely polygons of the same footprints."""
    pa, pb = [Polygon(p) for p in bev_polygons(a)], [Polygon(p) for p in bev_polygons(b)]
    return np.array([[p.intersection(q).area / p.union(q).area for q in pb] for p in pa])


# --- BEV IoU --------------------------------------------------------------------------------------


def test_bev_iou_agrees_with_shapely_on_random_rotated_boxes():
    rng = np.random.default_rng(0)
    a, b = random_boxes(rng, 40), random_boxes(rng, 30)
    iou = bev_iou(a, b)
    assert iou.shape == (40, 30)
    assert 0 < np.count_nonzero(iou) < iou.size  # both overlapping and disjoint pairs occur
    np.testing.assert_allclose(iou, shapely_iou(a, b), atol=1e-12)


def test_bev_iou_agrees_with_shapely_on_parallel_and_right_angle_edges():
    # Yaw in multiples of 45 degrees and sizes on a coarse grid give collinear edges, shared corners
    # and corners lying on edges: the degenerate cases of polygon clipping.
    rng = np.random.default_rng(1)
    yaw = lambda n: rng.integers(-4, 4, n) * (np.pi / 4)  # noqa: E731
    a, b = random_boxes(rng, 30, yaw=yaw(30)), random_boxes(rng, 30, yaw=yaw(30))
    a[:, :5], b[:, :5] = np.round(a[:, :5]), np.round(b[:, :5])
    a[:, 3:5], b[:, 3:5] = np.maximum(a[:, 3:5], 1.0), np.maximum(b[:, 3:5], 1.0)
    np.testing.assert_allclose(bev_iou(a, b), shapely_iou(a, b), atol=1e-12)


def test_bev_iou_of_contained_boxes_is_the_area_ratio():
    rng = np.random.default_rng(2)
    outer = random_boxes(rng, 20)
    outer[:, 3:5] = rng.uniform(4.0, 8.0, (20, 2))
    inner = outer.copy()
    inner[:, 3:5] = rng.uniform(0.2, 0.9, (20, 2))
    inner[:, 6] = rng.uniform(-np.pi, np.pi, 20)  # any yaw: the inner circle fits in the outer box
    iou = np.diag(bev_iou(inner, outer))
    np.testing.assert_allclose(iou, inner[:, 3] * inner[:, 4] / (outer[:, 3] * outer[:, 4]), rtol=1e-12)
    np.testing.assert_allclose(iou, np.diag(shapely_iou(inner, outer)), atol=1e-12)


def test_bev_iou_of_identical_boxes_is_one_and_of_disjoint_boxes_zero():
    rng = np.random.default_rng(3)
    a = random_boxes(rng, 25, spread=40.0)
    np.testing.assert_allclose(np.diag(bev_iou(a, a)), 1.0, atol=1e-12)
    far = a.copy()
    far[:, 0] += 100.0
    assert (bev_iou(a, far) == 0).all()
    # Touching along an edge: zero overlap area.
    assert bev_iou(np.array([box(0, 0)]), np.array([box(4, 0)]))[0, 0] == 0.0
    # Circumscribed circles overlap but the footprints do not (diagonal neighbours).
    assert bev_iou(np.array([box(0, 0, 2, 2)]), np.array([box(2.1, 2.1, 2, 2, np.pi / 4)]))[0, 0] == 0.0


def test_bev_iou_is_symmetric_and_ignores_height():
    rng = np.random.default_rng(4)
    a, b = random_boxes(rng, 15), random_boxes(rng, 12)
    np.testing.assert_allclose(bev_iou(a, b), bev_iou(b, a).T, atol=1e-12)
    lifted = b.copy()
    lifted[:, 2] += 10.0
    lifted[:, 5] *= 3.0
    np.testing.assert_allclose(bev_iou(a, lifted), bev_iou(a, b), atol=1e-12)


def test_bev_iou_of_a_box_and_its_quarter_turn_is_one_third():
    # A 4 x 2 box and the same box turned by 90 degrees share a 2 x 2 square: 4 / (8 + 8 - 4).
    iou = bev_iou(np.array([box(5, -3)]), np.array([box(5, -3, yaw=np.pi / 2)]))
    assert math.isclose(iou[0, 0], 1 / 3, rel_tol=1e-12)


def test_bev_iou_handles_empty_inputs():
    assert bev_iou(np.zeros((0, 7)), np.array([box(0, 0)])).shape == (0, 1)
    assert bev_iou(np.array([box(0, 0)]), np.zeros((0, 7))).shape == (1, 0)


def test_centre_distance_is_the_bev_distance_of_centres():
    d = centre_distance(np.array([box(0, 0, z=0.0), box(3, 4)]), np.array([box(3, 4, z=5.0)]))
    np.testing.assert_allclose(d, [[5.0], [0.0]])


# --- AP -------------------------------------------------------------------------------------------


def test_ap_on_a_hand_worked_example():
    # Frame 0: vehicles A at (10, 0) and B at (20, 10), and F at (60, 0), beyond 50 m.
    # Frame 1: vehicle C at (0, -15), turned by 90 degrees, and human H at (5, 5).
    a, b, c, f = box(10, 0), box(20, 10), box(0, -15, yaw=np.pi / 2), box(60, 0)
    h = box(5, 5, 0.6, 0.6)
    ground_truth = [gt([a, b, f], [VEHICLE] * 3), gt([c, h], [VEHICLE, HUMAN])]
    predictions = [
        pred(
            [
                f,  # 0.95 on F: beyond 50 m, left out (else it would be the first TP)
                a,  # 0.9 on A, IoU 1: TP
                box(12, 0),  # 0.8 on A shifted by 2 m, IoU 1/3 but A is taken: FP (duplicate)
                box(0, -15),  # 0.7 at C's place, but C is in frame 1: FP
            ],
            [0.95, 0.9, 0.8, 0.7],
            [VEHICLE] * 4,
        ),
        pred([box(0, -15), h], [0.6, 0.4], [VEHICLE, HUMAN]),  # 0.6 on C, IoU 1/3: TP; 0.4 on H: TP
    ]
    # B is missed. Vehicles by score: TP FP FP TP of 3 ground truth -> recall 1/3 1/3 1/3 2/3,
    # precision 1 1/2 1/3 1/2; the envelope is 1 up to recall 1/3, then 1/2 up to 2/3:
    # AP = 1/3 * 1 + 1/3 * 1/2 = 1/2. Humans: one TP of one, AP 1.
    r = ap_bev_iou(predictions, ground_truth)
    assert math.isclose(r["ap"][VEHICLE], 1 / 2) and r["ap"][HUMAN] == 1.0
    np.testing.assert_allclose(r["recall"][VEHICLE], [1 / 3, 1 / 3, 1 / 3, 2 / 3])
    np.testing.assert_allclose(r["precision"][VEHICLE], [1, 1 / 2, 1 / 3, 1 / 2])
    np.testing.assert_allclose(r["scores"][VEHICLE], [0.9, 0.8, 0.7, 0.6])
    assert r["num_gt"].tolist() == [3, 1] and r["num_tp"].tolist() == [2, 1]
    assert math.isclose(r["mean_ap"], 3 / 4)
    # At 4 m the 2 m duplicate is still a duplicate and the rest is unchanged.
    assert math.isclose(ap_centre_distance(predictions, ground_truth)["ap"][VEHICLE], 1 / 2)
    # With a 100 m region F counts: TP TP FP FP TP of 4 -> AP = 2/4 * 1 + 1/4 * 3/5 = 13/20.
    assert math.isclose(ap_bev_iou(predictions, ground_truth, max_range=100.0)["ap"][VEHICLE], 13 / 20)


def test_perfect_predictions_give_ap_one():
    rng = np.random.default_rng(5)
    ground_truth, predictions = [], []
    for _ in range(4):
        boxes = random_boxes(rng, 8, spread=35.0)
        classes = rng.integers(0, 2, 8)
        ground_truth.append(gt(boxes, classes))
        predictions.append(pred(boxes, rng.random(8), classes))
    for r in (ap_bev_iou(predictions, ground_truth), ap_centre_distance(predictions, ground_truth)):
        assert r["ap"].tolist() == [1.0, 1.0] and r["num_tp"].sum() == 32 and r["mean_ap"] == 1.0


def test_distance_criterion_matches_within_the_threshold_without_overlap():
    ground_truth = [gt([box(20, 0, 1, 1)], [VEHICLE])]
    near = [pred([box(20, 3.9, 1, 1)], [0.9], [VEHICLE])]  # 3.9 m away, footprints disjoint
    assert ap_centre_distance(near, ground_truth)["ap"][VEHICLE] == 1.0
    assert ap_bev_iou(near, ground_truth)["ap"][VEHICLE] == 0.0
    assert ap_3d(near, ground_truth, "distance", 3.8)["ap"][VEHICLE] == 0.0
    far = [pred([box(20, 4.1, 1, 1)], [0.9], [VEHICLE])]
    assert ap_centre_distance(far, ground_truth)["ap"][VEHICLE] == 0.0


def test_each_prediction_takes_the_best_unmatched_ground_truth():
    # Two vehicles 3 m apart; the first prediction sits nearest (and overlaps most with) the second.
    ground_truth = [gt([box(10, 0), box(10, 3)], [VEHICLE] * 2)]
    predictions = [pred([box(10, 2.5), box(10, 1.0)], [0.9, 0.8], [VEHICLE] * 2)]
    for r in (ap_centre_distance(predictions, ground_truth), ap_bev_iou(predictions, ground_truth)):
        assert r["num_tp"][VEHICLE] == 2 and r["ap"][VEHICLE] == 1.0
    # Nearest, not merely within the threshold: had 0.9 taken (10, 0) at 2.5 m, 0.8 would lie 3.5 m from
    # (10, 3), beyond 3 m, and miss.
    r = ap_3d([pred([box(10, 2.5), box(10, -0.5)], [0.9, 0.8], [VEHICLE] * 2)], ground_truth, "distance", 3.0)
    assert r["num_tp"][VEHICLE] == 2


def test_a_prediction_of_the_wrong_class_is_a_false_positive():
    r = ap_bev_iou([pred([box(10, 0)], [0.9], [HUMAN])], [gt([box(10, 0)], [VEHICLE])])
    assert r["ap"][VEHICLE] == 0.0 and r["num_tp"].tolist() == [0, 0]
    assert r["precision"][HUMAN].tolist() == [0.0] and math.isnan(r["ap"][HUMAN])


def test_region_is_a_bev_distance_of_the_box_centre():
    # At (30, 40) the centre lies exactly 50 m away (kept); at (30, 40.1) it lies beyond (left out).
    ground_truth = [gt([box(30, 40), box(30, 40.1, yaw=1.0)], [VEHICLE] * 2)]
    r = ap_bev_iou([pred([box(30, 40, z=20.0)], [0.9], [VEHICLE])], ground_truth)
    assert r["num_gt"][VEHICLE] == 1 and r["ap"][VEHICLE] == 1.0
    # A prediction beyond the region is left out, not a false positive.
    r = ap_bev_iou([pred([box(30, 40), box(0, -51)], [0.5, 0.9], [VEHICLE] * 2)], ground_truth)
    assert r["scores"][VEHICLE].tolist() == [0.5] and r["ap"][VEHICLE] == 1.0


def test_ignored_ground_truth_is_neither_a_miss_nor_a_false_positive():
    real, ignored = box(10, 0), box(10, 20)
    ground_truth = [gt([real, ignored], [VEHICLE] * 2, ignore=[False, True])]
    # Missing the ignored box costs nothing.
    r = ap_bev_iou([pred([real], [0.5], [VEHICLE])], ground_truth)
    assert r["ap"][VEHICLE] == 1.0 and r["num_gt"][VEHICLE] == 1
    # Predictions on the ignored box, even two of them and above the real one, are dropped.
    r = ap_bev_iou([pred([ignored, box(10.5, 20), real], [0.9, 0.8, 0.5], [VEHICLE] * 3)], ground_truth)
    assert r["ap"][VEHICLE] == 1.0 and r["scores"][VEHICLE].tolist() == [0.5]
    r = ap_centre_distance([pred([box(13, 20), real], [0.9, 0.5], [VEHICLE] * 2)], ground_truth)
    assert r["ap"][VEHICLE] == 1.0 and r["scores"][VEHICLE].tolist() == [0.5]
    # Counted as real, the same boxes give AP 1/2.
    assert ap_bev_iou([pred([real], [0.5], [VEHICLE])], [gt([real, ignored], [VEHICLE] * 2)])["ap"][VEHICLE] == 0.5
    # A prediction meeting both a real and an ignored box matches the real one.
    r = ap_bev_iou([pred([real], [0.9], [VEHICLE])], [gt([real, real], [VEHICLE] * 2, ignore=[True, False])])
    assert r["num_tp"][VEHICLE] == 1 and r["ap"][VEHICLE] == 1.0
    # An ignored box of another class absorbs nothing.
    r = ap_bev_iou([pred([ignored], [0.9], [HUMAN])], ground_truth)
    assert r["precision"][HUMAN].tolist() == [0.0]


def test_classes_select_and_order_the_outputs():
    ground_truth = [gt([box(10, 0), box(5, 5, 0.6, 0.6)], [VEHICLE, HUMAN])]
    predictions = [pred([box(5, 5, 0.6, 0.6)], [0.9], [HUMAN])]
    r = ap_bev_iou(predictions, ground_truth, classes=(HUMAN,))
    assert r["classes"] == (HUMAN,) and r["ap"].tolist() == [1.0] and r["num_gt"].tolist() == [1]


def test_ap_accepts_frames_without_boxes():
    empty_gt, empty_pred = gt(np.zeros((0, 7)), []), pred(np.zeros((0, 7)), [], [])
    r = ap_bev_iou([empty_pred, pred([box(10, 0)], [0.9], [VEHICLE])], [gt([box(10, 0)], [VEHICLE]), empty_gt])
    assert r["ap"][VEHICLE] == 0.0 and r["num_gt"].tolist() == [1, 0] and r["mean_ap"] == 0.0
    r = ap_bev_iou([empty_pred], [empty_gt])
    assert np.isnan(r["ap"]).all() and math.isnan(r["mean_ap"])


def test_nuscenes_ap_ranges_people_at_40_m_and_vehicles_at_50_m():
    from model.detector.metrics3d import nuscenes_aps, paper_aps

    gt = np.array([[45.0, 0.0, 0.0, 0.6, 0.6, 1.7, 0.0], [45.0, 5.0, 0.0, 4.5, 1.9, 1.6, 0.0]])
    classes = np.array([HUMAN, VEHICLE])
    wrong = np.array([[45.0, 0.0, 0.0, 0.6, 0.6, 1.7, 0.0], [45.0, -5.0, 0.0, 4.5, 1.9, 1.6, 0.0]])
    predictions = [(wrong, np.array([0.9, 0.9]), classes)]
    nus = nuscenes_aps(predictions, [(gt, classes)])["ap"]
    assert np.isnan(nus[HUMAN])  # beyond 40 m: no person to find, as in the devkit
    assert nus[VEHICLE] == 0.0  # within 50 m: the vehicle 10 m off is missed
    assert paper_aps(predictions, [(gt, classes)])["ap_centre_4m"]["ap"][HUMAN] == 1.0  # the paper's 50 m


def test_nuscenes_truth_keeps_the_boxes_with_lidar_returns(tiny_log):
    from model.data.log import read_log
    from model.detector.truth import nuscenes_truth

    frame = read_log(tiny_log).frames[0]
    assert len(frame.boxes) == 2
    # (lidar returns, camera visibility) of the two boxes -> which the benchmark evaluates
    for points, visibility, kept in (([-1, 5], [0.0, 0.0], [1]), ([0, -1], [0.9, 0.4], [1]), ([3, 0], [0, 0], [0])):
        frame.lidar_points, frame.visibility = np.array(points), np.array(visibility)  # -1: not counted
        boxes, classes = nuscenes_truth(frame)
        assert np.array_equal(boxes, frame.boxes[kept]) and np.array_equal(classes, frame.classes[kept])
