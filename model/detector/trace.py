"""What a detector tells about one forward pass, for the inspector to show: per decoder block a
:class:`LayerTrace`, and where each query came from (:class:`QueryOrigins`). Part of the detector
interface (:mod:`model.detector.interface`): our decoder, the single-camera baseline and the
detectors read from files all return a :class:`DecoderTrace`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

#: Where a query came from (``QueryOrigins.kind``): a learned slot, a camera ray through a 2D box,
#: a lidar point, or (a single-camera detector's box) an image pixel. A trace file's
#: ``origin_kind`` uses the same codes (docs/trace-format.md).
FROM_LEARNED, FROM_RAY, FROM_LIDAR, FROM_PIXEL = 0, 1, 2, 3


@dataclass
class QueryOrigins:
    """Provenance of each query ``[Q]``: ``kind`` (FROM_*), and for ray queries the ``camera``, the
    ``detection`` index within that camera and the ``step`` along the ray; for lidar queries the
    ``lidar_index``; for pixel queries the ``camera`` and the ``pixel`` [Q, 2] (u, v) they came
    from (None when no query has one); -1 where it does not apply."""

    kind: torch.Tensor
    camera: torch.Tensor
    detection: torch.Tensor
    step: torch.Tensor
    lidar_index: torch.Tensor
    pixel: torch.Tensor | None = None

    @staticmethod
    def learned(n: int) -> QueryOrigins:
        none = torch.full((n,), -1, dtype=torch.long)
        return QueryOrigins(
            torch.full((n,), FROM_LEARNED, dtype=torch.long), none, none.clone(), none.clone(), none.clone()
        )

    def __len__(self) -> int:
        return len(self.kind)


@dataclass
class LayerTrace:
    """One decoder block's view of the frame. ``reference`` [Q, 3] metres (ego) the block sampled
    at; ``boxes`` [Q, 7]; ``scores`` [Q, C] sigmoid class scores. On request: ``uv`` [N_cam, Q, 2]
    pixels, ``valid`` [N_cam, Q], ``weights`` [Q, N_cam, L] attention weights (after the mask)."""

    reference: torch.Tensor
    boxes: torch.Tensor
    scores: torch.Tensor
    uv: torch.Tensor | None = None
    valid: torch.Tensor | None = None
    weights: torch.Tensor | None = None


@dataclass
class DecoderTrace:
    """Everything the inspector shows about one forward pass: per layer a :class:`LayerTrace`,
    and where each query came from. ``rays_from_priors``: a ray query's ``origins.detection``
    indexes the 2D priors' detections of its camera (our decoder); false for a trace read from a
    file, whose rays number their own 2D sources."""

    layers: list[LayerTrace]
    origins: QueryOrigins
    initial_reference: torch.Tensor  # [Q, 3] metres, before the first block
    rays_from_priors: bool = True
