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


def sample_features(
    features: list[torch.Tensor], uv: torch.Tensor, mask: torch.Tensor, image_size: tuple[int, int]
) -> torch.Tensor:
    """Bilinear samples of every level at every projection, for one frame or a batch.

    ``features``: per level ``[..., N_cam, C, h_l, w_l]``; ``uv`` [..., N_cam, Q, 2] pixels;
    ``mask`` [..., N_cam, Q] (samples outside it are zeroed). Returns ``[..., Q, N_cam, L, C]``.
    """
    lead, (n, q) = uv.shape[:-3], uv.shape[-3:-1]
    grid = normalise_pixels(uv, image_size).reshape(lead.numel() * n, q, 1, 2)  # (b * n, q, 1, 2)
    levels = []
    for feat in features:
        c = feat.shape[-3]
        flat = feat.reshape(lead.numel() * n, *feat.shape[-3:])  # (b * n, c, h, w)
        s = F.grid_sample(flat, grid, mode="bilinear", padding_mode="zeros", align_corners=False)  # (b * n, c, q, 1)
        levels.append(s.reshape(*lead, n, c, q).movedim(-1, -3))  # (..., q, n, c)
    out = torch.stack(levels, dim=-2)  # (..., q, n, l, c)
    return out * mask.transpose(-1, -2)[..., None, None]
