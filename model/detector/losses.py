"""The set loss of DETR3D (paper, Sec. III): Hungarian matching, sigmoid focal classification, L1 box.

Each decoder layer is matched and supervised on its own (deep supervision) and the layers' losses
are summed.
"""

from __future__ import annotations

import torch
from torch import nn

from model.detector.box_coding import CODE_SIZE, decode_boxes, encode_boxes
from model.detector.matcher import HungarianMatcher


def sigmoid_focal_loss(logits: torch.Tensor, targets: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0):
    """Element-wise focal loss (Lin et al., RetinaNet) of sigmoid ``logits`` against 0/1 ``targets``
    of the same shape; returns that shape, unreduced."""
    prob = logits.sigmoid()
    ce = nn.functional.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = prob * targets + (1 - prob) * (1 - targets)  # probability given to the right answer
    alpha_t = alpha * targets + (1 - alpha) * (1 - targets)
    return alpha_t * (1 - p_t).pow(gamma) * ce


class SetCriterion(nn.Module):
    """Hungarian-matched set loss over all decoder layers.

    Per layer: ``weight_class * focal / N`` over every query and class (an unmatched query's target
    is all zeros; there is no background class) and ``weight_box * sum |code - encode(target)| *
    code_weights / N`` over the matched pairs, where N is the number of target boxes in the batch,
    at least 1.

    ``spare_radius`` (metres per class, or None): an unmatched query whose box centre lies within
    ``spare_radius[c]`` (BEV) of a target of class c takes no class-c loss. The duplicate
    suppression after the decoder removes such a query anyway, so the loss need not push it down;
    pushing it down is what makes the decoder score every one of several queries that converge on
    one object lower (``model.detector.diagnosis``'s crowding). ``spare_around``: ``target``
    measures that radius from the target's centre; ``match`` from the box centre of the query
    matched to the target, which is where the suppression measures it from (two queries within
    the radius of a target can lie twice the radius apart, and both survive it).
    """

    def __init__(
        self,
        num_classes: int = 2,
        matcher: HungarianMatcher | None = None,
        weight_class: float = 2.0,
        weight_box: float = 0.25,
        code_weights: tuple[float, ...] = (1.0,) * CODE_SIZE,
        alpha: float = 0.25,
        gamma: float = 2.0,
        spare_radius: tuple[float, ...] | None = None,
        spare_around: str = "target",
    ):
        super().__init__()
        if spare_radius is not None and (len(spare_radius) != num_classes or min(spare_radius) < 0):
            raise ValueError(f"spare_radius: expected {num_classes} radii >= 0, got {spare_radius}")
        if spare_around not in ("target", "match"):
            raise ValueError(f'spare_around: expected "target" or "match", got {spare_around!r}')
        self.spare_around = spare_around
        self.spare_radius = None if spare_radius is None else tuple(float(r) for r in spare_radius)
        if len(code_weights) != CODE_SIZE:
            raise ValueError(f"code_weights needs {CODE_SIZE} entries, got {len(code_weights)}")
        self.num_classes = num_classes
        self.matcher = HungarianMatcher() if matcher is None else matcher
        self.weight_class = weight_class
        self.weight_box = weight_box
        self.alpha = alpha
        self.gamma = gamma
        self.register_buffer("code_weights", torch.tensor(tuple(code_weights)), persistent=False)

    def layer_losses(
        self, output: dict[str, torch.Tensor], targets: list[dict[str, torch.Tensor]], num_boxes: float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Weighted (class, box) losses of one decoder layer; see :meth:`forward` for the inputs."""
        logits, code = output["logits"], output["code"]  # [B, Q, C], [B, Q, 8]
        boxes = output["boxes"] if "boxes" in output else decode_boxes(code)  # [B, Q, 7]
        if logits.shape[-1] != self.num_classes:
            raise ValueError(f"logits have {logits.shape[-1]} classes, the criterion {self.num_classes}")
        valid = output.get("valid")  # [B, Q] or None: padded query slots take no loss
        indices = self.matcher(logits.detach(), boxes.detach(), targets, valid)

        batch_idx = torch.cat([torch.full_like(pred, b) for b, (pred, _) in enumerate(indices)])  # [K]
        pred_idx = torch.cat([pred for pred, _ in indices])  # [K]
        matched_classes = torch.cat([t["classes"][tgt] for t, (_, tgt) in zip(targets, indices)])  # [K]
        matched_boxes = torch.cat([t["boxes"][tgt] for t, (_, tgt) in zip(targets, indices)])  # [K, 7]
        batch_idx, pred_idx = batch_idx.to(logits.device), pred_idx.to(logits.device)

        onehot = torch.zeros_like(logits)  # [B, Q, C]
        onehot[batch_idx, pred_idx, matched_classes.to(logits.device, torch.long)] = 1.0
        focal = sigmoid_focal_loss(logits, onehot, self.alpha, self.gamma)  # [B, Q, C]
        if self.spare_radius is not None:
            if self.spare_around == "match":  # around the matched queries' own centres
                anchors = [
                    {"boxes": boxes.detach()[b, pred], "classes": t["classes"][tgt]}
                    for b, (t, (pred, tgt)) in enumerate(zip(targets, indices))
                ]
            else:
                anchors = targets
            spared = self.spared(boxes.detach(), anchors)  # [B, Q, C]
            spared[batch_idx, pred_idx] = False  # a matched query is supervised in full
            focal = focal.masked_fill(spared, 0.0)
        if valid is not None:
            focal = focal * valid[..., None].to(focal)
        loss_class = focal.sum() / num_boxes

        target_code = encode_boxes(matched_boxes.to(code))  # [K, 8]
        l1 = (code[batch_idx, pred_idx] - target_code).abs() * self.code_weights.to(code)  # [K, 8]
        loss_box = l1.sum() / num_boxes
        return self.weight_class * loss_class, self.weight_box * loss_box

    def spared(self, boxes: torch.Tensor, targets: list[dict[str, torch.Tensor]]) -> torch.Tensor:
        """[B, Q, C] bool: query q's box centre (``boxes`` [B, Q, 7]) lies within
        ``spare_radius[c]`` of a box of class c of its frame (``targets``' boxes and classes)."""
        B, Q, _ = boxes.shape
        out = torch.zeros(B, Q, self.num_classes, dtype=torch.bool, device=boxes.device)
        radius = torch.tensor(self.spare_radius, device=boxes.device)
        for b, t in enumerate(targets):
            classes = t["classes"].to(boxes.device, torch.long)
            if not len(classes):
                continue
            centres = t["boxes"][:, :2].to(boxes)
            near = torch.cdist(boxes[b, :, :2], centres) < radius[classes]  # [Q, M]
            hits = near.to(boxes.dtype) @ nn.functional.one_hot(classes, self.num_classes).to(boxes.dtype)
            out[b] = hits > 0
        return out

    def forward(
        self, outputs: list[dict[str, torch.Tensor]], targets: list[dict[str, torch.Tensor]]
    ) -> dict[str, torch.Tensor]:
        """Losses of a batch.

        Params:
            outputs: one dict per decoder layer with
                "logits": Tensor of dim [batch_size, num_queries, num_classes], raw sigmoid logits,
                "code": Tensor of dim [batch_size, num_queries, 8], the regressed box code,
                "boxes" (optional): Tensor of dim [batch_size, num_queries, 7], matched on;
                    decode_boxes(code) when absent,
                "valid" (optional): bool Tensor of dim [batch_size, num_queries], false for the
                    padded slots of a batch (no match, no loss).
            targets: one dict per frame with "classes" [num_target_boxes] int64 and "boxes"
                [num_target_boxes, 7] (ego frame, metres, radians).

        Returns:
            "layer{i}.class" and "layer{i}.box" for every layer i, already multiplied by
            weight_class and weight_box, and "total", their sum (the scalar to backpropagate).
        """
        if not outputs:
            raise ValueError("outputs holds no decoder layer")
        num_boxes = max(float(sum(len(t["classes"]) for t in targets)), 1.0)
        losses = {}
        for i, output in enumerate(outputs):
            losses[f"layer{i}.class"], losses[f"layer{i}.box"] = self.layer_losses(output, targets, num_boxes)
        losses["total"] = sum(losses.values())
        return losses
