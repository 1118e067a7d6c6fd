"""The single-camera baseline (the paper's Table 3): per-camera targets, their decoding back into
ego-frame boxes, the merging of cameras, and a head that learns."""

from __future__ import annotations

import numpy as np
import torch

from model.detector.interface import camera_tensors
from model.detector.metrics3d import bev_iou
from model.detector.single_camera import (
    SingleCameraConfig,
    SingleCameraDetector,
    camera_targets,
    decode_cameras,
    merge_cameras,
    single_camera_loss,
)
from model.detector.trace import FROM_PIXEL
from model.priors.interface import Detections2D, PriorOutputs
from tests.conftest import tiny_rig

CONFIG = SingleCameraConfig(feature_channels=8, head_channels=16, per_camera=10)
# x, y, z, l, w, h, yaw: a car ahead, a person ahead-left, a car behind (ego frame)
BOXES = np.array([[12.0, 1.0, 0.8, 4.5, 1.9, 1.6, 0.3], [8.0, -2.5, 0.9, 0.6, 0.6, 1.7, -1.2],
                  [-10.0, 0.5, 0.8, 4.2, 1.8, 1.5, 2.9]])  # fmt: skip
CLASSES = np.array([0, 1, 0])


def _perfect_maps(rig, boxes, classes):
    """The head's ideal outputs: logit +10 at each target peak, -10 elsewhere, the target regression."""
    targets = [camera_targets(boxes, classes, cam, CONFIG) for cam in rig.cameras]
    heat = torch.stack([t["heatmap"] for t in targets])
    return {
        "heatmap": torch.where(heat == 1, 10.0, -10.0),
        "regression": torch.stack([t["regression"] for t in targets]),
    }, targets


def test_perfect_head_outputs_decode_to_the_ground_truth_boxes():
    rig = tiny_rig(128, 96)
    maps, targets = _perfect_maps(rig, BOXES, CLASSES)
    assert [int(t["mask"].sum()) for t in targets] == [2, 1]  # two objects ahead, one behind
    found = decode_cameras(maps, camera_tensors(rig), (96, 128), CONFIG)
    confident = found["scores"] > 0.5
    boxes, classes = found["boxes"][confident].numpy(), found["classes"][confident].numpy()
    assert len(boxes) == 3
    for box, cls in zip(BOXES, CLASSES):
        j = int(np.argmin(np.linalg.norm(boxes[:, :3] - box[:3], axis=1)))
        assert classes[j] == cls
        assert np.allclose(boxes[j, :6], box[:6], atol=1e-3)  # centre through pixel and depth, sizes
        assert abs(np.cos(boxes[j, 6] - box[6]) - 1) < 1e-5  # the yaw, through the ray's azimuth
    cams = found["cameras"][confident].numpy()
    assert sorted(cams.tolist()) == [0, 0, 1]


def test_merging_keeps_one_box_of_an_object_two_cameras_see():
    boxes = torch.tensor(
        np.stack(
            [BOXES[0], BOXES[0] + [0.2, 0.1, 0, 0, 0, 0, 0.05], BOXES[1], BOXES[0] + np.array([0.2, 0, 0, 0, 0, 0, 0])]
        )
    )
    scores = torch.tensor([0.6, 0.9, 0.8, 0.7])
    classes = torch.tensor([0, 0, 1, 1])  # the last overlaps the first car but is of another class
    keep = merge_cameras(boxes, scores, classes, iou=0.2)
    assert keep.tolist() == [1, 2, 3]
    assert bev_iou(boxes[[1]].numpy(), boxes[[0]].numpy())[0, 0] > 0.2


def test_the_detector_names_the_camera_and_pixel_of_each_box():
    rig = tiny_rig(128, 96)
    model = SingleCameraDetector(CONFIG)
    maps, _ = _perfect_maps(rig, BOXES, CLASSES)
    model.forward = lambda features: maps  # the decoding path, on known outputs
    priors = PriorOutputs(
        features=[torch.zeros(2, 8, 12, 16)], detections=[Detections2D.empty()] * 2,
        semantic=torch.zeros(2, 3, 24, 32), depth=torch.zeros(2, 1, 24, 32), image_size=(96, 128),
    )  # fmt: skip
    outputs, trace = model.forward_frame(priors, camera_tensors(rig), trace=True)
    shown = torch.sigmoid(outputs[0]["logits"]).max(1).values > 0.5
    assert int(shown.sum()) == 3 and (trace.origins.kind == FROM_PIXEL).all()
    cam, pixel = trace.origins.camera[shown], trace.origins.pixel[shown]
    for c, (u, v), box in zip(cam.tolist(), pixel.tolist(), outputs[0]["boxes"][shown].numpy()):
        camera = rig.cameras[c]
        p = np.linalg.inv(camera.T_ego_cam) @ np.append(box[:3], 1.0)
        assert np.allclose((camera.K @ p[:3])[:2] / p[2], [u, v], atol=1e-3)  # the box's centre projects there


