"""The oracle prior source: exact ground truth at zero knobs, each knob degrading only its own prior,
and noise fixed by (seed, log, frame, camera)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.nn.functional import avg_pool2d

from model.classes import CLASS_NAMES
from model.data.log import read_log
from model.errors import UserError
from model.priors.interface import FEATURE_STRIDES, MAP_STRIDE, NUM_SEMANTIC
from model.priors.oracle import CameraPriors, OracleKnobs, OracleSource, degrade_camera, noise_key
from model.priors.targets import depth_target, frame_dense_targets, semantic_target

SAMPLE_LOG = Path(__file__).resolve().parents[1] / "sample_logs" / "test-000000"
SIZE = (224, 384)  # (H, W) pixels
KEY = noise_key(0, "synthetic", 0, "CAM_FRONT")
ALL_KNOBS = OracleKnobs(box_jitter_px=3.0, miss_rate=0.3, false_rate=2.0, depth_noise=0.1, semantic_blur=1.5, seed=7)


def pooled_features(images: torch.Tensor) -> list[torch.Tensor]:
    """Deterministic stand-in for the backbone's extractor: the image averaged to each stride."""
    return [avg_pool2d(images, s) for s in FEATURE_STRIDES]


def synthetic_truth(m: int = 40, seed: int = 0, min_side: float = 5.0) -> CameraPriors:
    """Ground truth of one 384x224 camera: ``m`` boxes with distinct track ids well inside the image,
    a semantic map with those boxes painted in, and a depth map with a ramp and some sky."""
    rng = np.random.default_rng(seed)
    h, w = SIZE
    side = rng.uniform(min_side, 40.0, (m, 2))
    x0, y0 = rng.uniform(10, w - 60, m), rng.uniform(10, h - 60, m)
    boxes = np.stack([x0, y0, x0 + side[:, 0], y0 + side[:, 1]], 1).round() + 0.5
    classes = rng.integers(0, len(CLASS_NAMES), m)
    labels = np.zeros(SIZE, np.int64)
    for (a, b, c, d), cls in zip(boxes.astype(int), classes):
        labels[b:d, a:c] = 1 + cls
    depth_m = np.tile(np.linspace(2.0, 50.0, h, dtype=np.float32)[:, None], (1, w))
    depth_m[:40] = 0.0  # sky
    return CameraPriors(
        boxes=boxes.astype(np.float32),
        classes=classes,
        scores=np.ones(m, np.float32),
        track_ids=np.arange(1, m + 1) * 7,
        semantic=semantic_target(labels),
        depth=depth_target(depth_m),
    )


