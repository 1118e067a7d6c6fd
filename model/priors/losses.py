"""Losses of the backbone's three heads."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def centernet_focal_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss over heat maps ``[B, C, h, w]``.

    Cells where the Gaussian target is 1 are positives, weighted by ``(1 - p)^2``; every other cell
    is a negative weighted by ``p^2 (1 - target)^4``, so cells near a centre are penalised less.
    Normalised by the number of positives (at least 1).
    """
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target.eq(1).float()
    pos_loss = -(torch.log(p) * (1 - p) ** 2 * pos).sum()
    neg_loss = -(torch.log(1 - p) * p**2 * (1 - target) ** 4 * (1 - pos)).sum()
    return (pos_loss + neg_loss) / pos.sum().clamp(min=1.0)


def masked_l1(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean L1 of ``[B, K, h, w]`` predictions at the cells where ``mask`` ``[B, h, w]`` is 1."""
    m = mask.unsqueeze(1).expand_as(pred)
    return (torch.abs(pred - target) * m).sum() / m.sum().clamp(min=1.0)


def soft_cross_entropy(logits: torch.Tensor, target: torch.Tensor, class_weights: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of ``[B, C, h, w]`` logits against soft targets (cell fractions per class),
    with per-class weights ``[C]`` that lift the small classes."""
    log_p = F.log_softmax(logits, dim=1)
    w = class_weights.view(1, -1, 1, 1)
    return -(target * log_p * w).sum(1).mean()


def backbone_loss(out: dict, targets: dict, weights: dict[str, float]) -> dict[str, torch.Tensor]:
    """All head losses and their weighted sum ``total``. ``targets``: ``heatmap`` [B, C, h, w],
    ``size`` [B, 2, h, w] pixels, ``offset`` [B, 2, h, w], ``mask`` [B, h, w], ``semantic``
    [B, 3, h, w] soft, ``depth`` [B, 1, h, w] in [0, 1]."""
    log_size = torch.log(targets["size"].clamp(min=1.0))
    losses = {
        "heatmap": centernet_focal_loss(out["heatmap"], targets["heatmap"]),
        "size": masked_l1(out["size"], log_size, targets["mask"]),
        "offset": masked_l1(out["offset"], targets["offset"], targets["mask"]),
        "semantic": soft_cross_entropy(
            out["semantic"], targets["semantic"], torch.tensor(weights["semantic_class_weights"])
        ),
        "depth": F.l1_loss(torch.sigmoid(out["depth"]), targets["depth"]),
    }
    losses["total"] = sum(weights[k] * v for k, v in losses.items())
    return losses