def test_the_head_fits_one_frame():
    torch.manual_seed(0)
    rig = tiny_rig(128, 96)
    model = SingleCameraDetector(CONFIG)
    features = [torch.randn(2, 8, 96 // s, 128 // s) for s in (8, 16, 32)]
    targets = [camera_targets(BOXES, CLASSES, cam, CONFIG) for cam in rig.cameras]
    stacked = {k: torch.stack([t[k] for t in targets]) for k in targets[0]}
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = None
    for _ in range(150):
        terms = single_camera_loss(model(features), stacked)
        optimizer.zero_grad()
        terms["total"].backward()
        optimizer.step()
        first = first if first is not None else float(terms["total"].detach())
    assert float(terms["total"].detach()) < 0.2 * first


def test_train_and_eval_a_single_camera_baseline_from_the_command_line(tmp_path, tiny_log):
    import json

    from inspector.cli import main
    from model.detector.loading import load_detector
    from tests.conftest import write_small_zoo

    zoo = write_small_zoo(tmp_path / "zoo", ())
    common = ["--logs", str(tiny_log), "--backbone", str(zoo / "backbone"), "--cache", str(tmp_path / "cache")]
    out = tmp_path / "run"
    assert (
        main(["train", "--model", "single-camera", *common, "--out", str(out), "--epochs", "2", "--batch-size", "2"])
        == 0
    )
    model, doc = load_detector(out / "detector")
    assert isinstance(model, SingleCameraDetector) and model.variant == "single-camera"
    assert model.config.feature_channels == 16 and doc["history"]["loss"]  # the small backbone's width
    figures = tmp_path / "figures.json"
    assert main(["eval", "--checkpoint", str(out / "detector"), *common, "--json", str(figures)]) == 0
    assert set(json.loads(figures.read_text())["ap_bev_iou_0.1"]) == {"vehicle", "human"}
    assert main(["train", "--model", "single-camera", "--priors", "feat", *common, "--out", str(out)]) == 2


def test_the_inspector_shows_the_baseline_as_one_more_variant_with_each_boxs_pixel(tmp_path, tiny_log):
    from inspector.markup import literal
    from inspector.panels import query_text
    from model.checkpoint import save_checkpoint
    from model.data.log import read_log
    from model.detector.inspection import Inspection
    from model.detector.single_camera import SINGLE_CAMERA_KIND
    from model.detector.variants import label
    from model.detector.zoo import detector_path
    from tests.conftest import write_small_zoo

    zoo = write_small_zoo(tmp_path / "zoo", ("none",))
    config = SingleCameraConfig(feature_channels=16, head_channels=16, per_camera=10)
    save_checkpoint(
        detector_path(zoo, "single-camera"), SINGLE_CAMERA_KIND, config, SingleCameraDetector(config).state_dict()
    )
    inspection = Inspection(zoo / "backbone", zoo)
    assert inspection.variants == ["none", "single-camera"] and label("single-camera") == "single-camera baseline"
    frame = read_log(tiny_log).frames[0]
    result = inspection.run(frame, "single-camera", full=True)
    assert len(result.trace.origins) > 0 and (result.trace.origins.kind == FROM_PIXEL).all()
    q = 0
    cam = int(result.trace.origins.camera[q])
    layer = result.trace.layers[0]
    assert bool(layer.valid[cam, q]) and int(layer.valid[:, q].sum()) == 1  # marked in its own camera only
    text = query_text(result, frame, q, 0)
    u, v = result.trace.origins.pixel[q].tolist()
    assert f"pixel ({u:.0f}, {v:.0f}) of {literal(frame.rig.camera_names[cam])}" in text  # the name as text
