"""Opening a trained detector from its checkpoint, whichever kind it is: our decoder or the
single-camera baseline (the checkpoint's ``kind`` says). Training writes these checkpoints; the
inspector, the evaluation and the report open them here, without the training loop.
"""

from __future__ import annotations

from pathlib import Path

from model.checkpoint import build_for_weights, checkpoint_paths, read_checkpoint
from model.detector.decoder import DETECTOR_KIND, DetectorConfig, PriorDETR3D
from model.detector.single_camera import SINGLE_CAMERA_KIND, SingleCameraConfig, SingleCameraDetector
from model.errors import UserError
from model.jsonio import parse_json


def load_detector(path: str | Path):
    """A trained detector in eval mode (our decoder, or the single-camera baseline, by the
    checkpoint's kind), and its checkpoint document."""
    meta = checkpoint_paths(path)[1]
    kind = _peek_kind(meta)
    if kind == SINGLE_CAMERA_KIND:
        config, tensors, doc = read_checkpoint(path, SINGLE_CAMERA_KIND, SingleCameraConfig)
        model = build_for_weights(lambda: SingleCameraDetector(config), tensors, checkpoint_paths(path)[0])
        return model.eval(), doc
    config, tensors, doc = read_checkpoint(path, DETECTOR_KIND, DetectorConfig)
    model = build_for_weights(lambda: PriorDETR3D(config), tensors, checkpoint_paths(path)[0])
    return model.eval(), doc


def _peek_kind(meta: Path) -> str | None:
    """The ``kind`` a checkpoint's JSON names, or None when it cannot tell (read_checkpoint then
    says what is wrong)."""
    try:
        doc = parse_json(meta.read_bytes(), meta)
    except (OSError, UserError):
        return None
    return doc.get("kind") if isinstance(doc, dict) else None
