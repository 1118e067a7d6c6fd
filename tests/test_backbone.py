"""The multi-task backbone: shapes, checkpoints that round-trip or fail in one line, training."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from inspector.cli import main
from model.checkpoint import CheckpointError, checkpoint_paths, save_checkpoint
from model.data.log import open_logs
from model.priors.backbone import MultiTaskBackbone, for_inference
from model.priors.interface import FEATURE_STRIDES, MAP_STRIDE
from model.priors.losses import backbone_loss
from model.priors.sources import backbone_priors
from model.priors.training import BACKBONE_KIND, BackboneFrames, TrainConfig, load_backbone, train_backbone
from tests.conftest import SMALL


def test_backbone_outputs_have_the_documented_shapes():
    model = MultiTaskBackbone(SMALL).eval()
    out = model(torch.rand(2, 3, 64, 96))
    assert [tuple(f.shape) for f in out["features"]] == [(2, 16, 64 // s, 96 // s) for s in FEATURE_STRIDES]
    h, w = 64 // MAP_STRIDE, 96 // MAP_STRIDE
    assert out["heatmap"].shape == (2, 2, h, w) and out["semantic"].shape == (2, 3, h, w)
    assert out["size"].shape == out["offset"].shape == (2, 2, h, w) and out["depth"].shape == (2, 1, h, w)
    priors = backbone_priors(model, torch.randint(0, 255, (2, 3, 64, 96), dtype=torch.uint8))
    assert torch.allclose(priors.semantic.sum(1), torch.ones(2, h, w), atol=1e-5)
    assert priors.depth.min() >= 0 and priors.depth.max() <= 1 and len(priors.detections) == 2


def test_the_backbone_normalises_in_place_only_tensors_it_made():
    torch.manual_seed(0)
    model = MultiTaskBackbone(SMALL).eval()
    as_bytes = torch.randint(0, 255, (2, 3, 64, 96), dtype=torch.uint8)
    images = as_bytes.float() / 255.0
    kept_bytes, kept_images = as_bytes.clone(), images.clone()
    from_bytes, from_floats = backbone_priors(model, as_bytes), backbone_priors(model, images)
    with torch.no_grad():
        model(images)
    assert torch.equal(as_bytes, kept_bytes) and torch.equal(images, kept_images)  # the caller's, untouched
    for a, b in zip(from_bytes.features + [from_bytes.depth], from_floats.features + [from_floats.depth]):
        assert torch.equal(a, b)


def test_the_inference_copy_folds_the_batch_norms_and_answers_as_the_trained_model():
    torch.manual_seed(0)
    model = MultiTaskBackbone(SMALL)
    for m in model.modules():  # statistics other than the initial ones, so that folding matters
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
    model.eval()
    fast = for_inference(model)
    assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules()) > 0
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fast.modules())
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())  # the original is untouched
    images = torch.randint(0, 255, (2, 3, 64, 96), dtype=torch.uint8)
    a, b = backbone_priors(model, images), backbone_priors(fast, images)
    for x, y in zip(a.features + [a.semantic, a.depth], b.features + [b.semantic, b.depth]):
        assert y.is_contiguous() and torch.allclose(x, y, atol=1e-4)
    assert [len(d) for d in a.detections] == [len(d) for d in b.detections]


def test_checkpoint_saved_and_loaded_gives_identical_outputs(tmp_path):
    torch.manual_seed(0)
    model = MultiTaskBackbone(SMALL).eval()
    save_checkpoint(tmp_path / "bb", BACKBONE_KIND, SMALL, model.state_dict(), {"note": "test"})
    loaded, doc = load_backbone(tmp_path / "bb.safetensors")
    x = torch.rand(1, 3, 64, 96)
    a, b = model(x), loaded(x)
    for key in ("heatmap", "size", "offset", "semantic", "depth"):
        assert torch.equal(a[key], b[key])
    assert doc["history"] == {"note": "test"} and doc["config"]["widths"] == list(SMALL.widths)


def _one_line_error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("priorlens: error: ") and "Traceback" not in err
    return err


def test_checkpoint_whose_config_disagrees_with_the_code_fails_in_one_line(tmp_path, capsys):
    model = MultiTaskBackbone(SMALL)
    save_checkpoint(tmp_path / "bb", BACKBONE_KIND, SMALL, model.state_dict())
    meta = checkpoint_paths(tmp_path / "bb")[1]
    doc = json.loads(meta.read_text())
    doc["config"]["dropout"] = 0.1  # a field this code does not know
    meta.write_text(json.dumps(doc))
    err = _one_line_error(capsys, ["eval-backbone", "--checkpoint", str(tmp_path / "bb"), "--logs", "x"])
    assert "config" in err and "dropout" in err
    with pytest.raises(CheckpointError, match="unknown fields"):
        load_backbone(tmp_path / "bb")
    # A config that parses but describes another network: the weights do not fit it.
    doc["config"].pop("dropout")
    doc["config"]["fpn_channels"] = 32
    meta.write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match="shape"):
        load_backbone(tmp_path / "bb")


def test_file_that_is_not_safetensors_fails_in_one_line(tmp_path, capsys):
    model = MultiTaskBackbone(SMALL)
    save_checkpoint(tmp_path / "bb", BACKBONE_KIND, SMALL, model.state_dict())
    weights = checkpoint_paths(tmp_path / "bb")[0]
    weights.write_bytes(b"\x80\x04not a safetensors file, perhaps a pickle")
    err = _one_line_error(capsys, ["eval-backbone", "--checkpoint", str(weights), "--logs", "x"])
    assert "not a safetensors file" in err and str(weights) in err
    weights.unlink()
    err = _one_line_error(capsys, ["eval-backbone", "--checkpoint", str(weights), "--logs", "x"])
    assert "missing" in err


def test_a_few_training_steps_lower_the_loss(tiny_log):
    logs = open_logs([str(tiny_log)])
    data = BackboneFrames(logs, TrainConfig())
    batch = data[0]
    images = batch.pop("images").float() / 255.0
    torch.manual_seed(0)
    model = MultiTaskBackbone(SMALL)
    optimizer = torch.optim.AdamW(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(15):
        loss = backbone_loss(model(images), batch, TrainConfig().loss_weights)["total"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert np.mean(losses[-3:]) < 0.7 * np.mean(losses[:3])


def test_training_resumes_from_its_last_state(tiny_log, tmp_path):
    logs = open_logs([str(tiny_log)])
    config = TrainConfig(epochs=2, warmup_steps=1, checkpoint_every=1)
    first = train_backbone(logs, tmp_path / "run", SMALL, config, progress=False)
    resumed = train_backbone(logs, tmp_path / "run", SMALL, config, progress=False)  # nothing left to do
    a, doc_a = load_backbone(first)
    b, doc_b = load_backbone(resumed)
    for k, v in a.state_dict().items():
        assert torch.equal(v, b.state_dict()[k])
    # The resumed run adds no steps, and about no time, to what the first one trained.
    seconds = doc_a["history"]["seconds"]
    assert seconds > 0 and seconds <= doc_b["history"]["seconds"] < seconds + 5
    assert len(doc_b["history"]["machines"]) == 1
    other = TrainConfig(epochs=3, warmup_steps=1, checkpoint_every=1)
    with pytest.raises(Exception, match="another configuration"):
        train_backbone(logs, tmp_path / "run", SMALL, other, progress=False)
