"""Post-processing, the smearing measure and reference-point coverage, on hand-made cases."""

from __future__ import annotations

import numpy as np
import torch

from model.detector.evaluation import coverage_distances
from model.detector.postprocess import NMS_RADIUS, postprocess, suppress_duplicates
from model.detector.smearing import smearing_count, smearing_queries


def _box(x: float, y: float, cls_size=(4.5, 1.9, 1.6)) -> list[float]:
    return [x, y, cls_size[2] / 2, *cls_size, 0.0]


def test_postprocess_keeps_the_best_query_class_pairs():
    logits = torch.tensor([[-5.0, 2.0], [1.0, -5.0], [-1.0, -2.0]])
    boxes = torch.arange(21, dtype=torch.float32).view(3, 7)
    out = postprocess(logits, boxes, None, k=2)
    assert out["queries"].tolist() == [0, 1] and out["classes"].tolist() == [1, 0]
    assert np.allclose(out["boxes"], boxes[[0, 1]].numpy())
    assert np.allclose(out["scores"], torch.sigmoid(torch.tensor([2.0, 1.0])).numpy())


def test_suppression_drops_a_worse_duplicate_of_the_same_class_only():
    vehicle, human = 0, 1
    boxes = torch.tensor([_box(10.0, 0.0), _box(10.0, 1.0), _box(10.0, 3.5), _box(30.0, 0.0)])
    # Query 0 is the best vehicle; query 1, 1 m from it, is a worse vehicle and the only human.
    logits = torch.tensor([[3.0, -9.0], [2.0, 1.0], [1.0, -9.0], [0.0, -9.0]])
    out = postprocess(logits, boxes, None, k=10)
    kept = list(zip(out["queries"].tolist(), out["classes"].tolist()))
    assert (1, vehicle) not in kept and (1, human) in kept
    assert kept[:2] == [(0, vehicle), (1, human)] and {(2, vehicle), (3, vehicle)} <= set(kept)
    raw = postprocess(logits, boxes, None, k=10, nms=False)
    assert (1, vehicle) in zip(raw["queries"].tolist(), raw["classes"].tolist())
    assert np.all(np.diff(out["scores"]) <= 0)


def test_suppression_is_greedy_a_dropped_prediction_suppresses_nothing():
    r = NMS_RADIUS[0]
    centres = np.array([[0.0, 0.0], [0.75 * r, 0.0], [1.5 * r, 0.0]])
    # 1 suppresses nothing once 0 has dropped it, so 2 (1.5 r from 0) stays.
    assert suppress_duplicates(centres, np.zeros(3, np.int64), NMS_RADIUS).tolist() == [0, 2]
    assert suppress_duplicates(centres[:0], np.zeros(0, np.int64), NMS_RADIUS).tolist() == []


def test_prediction_on_a_ray_through_an_object_but_at_the_wrong_depth_smears():
    camera = np.array([[0.0, 0.0, 1.5]])
    gt = np.array([_box(20.0, 0.0)])
    gt_classes = np.array([0])
    pred = {
        "boxes": np.array([_box(20.5, 0.3), _box(35.0, 0.2), _box(30.0, 15.0), _box(10.0, 0.1)]),
        "scores": np.array([0.9, 0.8, 0.9, 0.1]),
        "classes": np.array([0, 0, 0, 0]),
    }
    # On the object: not smeared. 35 m along the same bearing: smeared. Elsewhere: not smeared.
    # Low score: not confident.
    assert smearing_count(pred, gt, gt_classes, camera) == (1, 3)
    assert smearing_count(pred, gt[:0], gt_classes[:0], camera) == (0, 3)


def test_every_query_on_a_ray_through_an_object_but_away_from_it_smears_whatever_its_score():
    camera = np.array([[0.0, 0.0, 1.5], [0.0, 0.0, 1.5]])
    gt = np.array([_box(20.0, 0.0)])  # 4.5 x 1.9 m: from the origin its corners span +-3.1 degrees
    centres = np.array(
        [
            [20.5, 0.3, 0.5],  # on the object
            [40.0, 1.5, 0.5],  # behind it, 2.1 degrees off its centre: inside its footprint's bearings
            [40.0, 4.0, 0.5],  # 5.7 degrees off: past the 3.1 + 2 degree band, beside the object
            [10.0, -0.5, 0.5],  # in front of it on the ray, 10 m away
            [80.0, 0.0, 0.5],  # on the ray but beyond the evaluation range
        ]
    )
    assert smearing_queries(centres, gt, camera).tolist() == [False, True, False, True, False]
    assert not smearing_queries(centres, gt[:0], camera).any()


def test_coverage_is_the_distance_to_the_nearest_reference_point():
    reference = np.array([[10.0, 0.0, 0.5], [20.0, 5.0, 0.5]])
    gt = np.array([_box(10.0, 3.0), _box(23.0, 9.0)])
    assert np.allclose(coverage_distances(reference, gt), [3.0, 5.0])
    assert np.isinf(coverage_distances(reference[:0], gt)).all()


