"""CenterNet-style 2D detection targets and their decoder, at the stride of the dense heads.

The backbone's 2D head predicts, per cell of a ``MAP_STRIDE`` grid, one heat-map logit per class,
the box size (width, height in pixels) and the sub-cell offset of the box centre (x, y in cells).

Centre convention. Pixel centres are at integers, so cell ``(i, j)`` covers pixels
``s*j .. s*j + s - 1`` (the continuous span ``s*j - 0.5 .. s*j + s - 0.5``) and its centre sits at
``u = s*j + (s - 1) / 2``. A box centre ``u`` (pixels) is ``c = (u - (s - 1) / 2) / s`` in cell
units; its peak cell is ``j = floor(c + 0.5)``, the cell whose span contains ``u``, and its offset
is ``c - j`` in ``[-0.5, 0.5)``. Decoding inverts this exactly: ``u = s * (j + offset) + (s - 1) / 2``.
Rows (``v``, ``i``) work the same way.
"""

from __future__ import annotations

import numpy as np
import torch

from model.priors.interface import MAP_STRIDE, Detections2D


def gaussian_radius(h, w, min_overlap: float = 0.7):
    """CenterNet's Gaussian radius (in heat-map cells) for a box of ``h`` x ``w`` cells: the
    smallest of the three corner shifts that keep IoU >= ``min_overlap``. Kept as published (its
    ``r2``, ``r3`` divide by 2, not by ``2a``) so radii match CenterNet's. ``h``, ``w`` scalars or
    arrays of one shape; returns an array of that shape."""
    h, w = np.asarray(h, np.float64), np.asarray(w, np.float64)
    b1 = h + w
    c1 = w * h * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + np.sqrt(b1**2 - 4 * c1)) / 2
    b2 = 2 * (h + w)
    c2 = (1 - min_overlap) * w * h
    r2 = (b2 + np.sqrt(b2**2 - 16 * c2)) / 2
    a3 = 4 * min_overlap
    b3 = -2 * min_overlap * (h + w)
    c3 = (min_overlap - 1) * w * h
    r3 = (b3 + np.sqrt(b3**2 - 4 * a3 * c3)) / 2
    return np.minimum(np.minimum(r1, r2), r3)


def draw_gaussian(heatmap: np.ndarray, center: tuple[int, int], radius: int) -> np.ndarray:
    """Max-combine a Gaussian peak of value 1 at cell ``center`` = (x, y) into ``heatmap`` [h, w]
    in place (and return it). The kernel is ``(2r + 1)`` cells wide with sigma = width / 6, as in
    CenterNet; it is cut at the map border."""
    d = 2 * radius + 1
    sigma = d / 6
    r = np.arange(-radius, radius + 1)
    kernel = np.exp(-(r[:, None] ** 2 + r[None, :] ** 2) / (2 * sigma**2))  # (d, d)
    x, y = center
    h, w = heatmap.shape
    left, right = min(x, radius), min(w - x, radius + 1)
    top, bottom = min(y, radius), min(h - y, radius + 1)
    window = heatmap[y - top : y + bottom, x - left : x + right]
    np.maximum(window, kernel[radius - top : radius + bottom, radius - left : radius + right], out=window)
    return heatmap


