"""The Hungarian matcher of model/detector/matcher.py: optimal, one-to-one, and robust to edge cases."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from model.classes import HUMAN, VEHICLE
from model.detector.matcher import HungarianMatcher


def random_boxes(rng: np.random.Generator, n: int) -> torch.Tensor:
    """``[n, 7]`` plausible boxes: centres within 20 m, sizes 0.4..5 m, any yaw."""
    center = rng.uniform(-20, 20, (n, 3))
    size = rng.uniform(0.4, 5.0, (n, 3))
    yaw = rng.uniform(-np.pi, np.pi, (n, 1))
    return torch.as_tensor(np.concatenate([center, size, yaw], 1), dtype=torch.float64)


def random_frame(rng: np.random.Generator, q: int, m: int, c: int = 2):
    logits = torch.as_tensor(rng.normal(0, 2, (1, q, c)))  # [1, Q, C]
    boxes = random_boxes(rng, q)[None]  # [1, Q, 7]
    target = {"classes": torch.as_tensor(rng.integers(0, c, m)), "boxes": random_boxes(rng, m)}
    return logits, boxes, target


def reference_cost(logits, boxes, target, cost_class=2.0, cost_box=0.25, alpha=0.25, gamma=2.0) -> np.ndarray:
    """``[Q, M]`` DETR3D cost written out in numpy, independently of the matcher's code."""
    p = 1.0 / (1.0 + np.exp(-logits.numpy()))  # [Q, C]
    pos = -np.log(p) * alpha * (1 - p) ** gamma
    neg = -np.log(1 - p) * (1 - alpha) * p**gamma
    cls = (pos - neg)[:, target["classes"].numpy()]  # [Q, M]

    def code(b):
        b = b.numpy()
        return np.concatenate([b[:, :3], np.log(b[:, 3:6]), np.sin(b[:, 6:]), np.cos(b[:, 6:])], 1)

    l1 = np.abs(code(boxes)[:, None] - code(target["boxes"])[None]).sum(-1)  # [Q, M]
    return cost_class * cls + cost_box * l1


def brute_force_min(cost: np.ndarray) -> float:
    """Least total cost of a one-to-one assignment of min(Q, M) pairs, by enumeration."""
    q, m = cost.shape
    if q >= m:  # target j goes to query perm[j]
        return min(sum(cost[perm[j], j] for j in range(m)) for perm in itertools.permutations(range(q), m))
    return min(sum(cost[i, perm[i]] for i in range(q)) for perm in itertools.permutations(range(m), q))


@pytest.mark.parametrize("seed", range(40))
def test_matcher_is_optimal_against_brute_force(seed):
    rng = np.random.default_rng(seed)
    q, m = int(rng.integers(1, 7)), int(rng.integers(1, 5))  # Q <= 6, M <= 4, some M > Q
    logits, boxes, target = random_frame(rng, q, m)
    [(pred_idx, target_idx)] = HungarianMatcher()(logits, boxes, [target])

    cost = reference_cost(logits[0], boxes[0], target)
    assert len(pred_idx) == len(target_idx) == min(q, m)
    assert len(set(pred_idx.tolist())) == len(set(target_idx.tolist())) == min(q, m)
    assert cost[pred_idx.numpy(), target_idx.numpy()].sum() == pytest.approx(brute_force_min(cost), abs=1e-9)


def test_cost_matrix_matches_the_detr3d_formula():
    rng = np.random.default_rng(0)
    logits, boxes, target = random_frame(rng, 5, 3)
    cost = HungarianMatcher().cost_matrix(logits[0], boxes[0], target["classes"], target["boxes"])
    np.testing.assert_allclose(cost.numpy(), reference_cost(logits[0], boxes[0], target), rtol=1e-9, atol=1e-9)


def test_frames_without_targets_match_nothing():
    rng = np.random.default_rng(1)
    logits, boxes, empty = random_frame(rng, 4, 0)
    logits2, boxes2, full = random_frame(rng, 4, 2)
    indices = HungarianMatcher()(torch.cat([logits, logits2]), torch.cat([boxes, boxes2]), [empty, full])
    assert [len(p) for p, _ in indices] == [0, 2]
    assert indices[0][0].dtype == indices[0][1].dtype == torch.int64


def test_more_targets_than_queries_matches_every_query():
    rng = np.random.default_rng(2)
    logits, boxes, target = random_frame(rng, 2, 4)
    [(pred_idx, target_idx)] = HungarianMatcher()(logits, boxes, [target])
    assert sorted(pred_idx.tolist()) == [0, 1]
    assert len(set(target_idx.tolist())) == 2


def test_queries_on_shuffled_targets_recover_the_permutation():
    rng = np.random.default_rng(3)
    targets = random_boxes(rng, 5)
    classes = torch.tensor([VEHICLE, HUMAN, VEHICLE, HUMAN, VEHICLE])
    perm = torch.as_tensor(rng.permutation(5))  # query i sits on target perm[i]
    logits = torch.full((1, 5, 2), -4.0, dtype=torch.float64)
    logits[0, torch.arange(5), classes[perm]] = 4.0
    [(pred_idx, target_idx)] = HungarianMatcher()(logits, targets[perm][None], [{"classes": classes, "boxes": targets}])
    assert target_idx.tolist() == perm[pred_idx].tolist()


def test_code_weights_select_the_dimensions_that_count():
    # Two queries at the right centres but with swapped sizes: centre-only weights ignore the sizes.
    targets = torch.tensor([[0.0, 0, 0, 4, 2, 1.5, 0], [10.0, 0, 0, 0.5, 0.5, 1.8, 0]])
    preds = torch.tensor([[[0.0, 0, 0, 0.5, 0.5, 1.8, 0], [10.0, 0, 0, 4, 2, 1.5, 0]]])
    logits = torch.zeros(1, 2, 2)
    target = {"classes": torch.tensor([VEHICLE, VEHICLE]), "boxes": targets}
    [(_, by_size)] = HungarianMatcher(cost_class=0.0, code_weights=(0, 0, 0, 1, 1, 1, 0, 0))(logits, preds, [target])
    [(_, by_centre)] = HungarianMatcher(cost_class=0.0, code_weights=(1, 1, 1, 0, 0, 0, 0, 0))(logits, preds, [target])
    assert by_size.tolist() == [1, 0]
    assert by_centre.tolist() == [0, 1]


def test_matcher_takes_no_gradients_and_survives_nonfinite_predictions():
    rng = np.random.default_rng(4)
    logits, boxes, target = random_frame(rng, 4, 3)
    logits = logits.clone().requires_grad_()
    boxes = boxes.clone()
    boxes[0, 1, 0] = float("nan")
    logits.data[0, 2, 0] = float("inf")
    matcher = HungarianMatcher()
    [(pred_idx, _)] = matcher(logits, boxes, [target])
    assert len(pred_idx) == 3
    assert not matcher.cost_matrix(logits[0], boxes[0], target["classes"], target["boxes"]).requires_grad


def test_mismatched_batch_is_refused():
    rng = np.random.default_rng(5)
    logits, boxes, target = random_frame(rng, 3, 1)
    with pytest.raises(ValueError, match="target dicts"):
        HungarianMatcher()(logits, boxes, [target, target])
