"""What a 2D prior source hands the 3D decoder (paper, Sec. III).

Two sources share this interface so the decoder cannot tell them apart: the trained multi-task
backbone (:mod:`model.priors.backbone`) and the ground-truth oracle with controllable degradation
(:mod:`model.priors.oracle`). For one frame, per camera, a source gives:

- image features at several strides (``FEATURE_STRIDES``), the decoder's keys and values;
- 2D detections: boxes in pixels (xyxy, pixel centres at integers), class ids and objectness;
- a semantic map: per-pixel class probabilities over ``SEMANTIC_CHANNELS`` (background, vehicle,
  human), at stride ``MAP_STRIDE``;
- a depth map: camera z-depth divided by ``max_depth`` and clipped to [0, 1], at stride
  ``MAP_STRIDE``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import torch

from model.classes import SEMANTIC_CHANNELS

#: Strides (pixels per feature cell) of the feature levels handed to the decoder.
FEATURE_STRIDES: tuple[int, ...] = (8, 16, 32)
#: Stride of the dense heads: semantic map, depth map and the 2D detection heat maps.
MAP_STRIDE = 4
#: Depth maps are z-depth / MAX_DEPTH clipped to [0, 1] (DESIGN.md).
MAX_DEPTH = 60.0
NUM_SEMANTIC = len(SEMANTIC_CHANNELS)


@dataclass
class Detections2D:
    """2D detections of one camera. ``boxes`` [M, 4] float32 pixels (x0, y0, x1, y1);
    ``classes`` [M] int64 class ids (model.classes); ``scores`` [M] float32 objectness in [0, 1]."""

    boxes: torch.Tensor
    classes: torch.Tensor
    scores: torch.Tensor

    def __len__(self) -> int:
        return len(self.boxes)

    @staticmethod
    def empty() -> Detections2D:
        return Detections2D(torch.zeros(0, 4), torch.zeros(0, dtype=torch.long), torch.zeros(0))

    def to(self, device: torch.device | str) -> Detections2D:
        return Detections2D(self.boxes.to(device), self.classes.to(device), self.scores.to(device))


@dataclass
class PriorOutputs:
    """Everything one frame's cameras offer the decoder.

    ``features``: one tensor per stride in ``FEATURE_STRIDES``, ``[N_cam, C, H / s, W / s]``
    float32; ``detections``: one :class:`Detections2D` per camera; ``semantic``:
    ``[N_cam, NUM_SEMANTIC, H / MAP_STRIDE, W / MAP_STRIDE]`` probabilities (sum 1 over channels);
    ``depth``: ``[N_cam, 1, H / MAP_STRIDE, W / MAP_STRIDE]`` in [0, 1]; ``image_size``: (H, W)
    pixels of the camera images.
    """

    features: list[torch.Tensor]
    detections: list[Detections2D]
    semantic: torch.Tensor
    depth: torch.Tensor
    image_size: tuple[int, int]

    def to(self, device: torch.device | str) -> PriorOutputs:
        """The same priors on ``device`` (a GPU for training there)."""
        return PriorOutputs(
            [f.to(device) for f in self.features],
            [d.to(device) for d in self.detections],
            self.semantic.to(device),
            self.depth.to(device),
            self.image_size,
        )


class PriorSource(Protocol):
    """Anything that turns a frame's camera images (and, for the oracle, its ground truth) into
    :class:`PriorOutputs`."""

    def __call__(self, frame) -> PriorOutputs: ...
