"""The trained backbone as a prior source: one frame's images in, :class:`PriorOutputs` out."""

from __future__ import annotations

from pathlib import Path

import torch

from model.priors.backbone import MultiTaskBackbone, for_inference
from model.priors.heatmap import decode_detections
from model.priors.interface import PriorOutputs
from model.priors.training import frame_images, load_backbone

#: Detections kept per camera, and the objectness below which they are dropped. The decoder's
#: location and query priors are built from these boxes.
MAX_DETECTIONS = 60
MIN_SCORE = 0.2


def backbone_priors(
    model: MultiTaskBackbone,
    images: torch.Tensor,
    max_detections: int = MAX_DETECTIONS,
    min_score: float = MIN_SCORE,
) -> PriorOutputs:
    """Run the backbone on ``images`` ``[N_cam, 3, H, W]`` (uint8, or float in [0, 1]) and decode its
    heads into priors: features, 2D detections, semantic probabilities and depth in [0, 1]."""
    if images.dtype == torch.uint8:
        images = images.float() / 255.0
    with torch.no_grad():
        out = model(images)
    # A model from for_inference answers in channels-last order; the priors are stored and sliced.
    out = {k: [f.contiguous() for f in v] if isinstance(v, list) else v.contiguous() for k, v in out.items()}
    size = torch.exp(out["size"])  # the head predicts log width and height in pixels
    h, w = images.shape[-2:]
    detections = decode_detections(
        out["heatmap"], size, out["offset"], k=max_detections, threshold=min_score, image_size=(h, w)
    )
    return PriorOutputs(
        features=out["features"],
        detections=detections,
        semantic=torch.softmax(out["semantic"], dim=1),
        depth=torch.sigmoid(out["depth"]),
        image_size=(h, w),
    )


class BackboneSource:
    """Prior source backed by a trained backbone checkpoint."""

    def __init__(self, checkpoint: str | Path, threads: int | None = None):
        trained, self.document = load_backbone(checkpoint)
        self.model = for_inference(trained)
        self.checkpoint = Path(checkpoint)
        if threads:
            torch.set_num_threads(threads)

    def __call__(self, frame) -> PriorOutputs:
        return backbone_priors(self.model, frame_images(frame, frame.rig.camera_names))

    def features(self, images: torch.Tensor) -> list[torch.Tensor]:
        """Only the decoder's image features (the oracle pairs them with ground-truth priors)."""
        if images.dtype == torch.uint8:
            images = images.float() / 255.0
        with torch.no_grad():
            return [f.contiguous() for f in self.model.features(images)]