def test_suppression_matches_the_one_by_one_greedy_rule_on_random_crowds():
    def one_by_one(centres, classes):
        kept = []
        for i in range(len(centres)):
            near = [j for j in kept if classes[j] == classes[i]]
            if all(np.hypot(*(centres[i] - centres[j])) >= NMS_RADIUS[classes[i]] for j in near):
                kept.append(i)
        return kept

    for seed in range(8):
        rng = np.random.default_rng(seed)
        centres, classes = rng.uniform(-6, 6, (150, 2)), rng.integers(0, 2, 150)
        assert suppress_duplicates(centres, classes, NMS_RADIUS).tolist() == one_by_one(centres, classes)


def test_suppression_keeps_every_prediction_of_a_class_without_a_radius():
    centres = np.zeros((3, 2))
    assert suppress_duplicates(centres, np.array([2, 2, 0]), NMS_RADIUS).tolist() == [0, 1, 2]


def _origins(kind, camera, detection):
    from model.detector.trace import QueryOrigins

    kind, camera, detection = (torch.tensor(x) for x in (kind, camera, detection))
    none = torch.full_like(kind, -1)
    return QueryOrigins(kind, camera, detection, none.clone(), none.clone())


def test_ray_rescoring_lowers_all_but_the_best_query_of_each_ray_and_class():
    from model.detector.postprocess import RAY_RESCORE, rescore_rays
    from model.detector.trace import FROM_LEARNED, FROM_RAY

    # Queries 0-2: one ray (camera 0, detection 1); 3-4: camera 1's detection 1, another ray;
    # 5: a learned query. Scores per (vehicle, human).
    scores = torch.tensor([[0.9, 0.1], [0.5, 0.6], [0.9, 0.2], [0.4, 0.3], [0.3, 0.3], [0.8, 0.8]])
    kinds = [FROM_RAY] * 5 + [FROM_LEARNED]
    origins = _origins(kinds, [0, 0, 0, 1, 1, -1], [1, 1, 1, 1, 1, -1])
    out = rescore_rays(scores, origins)
    f = RAY_RESCORE
    expected = [[0.9, 0.1 * f], [0.5 * f, 0.6], [0.9, 0.2 * f], [0.4, 0.3], [0.3 * f, 0.3], [0.8, 0.8]]
    assert torch.allclose(out, torch.tensor(expected))  # ties both keep theirs; the learned query too
    assert torch.equal(rescore_rays(scores, origins, factor=1.0), scores)


def test_postprocess_rescores_along_rays_before_the_suppression_and_not_without_it():
    # Two queries of one ray, 15 m apart (no BEV suppression between them), and one of another ray.
    boxes = torch.tensor([_box(10.0, 0.0), _box(25.0, 0.0), _box(10.0, 8.0)])
    logits = torch.logit(torch.tensor([[0.8, 0.01], [0.75, 0.01], [0.7, 0.01]]))
    from model.detector.trace import FROM_RAY

    origins = _origins([FROM_RAY] * 3, [0, 0, 2], [0, 0, 0])
    out = postprocess(logits, boxes, origins, k=3)
    vehicles = out["queries"][out["classes"] == 0].tolist()
    assert vehicles == [0, 2, 1]  # the ray's second query fell below the other ray's best
    raw = postprocess(logits, boxes, origins, k=3, nms=False)
    assert raw["queries"][raw["classes"] == 0].tolist() == [0, 1, 2]


def test_ap_per_band_scores_each_band_on_its_own_objects_and_ignores_the_edges():
    from model.detector.diagnosis import BAND_MARGIN
    from model.detector.evaluation import band_aps

    car = [4.5, 1.9, 1.6, 0.0]
    gt = np.array([[5.0, 0.0, 0.8, *car], [25.0, 0.0, 0.8, *car], [10.5, 5.0, 0.8, *car]])
    classes = np.zeros(3, dtype=np.int64)
    # A hit on the near car, a miss far away (the far prediction 5 m off: a false positive), and
    # a hit on the car at 11.6 m, within 1 m of the 10 m edge of the 0-10 m band.
    boxes = np.array([[5.0, 0.0, 0.8, *car], [30.0, 0.0, 0.8, *car], [10.5, 5.0, 0.8, *car]])
    scores, pred_classes = np.array([0.5, 0.9, 0.4]), np.zeros(3, dtype=np.int64)
    bands = ((0, 10), (10, 20), (20, 30))
    near, mid, far = band_aps([(boxes, scores, pred_classes)], [(gt, classes)], bands, BAND_MARGIN)
    assert near[0] == 1.0  # the edge car's hit counts neither way in 0-10 m
    assert mid[0] == 1.0  # ... and is the only object of 10-20 m
    assert far[0] == 0.0
    assert np.isnan(near[1])  # no person anywhere
