"""Box coding and the set loss of model/detector: round trips, minima, normalisation, gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from model.classes import HUMAN, VEHICLE
from model.detector.box_coding import MIN_SIZE, decode_boxes, encode_boxes
from model.detector.losses import SetCriterion, sigmoid_focal_loss
from model.geometry import wrap_yaw

TARGET_BOXES = torch.tensor(
    [
        [12.0, 1.5, 0.8, 4.5, 1.8, 1.5, 0.3],
        [-6.0, -3.0, 0.9, 0.6, 0.5, 1.7, -2.0],
        [25.0, 8.0, 1.2, 9.0, 2.5, 3.2, math.pi - 1e-3],
    ]
)
TARGET_CLASSES = torch.tensor([VEHICLE, HUMAN, VEHICLE])


def perfect_outputs(q: int = 6, layers: int = 2, confidence: float = 12.0):
    """Decoder outputs whose first queries are exactly the targets, confidently, and the rest empty."""
    m = min(q, len(TARGET_CLASSES))
    logits = torch.full((1, q, 2), -confidence)  # [1, Q, C]
    logits[0, torch.arange(m), TARGET_CLASSES[:m]] = confidence
    code = torch.zeros(1, q, 8)  # [1, Q, 8]
    code[0, :, 3:6] = math.log(1.0)
    code[0, :, 7] = 1.0
    code[0, :m] = encode_boxes(TARGET_BOXES[:m])
    outputs = [{"logits": logits.clone(), "code": code.clone(), "boxes": decode_boxes(code)} for _ in range(layers)]
    return outputs, [{"classes": TARGET_CLASSES, "boxes": TARGET_BOXES}]


# --- box coding ---------------------------------------------------------------------------------


def test_encode_decode_round_trip_keeps_boxes_and_wraps_yaw():
    yaws = torch.tensor([-math.pi, -math.pi + 1e-6, math.pi - 1e-6, math.pi, 0.0, 1.0, -2.5], dtype=torch.float64)
    rng = np.random.default_rng(0)
    boxes = torch.cat(
        [torch.as_tensor(rng.uniform(-30, 30, (7, 3))), torch.as_tensor(rng.uniform(0.3, 10, (7, 3))), yaws[:, None]], 1
    )
    out = decode_boxes(encode_boxes(boxes))
    torch.testing.assert_close(out[:, :6], boxes[:, :6])
    torch.testing.assert_close(out[:, 6], torch.as_tensor(wrap_yaw(yaws.numpy())), atol=1e-9, rtol=0)
    assert out[3, 6].item() == pytest.approx(-math.pi)  # +pi is -pi in [-pi, pi)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_decoded_yaw_lies_in_the_half_open_interval(dtype):
    code = torch.zeros(5, 8, dtype=dtype)
    code[:, 6:] = torch.tensor([[0.0, -1.0], [-0.0, -1.0], [1e-9, -1.0], [-1e-9, -1.0], [0.0, 0.0]], dtype=dtype)
    yaw = decode_boxes(code)[:, 6]
    assert bool(((yaw >= -math.pi) & (yaw < math.pi)).all())
    assert yaw[0].item() == pytest.approx(-math.pi) and yaw[1].item() == pytest.approx(-math.pi)


def test_decoded_yaw_needs_no_unit_sin_cos():
    code = torch.zeros(1, 8)
    code[0, 6:] = torch.tensor([3.0, 3.0])
    assert decode_boxes(code)[0, 6].item() == pytest.approx(math.pi / 4)


def test_degenerate_sizes_are_clamped_before_the_log():
    code = encode_boxes(torch.tensor([[0.0, 0, 0, 0.0, -1.0, 0.01, 0]]))
    assert torch.isfinite(code).all()
    torch.testing.assert_close(code[0, 3:6], torch.full((3,), math.log(MIN_SIZE)))


# --- set loss -----------------------------------------------------------------------------------


def test_loss_is_minimal_for_perfect_predictions_and_grows_when_shifted():
    criterion = SetCriterion()
    outputs, targets = perfect_outputs()
    perfect = criterion(outputs, targets)
    assert perfect["total"].item() < 1e-4
    assert perfect["layer0.box"].item() == pytest.approx(0.0, abs=1e-6)

    for out in outputs:
        out["code"] = out["code"] + torch.tensor([0.5, -0.5, 0.2, 0, 0, 0, 0, 0])
        out["boxes"] = decode_boxes(out["code"])
    shifted = criterion(outputs, targets)
    # Every matched pair is off by 1.2 in L1; weight_box 0.25, normalised by 3 boxes.
    assert shifted["layer0.box"].item() == pytest.approx(0.25 * 1.2, rel=1e-5)
    assert shifted["total"] > perfect["total"]


def test_loss_dict_has_every_layer_and_a_summed_total():
    outputs, targets = perfect_outputs(layers=3)
    for out in outputs:
        out["logits"] = torch.zeros_like(out["logits"])
    losses = SetCriterion()(outputs, targets)
    keys = {f"layer{i}.{k}" for i in range(3) for k in ("class", "box")}
    assert set(losses) == keys | {"total"}
    torch.testing.assert_close(losses["total"], sum(losses[k] for k in keys))


def test_focal_term_is_summed_over_all_queries_and_normalised_by_target_count():
    rng = np.random.default_rng(1)
    q = 5
    logits = torch.as_tensor(rng.normal(0, 1.5, (1, q, 2)), dtype=torch.float32)
    code = encode_boxes(TARGET_BOXES[[0]].expand(q, 7))[None]  # every query on target 0
    criterion = SetCriterion(weight_class=1.0)

    for m in (1, 2, 3):
        targets = [{"classes": TARGET_CLASSES[:m], "boxes": TARGET_BOXES[:m]}]
        [(pred_idx, target_idx)] = criterion.matcher(logits, decode_boxes(code), targets)
        onehot = torch.zeros(1, q, 2)
        onehot[0, pred_idx, TARGET_CLASSES[:m][target_idx]] = 1.0
        expected = sigmoid_focal_loss(logits, onehot).sum() / m
        loss = criterion([{"logits": logits, "code": code}], targets)["layer0.class"]
        torch.testing.assert_close(loss, expected)

    # No targets: every query is a negative and the normaliser is 1, not 0.
    empty = [{"classes": torch.zeros(0, dtype=torch.long), "boxes": torch.zeros(0, 7)}]
    losses = criterion([{"logits": logits, "code": code}], empty)
    torch.testing.assert_close(losses["layer0.class"], sigmoid_focal_loss(logits, torch.zeros_like(logits)).sum())
    assert losses["layer0.box"].item() == 0.0


def test_focal_loss_matches_its_closed_form():
    logits = torch.tensor([-2.0, 0.0, 3.0])
    for t in (0.0, 1.0):
        p = logits.sigmoid()
        p_t = p if t else 1 - p
        alpha_t = 0.25 if t else 0.75
        expected = -alpha_t * (1 - p_t) ** 2 * p_t.log()
        torch.testing.assert_close(sigmoid_focal_loss(logits, torch.full_like(logits, t)), expected)


def test_more_targets_than_queries_and_batches_of_mixed_frames():
    outputs, _ = perfect_outputs(q=2)
    outputs = [{k: torch.cat([v, v]) for k, v in out.items()} for out in outputs]  # two frames
    targets = [
        {"classes": TARGET_CLASSES, "boxes": TARGET_BOXES},  # M = 3 > Q = 2
        {"classes": torch.zeros(0, dtype=torch.long), "boxes": torch.zeros(0, 7)},
    ]
    losses = SetCriterion()(outputs, targets)
    assert torch.isfinite(losses["total"])
    # Frame 0's two queries sit exactly on targets 0 and 1: only the normaliser (3 boxes) and the
    # unmatched third target are left, and an unmatched target costs nothing in L1.
    assert losses["layer0.box"].item() == pytest.approx(0.0, abs=1e-6)


def test_gradients_flow_to_logits_and_codes():
    outputs, targets = perfect_outputs(confidence=0.5)
    for out in outputs:
        out["code"] = (out["code"] + 0.3).requires_grad_()
        out["logits"] = out["logits"].clone().requires_grad_()
    SetCriterion()(outputs, targets)["total"].backward()
    for out in outputs:
        assert torch.isfinite(out["logits"].grad).all() and out["logits"].grad.abs().sum() > 0
        assert torch.isfinite(out["code"].grad).all() and out["code"].grad[0, :3].abs().sum() > 0
        assert out["code"].grad[0, 3:].abs().sum() == 0  # unmatched queries get no box gradient


def test_a_few_optimiser_steps_lower_the_loss():
    torch.manual_seed(0)
    q = 6
    logits = torch.zeros(1, q, 2, requires_grad=True)
    code = torch.randn(1, q, 8).mul(3.0).requires_grad_()
    targets = [{"classes": TARGET_CLASSES, "boxes": TARGET_BOXES}]
    criterion = SetCriterion()
    optimiser = torch.optim.AdamW([logits, code], lr=0.1)

    history = []
    for _ in range(60):
        loss = criterion([{"logits": logits, "code": code}], targets)["total"]
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        history.append(loss.item())
    assert history[-1] < 0.5 * history[0]


def test_wrong_class_count_and_empty_outputs_are_refused():
    outputs, targets = perfect_outputs()
    with pytest.raises(ValueError, match="classes"):
        SetCriterion(num_classes=3)(outputs, targets)
    with pytest.raises(ValueError, match="no decoder layer"):
        SetCriterion()([], targets)


def test_spared_queries_near_a_target_of_their_class_take_no_class_loss_and_the_matched_one_does():
    # Three queries on target 0 (a vehicle): one is matched, two are duplicates; a fourth sits
    # 3 m away from it, beyond the 2 m vehicle radius; a fifth is near target 1 (a person).
    boxes = TARGET_BOXES[[0, 0, 0, 0, 1]].clone()
    boxes[1, 0] += 1.0  # 1 m off: within 2.0 m
    boxes[2, 1] += 1.5
    boxes[3, 0] += 3.0  # 3 m off: not spared
    boxes[4, 0] += 0.3  # 0.3 m from the person: within 0.7 m for the human class only
    logits = torch.tensor([[[3.0, -3.0], [1.0, -2.0], [0.5, -1.0], [0.2, -1.5], [-1.0, 0.5]]])
    code = encode_boxes(boxes)[None]
    targets = [{"classes": TARGET_CLASSES[:2], "boxes": TARGET_BOXES[:2]}]
    plain = SetCriterion(weight_class=1.0)
    sparing = SetCriterion(weight_class=1.0, spare_radius=(2.0, 0.7))
    [(pred_idx, target_idx)] = plain.matcher(logits, decode_boxes(code), targets)
    onehot = torch.zeros_like(logits)
    onehot[0, pred_idx, TARGET_CLASSES[:2][target_idx]] = 1.0
    focal = sigmoid_focal_loss(logits, onehot)
    keep = torch.ones_like(logits, dtype=torch.bool)
    unmatched = [q for q in range(5) if q not in pred_idx.tolist()]
    for q in unmatched:
        if q in (1, 2):
            keep[0, q, VEHICLE] = False
        if q == 4:
            keep[0, q, HUMAN] = False
    assert set(pred_idx.tolist()) == {0, 4}  # the exact queries take the targets
    spared = sparing.spared(decode_boxes(code), targets)
    assert spared[0, :, VEHICLE].tolist() == [True, True, True, False, False]
    assert spared[0, :, HUMAN].tolist() == [False, False, False, False, True]
    got = sparing([{"logits": logits, "code": code}], targets)["layer0.class"]
    torch.testing.assert_close(got, (focal * keep).sum() / 2)
    assert got < plain([{"logits": logits, "code": code}], targets)["layer0.class"]
    with pytest.raises(ValueError, match="spare_radius"):
        SetCriterion(spare_radius=(2.0,))


def test_sparing_around_the_match_measures_the_radius_from_the_matched_query():
    # The matched query sits 0.5 m off a person; a duplicate 0.5 m off on the other side is within
    # 0.7 m of the person but 1.0 m from the match: the suppression keeps it, so only sparing
    # around the target spares it. A second duplicate 0.3 m from the match is spared either way.
    boxes = TARGET_BOXES[[1, 1, 1]].clone()
    boxes[0, 0] += 0.5
    boxes[1, 0] -= 0.5
    boxes[2, 0] += 0.8
    logits = torch.tensor([[[-3.0, 3.0], [-3.0, 0.5], [-3.0, 0.2]]])
    code = encode_boxes(boxes)[None]
    targets = [{"classes": TARGET_CLASSES[1:2], "boxes": TARGET_BOXES[1:2]}]
    around = {a: SetCriterion(weight_class=1.0, spare_radius=(2.0, 0.7), spare_around=a) for a in ("target", "match")}
    [(pred_idx, _)] = around["match"].matcher(logits, decode_boxes(code), targets)
    assert pred_idx.tolist() == [0]
    focal = sigmoid_focal_loss(logits, torch.tensor([[[0.0, 1.0], [0.0, 0.0], [0.0, 0.0]]]))
    keep = torch.ones_like(focal, dtype=torch.bool)
    keep[0, 2, HUMAN] = False  # 0.3 m from the match, 0.8 m from the person
    got = around["match"]([{"logits": logits, "code": code}], targets)["layer0.class"]
    torch.testing.assert_close(got, (focal * keep).sum())
    keep = torch.ones_like(focal, dtype=torch.bool)
    keep[0, 1, HUMAN] = False  # 0.5 m from the person
    got = around["target"]([{"logits": logits, "code": code}], targets)["layer0.class"]
    torch.testing.assert_close(got, (focal * keep).sum())
    with pytest.raises(ValueError, match="spare_around"):
        SetCriterion(spare_radius=(2.0, 0.7), spare_around="query")
