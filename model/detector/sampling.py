"""DETR3D's feature sampling: project 3D reference points into every camera and feature level and
read the features there by bilinear interpolation (paper, Sec. II; DETR3D's
``feature_sampling``).

Pixel coordinates follow model.geometry (pixel centres at integers). A feature cell ``j`` of a
stride-``s`` level covers pixels ``s*j .. s*j+s-1``, so its centre sits at ``u = s*j + (s-1)/2``;
with ``align_corners=False`` that is exactly where ``grid_sample`` puts it when a pixel ``u`` maps
to the normalised coordinate ``(2u + 1) / W - 1``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

#: Points closer than this to a camera's image plane (metres of z-depth) are not visible in it.
MIN_DEPTH = 0.1


def project_points(points: torch.Tensor, K: torch.Tensor, T_cam_ego: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixels and z-depths of ego-frame points in every camera, for one frame or a batch.

    ``points`` [..., Q, 3] metres; ``K`` [..., N_cam, 3, 3]; ``T_cam_ego`` [..., N_cam, 4, 4] (ego to
    camera), with the same leading (batch) dimensions. Returns ``uv`` [..., N_cam, Q, 2] pixels and
    ``depth`` [..., N_cam, Q] metres.
    """
    R, t = T_cam_ego[..., :3, :3], T_cam_ego[..., :3, 3]
    p_cam = torch.einsum("...nij,...qj->...nqi", R, points) + t[..., :, None, :]  # (..., n, q, 3)
    depth = p_cam[..., 2]
    uvw = torch.einsum("...nij,...nqj->...nqi", K, p_cam)
    uv = uvw[..., :2] / depth.clamp(min=MIN_DEPTH)[..., None]
    return uv, depth


def visible(uv: torch.Tensor, depth: torch.Tensor, image_size: tuple[int, int]) -> torch.Tensor:
    """Mask ``[..., N_cam, Q]`` of projections in front of the camera and inside the image."""
    h, w = image_size
    u, v = uv[..., 0], uv[..., 1]
    return (depth > MIN_DEPTH) & (u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5)


def normalise_pixels(uv: torch.Tensor, image_size: tuple[int, int]) -> torch.Tensor:
    """Pixels ``[..., 2]`` to ``grid_sample``'s [-1, 1] coordinates (``align_corners=False``)."""
    h, w = image_size
    scale = uv.new_tensor([2.0 / w, 2.0 / h])
    return (2.0 * uv + 1.0) * scale / 2.0 - 1.0


def weighted_samples(
    features: list[torch.Tensor], uv: torch.Tensor, weights: torch.Tensor, image_size: tuple[int, int]
) -> torch.Tensor:
    """The sum over cameras and levels of each projection's bilinear sample times its weight:
    what the cross-attention reads of the images.

    Only the projections with a weight are sampled: a reference point is seen by one or two of
    the cameras, so sampling every camera for every query read about five times as many
    features as count. Each camera's seen points are sampled in one padded grid, the samples
    summed camera by camera into the query's row for each level and the levels added after:
    the sum a dense ``(samples * weights).sum(cameras)`` makes, bit for bit, since the terms left
    out are zeros.

    ``features``: per level ``[B, N_cam, C, h_l, w_l]``; ``uv`` [B, N_cam, Q, 2] pixels;
    ``weights`` [B, Q, N_cam, L], zero where a projection must not count (samples outside the
    image come back as zeros, but a point behind the camera may project into it). Returns
    ``[B, Q, C]``.
    """
    b, n, q = uv.shape[:3]
    c = features[0].shape[-3]
    seen = (weights != 0).any(-1).transpose(1, 2).reshape(b * n, q)  # (b * n, q)
    image, query = seen.nonzero(as_tuple=True)  # camera by camera, each in query order
    if not len(image):
        return uv.new_zeros(b, q, c)
    counts = torch.bincount(image, minlength=b * n)
    slot = torch.arange(len(image), device=uv.device) - (torch.cumsum(counts, 0) - counts)[image]
    grid = uv.new_full((b * n, int(counts.max()), 1, 2), -2.0)  # padding: outside, never read back
    grid[image, slot, 0] = normalise_pixels(uv.reshape(b * n, q, 2)[image, query], image_size)
    rows = (image // n) * q + query  # each seen projection's query, (b, q) flattened
    pair_weights = weights.transpose(1, 2).reshape(b * n, q, -1)[image, query]  # (k, l)
    total = None
    for level, feat in enumerate(features):
        flat = feat.reshape(b * n, *feat.shape[-3:])  # (b * n, c, h, w)
        s = F.grid_sample(flat, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        picked = s[image, :, slot, 0] * pair_weights[:, level, None]  # (k, c)
        part = uv.new_zeros(b * q, c).index_add_(0, rows, picked)
        total = part if total is None else total + part
    return total.reshape(b, q, c)
