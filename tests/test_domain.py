"""What a checkpoint was trained on (``history.trained_on``), the one-line warning for a log of
another rig, and the size the backbone sees such a log's cameras at."""

from __future__ import annotations

import numpy as np
import torch

from model.data.domain import backbone_input_size, out_of_domain, rig_record
from model.data.log import read_log
from model.detector.loading import load_detector
from model.detector.training import DetectorTrainConfig, train_detector
from model.detector.zoo import SAMPLE_LOGS, SHIPPED
from model.priors.interface import Detections2D, PriorOutputs
from model.priors.oracle import OracleSource
from model.priors.sources import BackboneSource, at_image_size
from tests.support import stand_in_features, tiny_detector_config

SYNTHETIC, REAL = (read_log(p) for p in (SAMPLE_LOGS[0], SAMPLE_LOGS[-1]))


def test_a_training_run_records_the_rig_and_data_it_was_trained_on(tiny_log, tmp_path):
    log = read_log(tiny_log)
    path, _ = train_detector(
        [log], OracleSource(stand_in_features), tmp_path / "run", tiny_detector_config("feat,loc"),
        DetectorTrainConfig(epochs=1), progress=False,
    )  # fmt: skip
    record = load_detector(path)[1]["history"]["trained_on"]
    fx = sorted(float(c.K[0, 0]) for c in log.rig.cameras)
    assert record == {
        "sources": ["test"], "logs": 1, "frames": len(log), "cameras": 2, "image_sizes": [[64, 48]],
        "fx_px": [round(fx[0], 2), round(fx[-1], 2)], "fx_median_px": round(float(np.median(fx)), 2),
    }  # fmt: skip


def test_the_shipped_models_say_the_real_keyframe_is_out_of_their_domain_and_the_test_preset_is_not():
    source = BackboneSource(SHIPPED / "backbone")
    record = source.trained_on
    assert record["sources"] == ["synthetic"] and record["frames"] == 1600 and record["image_sizes"] == [[384, 224]]
    assert out_of_domain(record, "backbone", SYNTHETIC) is None
    line = out_of_domain(record, "backbone", REAL)
    assert "\n" not in line and line.startswith("Out of domain: the backbone was trained on synthetic logs of 384x224")
    assert "this mmdet3d log has 1600x900 cameras" in line and "(other data, image size, focal lengths)" in line
    decoder = load_detector(SHIPPED / "detector-feat-loc-query")[1]["history"]["trained_on"]
    assert decoder == record  # the decoders were trained on the same logs
    assert out_of_domain(None, "backbone", REAL) is None  # a checkpoint that does not say: nothing said


def test_one_difference_is_named_alone():
    record = rig_record([SYNTHETIC])
    other = {**record, "sources": ["nuscenes"]}
    assert out_of_domain(other, "decoder", SYNTHETIC).endswith("(other data). Read its priors and boxes with care.")
    narrow = {**record, "fx_px": [1000.0, 1100.0]}
    assert "(other focal lengths)" in out_of_domain(narrow, "decoder", SYNTHETIC)
    resized = {**record, "image_sizes": [[1600, 900]]}
    assert "(other image size)" in out_of_domain(resized, "decoder", SYNTHETIC)


def test_the_backbone_sees_a_real_camera_at_its_training_focal_length():
    record = rig_record([SYNTHETIC])
    assert backbone_input_size(record, SYNTHETIC.rig) is None  # its own size: as it is
    h, w = backbone_input_size(record, REAL.rig)
    fx = np.median([c.K[0, 0] for c in REAL.rig.cameras])
    assert h % 32 == 0 and w % 32 == 0 and abs(w / 1600 - record["fx_median_px"] / fx) < 32 / 1600
    assert (h, w) == (192, 352)
    assert backbone_input_size(None, REAL.rig) is None
    # A rig of lower focal lengths than the training rig's is never scaled up.
    assert backbone_input_size({**record, "fx_median_px": 5000.0}, REAL.rig) is None


def test_priors_of_scaled_images_are_given_in_the_cameras_pixels():
    det = Detections2D(torch.tensor([[10.0, 20.0, 30.0, 40.0]]), torch.tensor([0]), torch.tensor([0.9]))
    maps = torch.zeros(6, 3, 24, 44)
    priors = PriorOutputs([torch.zeros(6, 8, 24, 44)], [det] * 6, maps, maps[:, :1], (192, 352))
    out = at_image_size(priors, (900, 1600))
    assert out.image_size == (900, 1600) and out.semantic is priors.semantic
    assert torch.allclose(out.detections[0].boxes, torch.tensor([[10 * 1600 / 352, 20 * 900 / 192, 30 * 1600 / 352,
                                                                   40 * 900 / 192]]))  # fmt: skip
    scaled = BackboneSource(SHIPPED / "backbone")(REAL.frames[0])
    assert scaled.image_size == (900, 1600) and scaled.features[0].shape[-2:] == (24, 44)
    boxes = torch.cat([d.boxes for d in scaled.detections])
    assert len(boxes) and boxes[:, 2].max() <= 1600 and boxes[:, 3].max() <= 900 and boxes[:, 2].max() > 352