def encode_targets(
    boxes_xyxy: np.ndarray,
    classes: np.ndarray,
    image_size: tuple[int, int],
    stride: int = MAP_STRIDE,
    num_classes: int = 2,
) -> dict[str, torch.Tensor]:
    """Training targets of the 2D head for one image.

    ``boxes_xyxy`` [M, 4] pixels (x0, y0, x1, y1), ``classes`` [M] class ids, ``image_size`` (H, W)
    pixels, multiples of ``stride``. Returns float32 tensors, with h, w = H / s, W / s:
    ``heatmap`` [num_classes, h, w] (Gaussians, 1 at each box's peak cell), ``size`` [2, h, w] box
    (width, height) in pixels at peak cells, ``offset`` [2, h, w] sub-cell centre (x, y) offset at
    peak cells (module docstring), ``mask`` [h, w] 1 at peak cells, else 0. When two boxes of any
    class share a peak cell, the later box's size and offset are kept.
    """
    H, W = image_size
    if H % stride or W % stride:
        raise ValueError(f"image size {W}x{H} is not a multiple of the map stride {stride}")
    h, w = H // stride, W // stride
    boxes = np.asarray(boxes_xyxy, np.float64).reshape(-1, 4)
    centre_px = (boxes[:, :2] + boxes[:, 2:]) / 2  # (M, 2) u, v
    size_px = boxes[:, 2:] - boxes[:, :2]  # (M, 2) width, height
    centre = (centre_px - (stride - 1) / 2) / stride  # (M, 2) cell units
    peak = np.clip(np.floor(centre + 0.5).astype(np.int64), 0, [w - 1, h - 1])  # (M, 2) x, y
    offset_cells = centre - peak
    radius = np.maximum(gaussian_radius(size_px[:, 1] / stride, size_px[:, 0] / stride), 0).astype(np.int64)

    heatmap = np.zeros((num_classes, h, w), np.float32)
    size = np.zeros((2, h, w), np.float32)
    offset = np.zeros((2, h, w), np.float32)
    mask = np.zeros((h, w), np.float32)
    for (x, y), cls, r, wh, off in zip(peak, np.asarray(classes, np.int64), radius, size_px, offset_cells):
        draw_gaussian(heatmap[cls], (x, y), int(r))
        size[:, y, x] = wh
        offset[:, y, x] = off
        mask[y, x] = 1.0
    return {
        "heatmap": torch.from_numpy(heatmap),
        "size": torch.from_numpy(size),
        "offset": torch.from_numpy(offset),
        "mask": torch.from_numpy(mask),
    }


def neighbourhood_max(maps: torch.Tensor) -> torch.Tensor:
    """The maximum over each cell's 3x3 neighbourhood (within the map) of ``maps`` [..., h, w]:
    ``max_pool2d(maps, 3, stride=1, padding=1)``, as a row pass and a column pass of shifted
    maxima, which is exact and twenty times faster than that pooling kernel on the CPU."""
    padded = torch.nn.functional.pad(maps, (1, 1, 1, 1), value=float("-inf"))
    rows = torch.maximum(torch.maximum(padded[..., :-2, :], padded[..., 1:-1, :]), padded[..., 2:, :])
    return torch.maximum(torch.maximum(rows[..., :-2], rows[..., 1:-1]), rows[..., 2:])


def decode_detections(
    heatmap_logits: torch.Tensor,
    size: torch.Tensor,
    offset: torch.Tensor,
    k: int = 100,
    stride: int = MAP_STRIDE,
    threshold: float = 0.0,
    image_size: tuple[int, int] | None = None,
) -> list[Detections2D]:
    """2D detections from the head's outputs, one :class:`Detections2D` per image.

    ``heatmap_logits`` [B, C, h, w], ``size`` [B, 2, h, w] (width, height pixels), ``offset``
    [B, 2, h, w] (x, y cells). A peak is a cell whose sigmoid score is the maximum of its 3x3
    neighbourhood in its own class; the ``k`` best peaks over all classes with score > ``threshold``
    are kept, best first. Boxes are clipped to the image (-0.5 .. W - 0.5, -0.5 .. H - 0.5 pixels)
    when ``image_size`` (H, W) is given.
    """
    B, C, h, w = heatmap_logits.shape
    heat = heatmap_logits.sigmoid()
    peaks = heat * (heat == neighbourhood_max(heat))  # non-peaks score 0
    scores, flat = peaks.flatten(1).topk(min(k, C * h * w), dim=1)  # (B, K)
    classes, cell = flat // (h * w), flat % (h * w)
    at_cell = cell[:, None].expand(-1, 2, -1)  # (B, 2, K)
    off = offset.flatten(2).gather(2, at_cell)
    wh = size.flatten(2).gather(2, at_cell)
    cx = stride * (cell % w + off[:, 0]) + (stride - 1) / 2  # (B, K) pixels
    cy = stride * (cell // w + off[:, 1]) + (stride - 1) / 2
    boxes = torch.stack([cx - wh[:, 0] / 2, cy - wh[:, 1] / 2, cx + wh[:, 0] / 2, cy + wh[:, 1] / 2], -1)  # (B, K, 4)
    if image_size is not None:
        H, W = image_size
        boxes = torch.minimum(boxes.clamp(min=-0.5), boxes.new_tensor([W, H, W, H]) - 0.5)
    keep = scores > threshold
    return [Detections2D(boxes[b][keep[b]].float(), classes[b][keep[b]], scores[b][keep[b]].float()) for b in range(B)]