def assert_same_detections(a: CameraPriors, b: CameraPriors) -> None:
    for name in ("boxes", "classes", "scores", "track_ids"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def assert_valid(p: CameraPriors) -> None:
    h, w = SIZE
    assert p.boxes.dtype == np.float32 and p.boxes.shape == (len(p.classes), 4)
    assert np.all(p.boxes[:, 2] > p.boxes[:, 0]) and np.all(p.boxes[:, 3] > p.boxes[:, 1])
    assert np.all(p.boxes[:, :2] >= -0.5) and np.all(p.boxes[:, 2] <= w - 0.5) and np.all(p.boxes[:, 3] <= h - 0.5)
    assert np.all((p.scores >= 0) & (p.scores <= 1))
    assert set(p.classes.tolist()) <= set(range(len(CLASS_NAMES)))
    np.testing.assert_allclose(p.semantic.sum(axis=0), 1.0, atol=1e-5)
    assert p.semantic.min() >= 0 and 0 <= p.depth.min() and p.depth.max() <= 1


# --- the source on logs ---------------------------------------------------------------------------


@pytest.mark.parametrize("log_path", ["tiny", "sample"])
def test_zero_knobs_give_ground_truth_exactly(log_path, tiny_log):
    if log_path == "sample" and not SAMPLE_LOG.is_dir():
        pytest.skip("sample logs not present")
    log = read_log(tiny_log if log_path == "tiny" else SAMPLE_LOG)
    frame = log.frames[-1]
    cams = log.rig.camera_names
    out = OracleSource(pooled_features)(frame)
    semantic, depth = frame_dense_targets(frame, cams)
    assert torch.equal(out.semantic, semantic) and torch.equal(out.depth, depth)
    assert out.image_size == (log.rig.cameras[0].height, log.rig.cameras[0].width)
    assert len(out.detections) == len(cams)
    for cam, det in zip(cams, out.detections):
        gt = frame.boxes_2d[cam]
        np.testing.assert_array_equal(det.boxes.numpy(), gt.xyxy)  # half-pixel coordinates are exact in float32
        np.testing.assert_array_equal(det.classes.numpy(), gt.classes)
        assert torch.all(det.scores == 1.0) and det.boxes.dtype == torch.float32
    assert sum(len(d) for d in out.detections) == sum(len(frame.boxes_2d[c]) for c in cams) > 0


def test_features_come_from_the_given_extractor(tiny_log):
    frame = read_log(tiny_log).frames[0]
    seen, returned = [], []

    def extractor(images):
        seen.append(images)
        returned[:] = pooled_features(images)
        return returned

    out = OracleSource(extractor, ALL_KNOBS)(frame)
    (images,) = seen
    cams = frame.rig.camera_names
    expected = np.stack([frame.image(c) for c in cams]).transpose(0, 3, 1, 2) / 255.0
    assert images.shape == (len(cams), 3, 48, 64) and images.dtype == torch.float32
    np.testing.assert_allclose(images.numpy(), expected, atol=1e-6)
    assert len(out.features) == len(FEATURE_STRIDES)
    assert all(a is b for a, b in zip(out.features, returned))


def test_degraded_outputs_keep_the_interface_shapes():
    if not SAMPLE_LOG.is_dir():
        pytest.skip("sample logs not present")
    frame = read_log(SAMPLE_LOG).frames[3]
    out = OracleSource(pooled_features, ALL_KNOBS)(frame)
    n, (h, w) = len(frame.rig.cameras), out.image_size
    assert out.semantic.shape == (n, NUM_SEMANTIC, h // MAP_STRIDE, w // MAP_STRIDE)
    assert out.depth.shape == (n, 1, h // MAP_STRIDE, w // MAP_STRIDE)
    assert out.semantic.dtype == out.depth.dtype == torch.float32
    torch.testing.assert_close(out.semantic.sum(1), torch.ones(n, h // MAP_STRIDE, w // MAP_STRIDE))
    for det in out.detections:
        b = det.boxes
        assert torch.all(b[:, 2] > b[:, 0]) and torch.all(b[:, 3] > b[:, 1])
        assert torch.all(b[:, :2] >= -0.5) and torch.all(b[:, 2] <= w - 0.5) and torch.all(b[:, 3] <= h - 0.5)


def test_noise_is_fixed_by_seed_log_frame_and_camera(tiny_log):
    log = read_log(tiny_log)
    source = OracleSource(pooled_features, ALL_KNOBS)
    first = source(log.frames[1])
    again = OracleSource(pooled_features, ALL_KNOBS)(log.frames[1])
    assert torch.equal(first.depth, again.depth) and torch.equal(first.semantic, again.semantic)
    for a, b in zip(first.detections, again.detections):
        assert torch.equal(a.boxes, b.boxes) and torch.equal(a.classes, b.classes)

    source.knobs = replace(ALL_KNOBS, seed=8)
    other_seed = source(log.frames[1])
    assert not torch.equal(first.depth, other_seed.depth)
    assert not torch.equal(first.detections[0].boxes, other_seed.detections[0].boxes)
    source.knobs = ALL_KNOBS
    other_frame = source(log.frames[2])
    assert not torch.equal(first.depth, other_frame.depth)
    assert not torch.equal(first.depth[0], first.depth[1])  # the two cameras (same true depth) differ


# --- each knob on its own -------------------------------------------------------------------------


def test_box_jitter_moves_boxes_and_nothing_else():
    truth = synthetic_truth(m=400, min_side=20.0)
    out = degrade_camera(truth, SIZE, OracleKnobs(box_jitter_px=2.0), KEY)
    assert_valid(out)
    for name in ("classes", "scores", "track_ids", "semantic", "depth"):
        np.testing.assert_array_equal(getattr(out, name), getattr(truth, name), err_msg=name)
    offset = out.boxes - truth.boxes
    assert np.all(offset != 0)
    assert offset.mean() == pytest.approx(0.0, abs=0.15) and offset.std() == pytest.approx(2.0, rel=0.1)


def test_box_jitter_keeps_boxes_valid_at_image_edges():
    h, w = SIZE
    truth = synthetic_truth(m=6)
    truth.boxes = np.array(
        [[-0.5, -0.5, 0.5, 0.5], [w - 1.5, h - 1.5, w - 0.5, h - 0.5], [100.5, 50.5, 101.5, 51.5]] * 2, np.float32
    )
    assert_valid(degrade_camera(truth, SIZE, OracleKnobs(box_jitter_px=50.0), KEY))


def test_miss_rate_drops_about_that_fraction_and_nothing_else():
    truth = synthetic_truth(m=2000)
    out = degrade_camera(truth, SIZE, OracleKnobs(miss_rate=0.3), KEY)
    assert len(out.boxes) / len(truth.boxes) == pytest.approx(0.7, abs=0.04)
    kept = np.isin(truth.track_ids, out.track_ids)
    np.testing.assert_array_equal(out.boxes, truth.boxes[kept])  # the survivors are untouched, in order
    np.testing.assert_array_equal(out.classes, truth.classes[kept])
    np.testing.assert_array_equal(out.semantic, truth.semantic)
    np.testing.assert_array_equal(out.depth, truth.depth)
    assert len(degrade_camera(truth, SIZE, OracleKnobs(miss_rate=1.0), KEY).boxes) == 0


def test_raising_miss_rate_drops_more_of_the_same_boxes():
    truth = synthetic_truth(m=200)
    low = degrade_camera(truth, SIZE, OracleKnobs(miss_rate=0.2), KEY)
    high = degrade_camera(truth, SIZE, OracleKnobs(miss_rate=0.5), KEY)
    assert set(high.track_ids) < set(low.track_ids)


def test_false_rate_adds_plausible_boxes_and_keeps_the_true_ones():
    truth = synthetic_truth(m=10)
    counts = []
    for i in range(400):
        out = degrade_camera(truth, SIZE, OracleKnobs(false_rate=3.0), noise_key(0, "synthetic", i, "CAM_FRONT"))
        assert_valid(out)
        m = len(truth.boxes)
        assert_same_detections(
            CameraPriors(out.boxes[:m], out.classes[:m], out.scores[:m], out.track_ids[:m], None, None), truth
        )
        assert np.all(out.track_ids[m:] == 0)
        np.testing.assert_array_equal(out.scores[m:], 1.0)  # scored like true boxes
        np.testing.assert_array_equal(out.semantic, truth.semantic)
        np.testing.assert_array_equal(out.depth, truth.depth)
        counts.append(len(out.boxes) - m)
    assert np.mean(counts) == pytest.approx(3.0, abs=0.35)
    assert np.var(counts) == pytest.approx(3.0, rel=0.3)  # Poisson: variance = mean


def test_raising_false_rate_adds_to_the_same_false_boxes():
    truth = synthetic_truth(m=3)
    low = degrade_camera(truth, SIZE, OracleKnobs(false_rate=2.0), KEY)
    high = degrade_camera(truth, SIZE, OracleKnobs(false_rate=8.0), KEY)
    assert len(high.boxes) > len(low.boxes)
    np.testing.assert_array_equal(high.boxes[: len(low.boxes)], low.boxes)


def test_depth_noise_is_relative_and_changes_depth_only():
    truth = synthetic_truth()
    out = degrade_camera(truth, SIZE, OracleKnobs(depth_noise=0.1), KEY)
    assert_same_detections(out, truth)
    np.testing.assert_array_equal(out.semantic, truth.semantic)
    assert 0 <= out.depth.min() and out.depth.max() <= 1 and out.depth.dtype == np.float32
    mid = (truth.depth > 0.1) & (truth.depth < 0.5)  # far from the clip at 1
    relative = out.depth[mid] / truth.depth[mid] - 1.0
    assert relative.mean() == pytest.approx(0.0, abs=0.01) and relative.std() == pytest.approx(0.1, rel=0.05)


def test_semantic_blur_changes_semantic_only_and_keeps_probabilities():
    truth = synthetic_truth()
    out = degrade_camera(truth, SIZE, OracleKnobs(semantic_blur=2.0), KEY)
    assert_same_detections(out, truth)
    np.testing.assert_array_equal(out.depth, truth.depth)
    assert out.semantic.shape == truth.semantic.shape and out.semantic.dtype == np.float32
    np.testing.assert_allclose(out.semantic.sum(axis=0), 1.0, atol=1e-6)
    assert out.semantic.min() >= 0
    assert np.abs(out.semantic - truth.semantic).max() > 0.2  # box edges soften
    # Blurring softens: fewer cells are certain of their class.
    assert (out.semantic.max(0) > 0.99).sum() < (truth.semantic.max(0) > 0.99).sum()


def test_box_noise_is_keyed_by_track_so_filtering_does_not_reroll_it():
    truth = synthetic_truth(m=20)
    knobs = OracleKnobs(box_jitter_px=3.0, miss_rate=0.3)
    full = degrade_camera(truth, SIZE, knobs, KEY)
    odd = np.arange(20) % 2 == 1
    subset = CameraPriors(
        truth.boxes[odd], truth.classes[odd], truth.scores[odd], truth.track_ids[odd], truth.semantic, truth.depth
    )
    part = degrade_camera(subset, SIZE, knobs, KEY)
    in_subset = np.isin(full.track_ids, subset.track_ids)
    np.testing.assert_array_equal(part.track_ids, full.track_ids[in_subset])
    np.testing.assert_array_equal(part.boxes, full.boxes[in_subset])


def test_degrade_leaves_its_input_alone():
    truth = synthetic_truth()
    before = {k: np.copy(v) for k, v in vars(truth).items()}
    degrade_camera(truth, SIZE, ALL_KNOBS, KEY)
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(truth, k), v, err_msg=k)


@pytest.mark.parametrize(
    "bad",
    [{"miss_rate": 1.5}, {"miss_rate": -0.1}, {"box_jitter_px": -1.0}, {"depth_noise": float("nan")}, {"seed": -1}],
)
def test_bad_knobs_are_user_errors(bad):
    with pytest.raises(UserError, match=next(iter(bad))):
        OracleKnobs(**bad)
