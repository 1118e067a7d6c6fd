"""What-ifs: inference-time changes to the priors the decoder sees (a map blanked, a camera's 2D
boxes dropped, boxes deleted or added by hand, the oracle instead of the backbone), applied to a
copy of the source's priors."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from model.errors import UserError
from model.priors.interface import Detections2D, PriorOutputs
from model.priors.oracle import OracleKnobs


@dataclass(frozen=True)
class ManualBox:
    """A 2D detection added by hand: ``xyxy`` pixels of ``camera``, class id, objectness."""

    camera: str
    xyxy: tuple[float, float, float, float]
    class_id: int
    score: float = 1.0


@dataclass(frozen=True)
class WhatIf:
    """Inference-time changes to the priors the decoder sees (none by default).

    ``blank_semantic`` / ``blank_depth``: the map is set to zero; ``drop_camera``: that camera's
    2D boxes are removed; ``oracle``: the priors come from the ground-truth oracle with these
    knobs instead of the backbone (the image features stay the backbone's); ``deleted``: (camera,
    detection index) pairs removed from the source's boxes; ``added``: boxes added by hand.
    """

    blank_semantic: bool = False
    blank_depth: bool = False
    drop_camera: str | None = None
    oracle: OracleKnobs | None = None
    deleted: tuple[tuple[str, int], ...] = ()
    added: tuple[ManualBox, ...] = ()


def source_index(deleted: tuple[tuple[str, int], ...], camera: str, shown: int) -> int:
    """The index among the source's boxes of ``camera`` of the ``shown``-th box left after the
    ``deleted`` (camera, index) pairs were removed."""
    index = shown
    for gone in sorted({i for c, i in deleted if c == camera}):
        if gone <= index:
            index += 1
    return index


def apply_what_ifs(priors: PriorOutputs, cameras: tuple[str, ...], what: WhatIf) -> PriorOutputs:
    """A copy of ``priors`` with ``what``'s blanking, dropping, deletions and additions applied
    (``oracle`` is a choice of source, made before). Deleted indices refer to the source's boxes."""
    for name in [what.drop_camera, *(c for c, _ in what.deleted), *(b.camera for b in what.added)]:
        if name is not None and name not in cameras:
            raise UserError(f"what-if: unknown camera {name!r}; expected one of {', '.join(cameras)}")
    detections = []
    for name, det in zip(cameras, priors.detections):
        keep = torch.ones(len(det), dtype=torch.bool)
        for cam, index in what.deleted:
            if cam == name and 0 <= index < len(det):
                keep[index] = False
        if what.drop_camera == name:
            keep[:] = False
        added = [b for b in what.added if b.camera == name]
        boxes = [det.boxes[keep].float(), torch.tensor([b.xyxy for b in added], dtype=torch.float32).reshape(-1, 4)]
        classes = [det.classes[keep].long(), torch.tensor([b.class_id for b in added], dtype=torch.long)]
        scores = [det.scores[keep].float(), torch.tensor([b.score for b in added], dtype=torch.float32)]
        detections.append(Detections2D(torch.cat(boxes), torch.cat(classes), torch.cat(scores)))
    return PriorOutputs(
        features=priors.features,
        detections=detections,
        semantic=torch.zeros_like(priors.semantic) if what.blank_semantic else priors.semantic,
        depth=torch.zeros_like(priors.depth) if what.blank_depth else priors.depth,
        image_size=priors.image_size,
    )
