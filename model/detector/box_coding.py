"""The regression code of a 3D box: what the head regresses and what the L1 loss and matcher compare.

A box ``(x, y, z, l, w, h, yaw)`` (model/geometry.py: ego frame, metres, radians) is coded as
``(x, y, z, log l, log w, log h, sin yaw, cos yaw)``, as in DETR3D's ``normalize_bbox``: log sizes
make the L1 relative in size, and (sin, cos) has no seam at yaw = +-pi.
"""

from __future__ import annotations

import math

import torch

#: Column order of a box code ``[..., 8]``.
CODE_FIELDS: tuple[str, ...] = ("x", "y", "z", "log_l", "log_w", "log_h", "sin_yaw", "cos_yaw")
CODE_SIZE = len(CODE_FIELDS)

#: Sizes are clamped to this (metres) before the log, so degenerate boxes give finite codes.
MIN_SIZE = 0.05


def encode_boxes(boxes: torch.Tensor) -> torch.Tensor:
    """Codes ``[..., 8]`` of boxes ``[..., 7]`` (x, y, z, l, w, h in metres, yaw in radians)."""
    center = boxes[..., 0:3]
    log_size = boxes[..., 3:6].clamp(min=MIN_SIZE).log()
    yaw = boxes[..., 6:7]
    return torch.cat([center, log_size, yaw.sin(), yaw.cos()], dim=-1)


def decode_boxes(code: torch.Tensor) -> torch.Tensor:
    """Boxes ``[..., 7]`` of codes ``[..., 8]``; yaw in [-pi, pi) like model.geometry.wrap_yaw.

    (sin, cos) need not be normalised: only their direction sets the yaw.
    """
    center = code[..., 0:3]
    size = code[..., 3:6].exp()
    yaw = torch.atan2(code[..., 6], code[..., 7])  # [...] in [-pi, pi]
    # atan2 gives +pi for (+0, -1); the convention's interval is half-open, so +pi becomes -pi.
    yaw = torch.where(yaw >= math.pi, yaw - 2.0 * math.pi, yaw)
    return torch.cat([center, size, yaw[..., None]], dim=-1)
