"""The trained backbone as a prior source: one frame's images in, :class:`PriorOutputs` out."""

from __future__ import annotations

from contextlib import nullcontext
from pathlib import Path

import torch

from model.data.domain import backbone_input_size
from model.errors import UserError
from model.priors.backbone import MultiTaskBackbone, for_inference
from model.priors.heatmap import decode_detections
from model.priors.interface import Detections2D, PriorOutputs
from model.priors.training import frame_images, load_backbone

#: Detections kept per camera, and the objectness below which they are dropped. The decoder's
#: location and query priors are built from these boxes.
MAX_DETECTIONS = 60
MIN_SCORE = 0.2
#: What ``--backbone-precision`` takes: ``float32``; ``bfloat16``, the CNN under bfloat16
#: autocast (its heads decoded in float32); ``auto``, bfloat16 where the CPU multiplies it in
#: hardware (:func:`bfloat16_pays`), float32 elsewhere.
PRECISIONS = ("auto", "float32", "bfloat16")


def bfloat16_pays() -> bool:
    """Whether this CPU has AMX tiles, on which the backbone's CNN runs 2 to 3 times faster in
    bfloat16 than in float32 (docs/performance.md). Without them it may be slower: 2.5 times, for
    a matrix product, on an AMD EPYC with AVX2 (docs/detector.md)."""
    probe = getattr(torch.cpu, "_is_amx_tile_supported", None)
    try:
        return bool(probe()) if probe is not None else False
    except RuntimeError:
        return False


def resolve_precision(precision: str) -> str:
    """``float32`` or ``bfloat16`` for one of :data:`PRECISIONS`; anything else is a one-line error
    naming the flag."""
    if precision not in PRECISIONS:
        raise UserError(f"--backbone-precision: expected one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "auto":
        return "bfloat16" if bfloat16_pays() else "float32"
    return precision


def _autocast(precision: str):
    return torch.autocast("cpu", dtype=torch.bfloat16) if precision == "bfloat16" else nullcontext()


def _stored(t: torch.Tensor) -> torch.Tensor:
    """Float32, in the default (contiguous) order: what the priors keep of a head's output (one
    copy, where ``float().contiguous()`` made two of a channels-last bfloat16 map)."""
    return t.to(torch.float32, memory_format=torch.contiguous_format)


def backbone_priors(
    model: MultiTaskBackbone,
    images: torch.Tensor,
    max_detections: int = MAX_DETECTIONS,
    min_score: float = MIN_SCORE,
    precision: str = "float32",
) -> PriorOutputs:
    """Run the backbone on ``images`` ``[N_cam, 3, H, W]`` (uint8, or float in [0, 1]) and decode its
    heads into priors: features, 2D detections, semantic probabilities and depth in [0, 1]. With
    ``precision`` ``bfloat16`` the CNN runs under bfloat16 autocast; the priors are float32 either
    way."""
    if images.dtype == torch.uint8:
        images = images.float().div_(255.0)  # a new tensor: uint8 in
    with torch.no_grad(), _autocast(precision):
        out = model(images)
    # A model from for_inference answers in channels-last order; the priors are stored and sliced.
    out = {k: [_stored(f) for f in v] if isinstance(v, list) else _stored(v) for k, v in out.items()}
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


def at_image_size(priors: PriorOutputs, image_size: tuple[int, int]) -> PriorOutputs:
    """``priors`` computed on scaled images, given for images of ``image_size`` (H, W): the 2D
    boxes scaled to its pixels; the maps keep their cells (their users read them by the ratio of
    their size to the image's)."""
    (h, w), (H, W) = priors.image_size, image_size
    scale = torch.tensor([W / w, H / h, W / w, H / h])
    detections = [Detections2D(d.boxes * scale, d.classes, d.scores) for d in priors.detections]
    return PriorOutputs(priors.features, detections, priors.semantic, priors.depth, (H, W))


class BackboneSource:
    """Prior source backed by a trained backbone checkpoint, run in ``precision`` (one of
    :data:`PRECISIONS`; ``self.precision`` is what ``auto`` resolved to)."""

    def __init__(self, checkpoint: str | Path, threads: int | None = None, precision: str = "float32"):
        self.precision = resolve_precision(precision)
        trained, self.document = load_backbone(checkpoint)
        self.model = for_inference(trained)
        self.checkpoint = Path(checkpoint)
        if threads:
            torch.set_num_threads(threads)

    @property
    def trained_on(self) -> dict | None:
        """The rig and data the backbone was trained on (:func:`model.data.domain.rig_record`),
        None for a checkpoint that does not record them."""
        return self.document.get("history", {}).get("trained_on")

    def __call__(self, frame) -> PriorOutputs:
        """The priors of ``frame``'s cameras. Images of another size than the backbone was trained
        on are scaled to the training rig's focal length first
        (:func:`model.data.domain.backbone_input_size`); the priors are given at the log's image
        size either way."""
        size = backbone_input_size(self.trained_on, frame.rig)
        images = frame_images(frame, frame.rig.camera_names, size)
        priors = backbone_priors(self.model, images, precision=self.precision)
        camera = frame.rig.cameras[0]
        return priors if size is None else at_image_size(priors, (camera.height, camera.width))

    def features(self, images: torch.Tensor) -> list[torch.Tensor]:
        """Only the decoder's image features (the oracle pairs them with ground-truth priors)."""
        if images.dtype == torch.uint8:
            images = images.float().div_(255.0)  # a new tensor: uint8 in
        with torch.no_grad(), _autocast(self.precision):
            return [_stored(f) for f in self.model.features(images)]
