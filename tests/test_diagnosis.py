"""The localisation diagnosis: errors split along and across the camera ray, per block."""

from __future__ import annotations

import numpy as np
import torch

from model.detector.diagnosis import frame_crowding, frame_errors, split_error, summarise, viewing_rays


def test_an_error_along_the_ray_is_depth_and_one_across_it_is_not():
    ray = np.array([[1.0, 0.0], [0.0, 1.0]])
    truth = np.array([[20.0, 0.0], [0.0, 10.0]])
    along, across = split_error(np.array([[21.5, 0.0], [0.4, 10.0]]), truth, ray)
    assert np.allclose(along, [1.5, 0.0]) and np.allclose(across, [0.0, 0.4])
    along, _ = split_error(np.array([[18.0, 0.0]]), truth[:1], ray[:1])
    assert np.allclose(along, [-2.0])  # too near is negative


def test_the_ray_comes_from_the_camera_that_looks_at_the_object():
    cam_centres = np.array([[1.5, 0.0], [-1.0, 0.0]])
    cam_axes = np.array([[1.0, 0.0], [-1.0, 0.0]])  # front and back cameras
    rays = viewing_rays(np.array([[11.5, 0.0], [-11.0, 2.0]]), cam_centres, cam_axes)
    assert np.allclose(rays[0], [1.0, 0.0])
    assert np.allclose(rays[1], np.array([-10.0, 2.0]) / np.hypot(10.0, 2.0))


def _outputs(centres_per_layer, scores):
    outputs = []
    for centres in centres_per_layer:
        boxes = torch.zeros(len(centres), 7)
        boxes[:, :2] = torch.tensor(centres)
        outputs.append({"boxes": boxes, "logits": torch.logit(torch.tensor(scores))})
    return outputs


def test_the_finding_query_is_the_nearest_confident_one_and_its_error_is_followed_through_the_blocks():
    cams = {"T_ego_cam": torch.eye(4)[None].repeat(1, 1, 1)}
    cams["T_ego_cam"][0, :3, :3] = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # looks +x
    gt = np.array([[20.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0], [40.0, 30.0, 0.8, 0.6, 0.6, 1.8, 0.0]])
    classes = np.array([0, 1])
    initial = np.array([[25.0, 0.0, 0.5], [20.0, 0.5, 0.5], [40.0, 30.0, 0.5]])
    layers = [[[22.0, 0.0], [20.0, 0.5], [40.0, 30.0]], [[21.0, 0.0], [20.3, 0.2], [40.0, 30.0]]]
    scores = [[0.9, 0.0], [0.2, 0.0], [0.9, 0.1]]  # query 1 is nearer but not confident; query 2 is a vehicle
    found, along, across = frame_errors(_outputs(layers, scores), initial, gt, classes, cams)
    assert found.tolist() == [True, False]  # no confident human query
    assert np.allclose(along[0], [5.0, 2.0, 1.0]) and np.allclose(across[0], 0.0)
    assert np.isnan(along[1]).all()
    records = [
        {"class": 0, "distance": 20.0, "found": True, "along": along[0], "across": across[0]},
        {"class": 1, "distance": 50.0 - 1e-6, "found": False, "along": along[1], "across": across[1]},
    ]
    summary = summarise(records, num_layers=2)
    band = summary["vehicle"]["bands"][2]  # 20-30 m
    assert band["objects"] == 1 and band["found"] == 1.0 and band["along_m"] == 1.0
    assert summary["human"]["bands"][3]["found"] == 0.0
    assert [r["along_m"] for r in summary["vehicle"]["layers"]] == [5.0, 2.0, 1.0]


def test_crowding_counts_the_scoring_queries_of_the_class_near_each_object_and_keeps_the_best_score():
    gt = np.array([[20.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0], [40.0, 30.0, 0.8, 0.6, 0.6, 1.8, 0.0]])
    classes = np.array([0, 1])
    centres = [[20.5, 0.0], [19.0, 0.5], [21.0, 1.5], [23.0, 0.0], [40.2, 30.0]]
    # vehicle scores: 0.4 and 0.2 near it, 0.01 near it (too low to count), 0.9 but 3 m away;
    # the last query is near the person but scores for the vehicle class only.
    scores = [[0.4, 0.0], [0.2, 0.0], [0.01, 0.0], [0.9, 0.0], [0.8, 0.02]]
    crowd, best = frame_crowding(_outputs([centres], scores), gt, classes)
    assert crowd.tolist() == [2, 0]
    assert np.allclose(best, [0.4, 0.02])
    no_queries = [{"boxes": torch.zeros(0, 7), "logits": torch.zeros(0, 2)}]
    empty_crowd, empty_best = frame_crowding(no_queries, gt, classes)
    assert empty_crowd.tolist() == [0, 0] and empty_best.tolist() == [0.0, 0.0]
