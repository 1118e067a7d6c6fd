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
    what the cross-attention reads of the images. The samples are summed level by level in
    ``grid_sample``'s own layout: gathering all ``[B, Q, N_cam, L, C]`` of them first cost two
    copies of that size, 5 % of a training step.

    ``features``: per level ``[B, N_cam, C, h_l, w_l]``; ``uv`` [B, N_cam, Q, 2] pixels;
    ``weights`` [B, Q, N_cam, L], zero where a projection must not count (samples outside the
    image come back as zeros, but a point behind the camera may project into it). Returns
    ``[B, Q, C]``.
    """
    b, n, q = uv.shape[:3]
    grid = normalise_pixels(uv, image_size).reshape(b * n, q, 1, 2)  # (b * n, q, 1, 2)
    total = None
    for level, feat in enumerate(features):
        flat = feat.reshape(b * n, *feat.shape[-3:])  # (b * n, c, h, w)
        s = F.grid_sample(flat, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        s = s.reshape(b, n, feat.shape[-3], q)  # (b, n, c, q)
        part = (s * weights[..., level].transpose(1, 2)[:, :, None, :]).sum(1)  # (b, c, q)
        total = part if total is None else total + part
    return total.transpose(1, 2)
