"""The feature cache: computed once, read back equal, keyed by the checkpoint."""

from __future__ import annotations

import torch

from model.checkpoint import save_checkpoint
from model.data.log import read_log
from model.priors.backbone import MultiTaskBackbone
from model.priors.cache import FeatureCache
from model.priors.sources import BackboneSource
from model.priors.training import BACKBONE_KIND
from tests.conftest import SMALL


def _source(tmp_path, seed: int) -> BackboneSource:
    torch.manual_seed(seed)
    save_checkpoint(tmp_path / f"bb{seed}", BACKBONE_KIND, SMALL, MultiTaskBackbone(SMALL).state_dict())
    return BackboneSource(tmp_path / f"bb{seed}")


def test_cache_reads_back_what_the_backbone_computed(tiny_log, tmp_path):
    log = read_log(tiny_log)
    source = _source(tmp_path, 0)
    cache = FeatureCache(tmp_path / "cache", source)
    assert cache.build([log], progress=False) == len(log)
    assert cache.build([log], progress=False) == 0  # everything is cached now
    direct, cached = source(log.frames[1]), cache(log.frames[1])
    for a, b in zip(direct.features, cached.features):
        assert a.shape == b.shape and torch.allclose(a, b, atol=2e-3, rtol=1e-3)  # float16
    assert torch.allclose(direct.semantic, cached.semantic, atol=1e-3)
    for a, b in zip(direct.detections, cached.detections):
        assert torch.equal(a.boxes, b.boxes) and torch.equal(a.classes, b.classes)
    assert cached.image_size == direct.image_size


def test_a_new_checkpoint_gets_a_new_cache_and_damage_is_recomputed(tiny_log, tmp_path):
    log = read_log(tiny_log)
    first = FeatureCache(tmp_path / "cache", _source(tmp_path, 0))
    second = FeatureCache(tmp_path / "cache", _source(tmp_path, 1))
    assert first.folder != second.folder
    first.build([log], progress=False)
    assert second.build([log], progress=False) == len(log)
    path = second.path(log.frames[0])
    path.write_bytes(b"damaged")
    assert second(log.frames[0]).semantic.shape[0] == 2  # recomputed, not an error
    assert second.prune() == [first.folder] and not first.folder.exists()


def test_the_cache_command_fills_the_cache_once(tiny_log, tmp_path, capsys):
    from inspector.cli import main

    _source(tmp_path, 0)
    args = ["cache", "--logs", str(tiny_log), "--backbone", str(tmp_path / "bb0"), "--cache", str(tmp_path / "c")]
    assert main(args) == 0
    assert f"{len(read_log(tiny_log))} frames computed" in capsys.readouterr().out
    assert main(args) == 0
    assert ": 0 frames computed" in capsys.readouterr().out


def test_a_bfloat16_backbone_gives_float32_priors_near_float32_ones_in_a_cache_of_their_own(tiny_log, tmp_path):
    log = read_log(tiny_log)
    _source(tmp_path, 0)
    exact = BackboneSource(tmp_path / "bb0")
    rounded = BackboneSource(tmp_path / "bb0", precision="bfloat16")
    assert (exact.precision, rounded.precision) == ("float32", "bfloat16")
    a, b = exact(log.frames[0]), rounded(log.frames[0])
    for fa, fb in zip(a.features, b.features):
        assert fb.dtype == torch.float32 and fa.shape == fb.shape and fb.is_contiguous()
        assert not torch.equal(fa, fb)  # the CNN did run in bfloat16 ...
        assert (fa - fb).abs().max() <= 0.05 * fa.abs().max() + 1e-3  # ... and its rounding stays small
    assert b.depth.dtype == b.semantic.dtype == torch.float32
    assert torch.allclose(b.semantic.sum(1), torch.ones_like(b.semantic[:, 0]), atol=1e-5)
    first, second = FeatureCache(tmp_path / "c", exact), FeatureCache(tmp_path / "c", rounded)
    assert first.folder != second.folder  # never read back as the other's
    assert first.folder == FeatureCache(tmp_path / "c", BackboneSource(tmp_path / "bb0")).folder


def test_the_backbone_precision_resolves_auto_and_refuses_others_by_the_flag(tmp_path):
    import pytest

    from model.errors import UserError
    from model.priors.sources import bfloat16_pays, resolve_precision

    assert resolve_precision("auto") == ("bfloat16" if bfloat16_pays() else "float32")
    assert resolve_precision("float32") == "float32"
    with pytest.raises(UserError, match=r"^--backbone-precision: expected one of auto, float32, bfloat16, got 'half'$"):
        resolve_precision("half")
