"""The Hungarian matcher: a one-to-one assignment of queries to ground-truth boxes (DETR, DETR3D).

For efficiency the targets are not padded with "no object"; with Q queries and M boxes in a frame,
min(Q, M) pairs are matched and the remaining queries (or boxes) are left unmatched.
"""

from __future__ import annotations

import torch
from scipy.optimize import linear_sum_assignment
from torch import nn

from model.detector.box_coding import CODE_SIZE, encode_boxes

#: Finite stand-in for NaN / inf costs (as mmdet3d's HungarianAssigner3D): a diverged query must not
#: crash the assignment, and it should lose every contest it enters.
_NONFINITE_COST = 100.0


def focal_class_cost(logits: torch.Tensor, classes: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0):
    """Classification cost ``[Q, M]`` of assigning each query to each target (Deformable-DETR).

    logits: ``[Q, C]`` raw sigmoid logits; classes: ``[M]`` target class ids (model/classes.py).
    The cost is the focal loss of calling the target class positive minus that of calling it
    negative, so a query already confident in the class gains the most by taking the box.
    """
    prob = logits.sigmoid()  # [Q, C]
    # -log p and -log(1 - p) through logsigmoid: exact for large |logit|, where log(sigmoid) is -inf.
    neg_cost = (1 - alpha) * prob.pow(gamma) * -nn.functional.logsigmoid(-logits)  # [Q, C]
    pos_cost = alpha * (1 - prob).pow(gamma) * -nn.functional.logsigmoid(logits)  # [Q, C]
    return pos_cost[:, classes] - neg_cost[:, classes]  # [Q, M]


def box_l1_cost(pred_boxes: torch.Tensor, target_boxes: torch.Tensor, code_weights: torch.Tensor):
    """Weighted L1 distance ``[Q, M]`` between the codes of ``[Q, 7]`` and ``[M, 7]`` boxes."""
    pred = encode_boxes(pred_boxes) * code_weights  # [Q, 8]
    target = encode_boxes(target_boxes) * code_weights  # [M, 8]
    return torch.cdist(pred, target, p=1)  # [Q, M]


class HungarianMatcher(nn.Module):
    """Assigns queries to targets by minimising ``cost_class * focal + cost_box * L1(codes)``.

    code_weights: ``[8]`` weight of each code dimension (box_coding.CODE_FIELDS) in the L1 cost;
    defaults to 1 for centre x, y, z, the three log sizes and sin/cos yaw.
    """

    def __init__(
        self,
        cost_class: float = 2.0,
        cost_box: float = 0.25,
        alpha: float = 0.25,
        gamma: float = 2.0,
        code_weights: tuple[float, ...] | None = None,
    ):
        super().__init__()
        code_weights = (1.0,) * CODE_SIZE if code_weights is None else tuple(code_weights)
        if len(code_weights) != CODE_SIZE:
            raise ValueError(f"code_weights needs {CODE_SIZE} entries, got {len(code_weights)}")
        self.cost_class = cost_class
        self.cost_box = cost_box
        self.alpha = alpha
        self.gamma = gamma
        # Not persistent: a detector holding the matcher keeps its checkpoint free of constants.
        self.register_buffer("code_weights", torch.tensor(code_weights), persistent=False)

    @torch.no_grad()
    def cost_matrix(
        self, logits: torch.Tensor, boxes: torch.Tensor, classes: torch.Tensor, target_boxes: torch.Tensor
    ) -> torch.Tensor:
        """Matching cost ``[Q, M]`` of one frame.

        logits: ``[Q, C]``; boxes: ``[Q, 7]``; classes: ``[M]`` int64; target_boxes: ``[M, 7]``.
        """
        classes = classes.to(device=logits.device, dtype=torch.long)
        target_boxes = target_boxes.to(boxes)
        weights = self.code_weights.to(boxes)
        cost = self.cost_class * focal_class_cost(logits, classes, self.alpha, self.gamma)  # [Q, M]
        cost = cost + self.cost_box * box_l1_cost(boxes, target_boxes, weights)  # [Q, M]
        return torch.nan_to_num(cost, nan=_NONFINITE_COST, posinf=_NONFINITE_COST, neginf=-_NONFINITE_COST)

    @torch.no_grad()
    def forward(
        self,
        logits: torch.Tensor,
        boxes: torch.Tensor,
        targets: list[dict[str, torch.Tensor]],
        valid: torch.Tensor | None = None,
    ) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Match every frame of a batch.

        Params:
            logits: Tensor of dim [batch_size, num_queries, num_classes], raw sigmoid logits.
            boxes: Tensor of dim [batch_size, num_queries, 7], (x, y, z, l, w, h, yaw) ego frame.
            targets: one dict per frame with
                "classes": Tensor of dim [num_target_boxes] (int64 class ids),
                "boxes": Tensor of dim [num_target_boxes, 7].
            valid: optional bool Tensor of dim [batch_size, num_queries]; queries where it is
                false (padding of a batch) are never matched.

        Returns:
            One (pred_idx, target_idx) pair of int64 CPU tensors per frame, each of length
            min(num_queries, num_target_boxes), pred_idx ascending.
        """
        if len(targets) != logits.shape[0]:
            raise ValueError(f"{logits.shape[0]} frames of predictions but {len(targets)} target dicts")
        indices = []
        for b, target in enumerate(targets):
            if len(target["classes"]) == 0:
                empty = torch.empty(0, dtype=torch.int64)
                indices.append((empty, empty.clone()))
                continue
            keep = torch.arange(logits.shape[1]) if valid is None else valid[b].nonzero()[:, 0].cpu()  # [Q_b]
            cost = self.cost_matrix(logits[b, keep], boxes[b, keep], target["classes"], target["boxes"])  # [Q_b, M]
            pred_idx, target_idx = assign(cost)
            indices.append((keep[pred_idx], target_idx))
        return indices


def assign(cost: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The optimal one-to-one assignment of a cost matrix ``[Q, M]``: ``(pred_idx, target_idx)``
    int64 CPU tensors of length min(Q, M), pred_idx ascending."""
    pred_idx, target_idx = linear_sum_assignment(cost.cpu().double().numpy())
    return torch.as_tensor(pred_idx, dtype=torch.int64), torch.as_tensor(target_idx, dtype=torch.int64)
