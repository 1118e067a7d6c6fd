"""The paper's single-camera baseline (Table 3), FCOS3D-style: each camera on its own, then the
cameras merged by BEV non-maximum suppression.

On the frozen backbone's feature levels (resized to the finest, stride 8, and concatenated), a
small convolutional head predicts per cell:
- a heat map per class, peaking at the cell of the object's projected 3D centre (CenterNet's
  Gaussians and penalty-reduced focal loss, as the backbone's 2D head: model/priors/heatmap.py);
- the sub-cell offset of that projected centre (x, y, cells);
- its z-depth (log metres);
- the box size (log l, w, h);
- its yaw relative to the ray from the camera centre to the object (sin, cos), which the image
  shows; the ego-frame yaw is that plus the ray's azimuth.

A peak decodes to a 3D box: the pixel and depth give the centre in the camera, the camera's
extrinsics move it to the ego frame. Each camera's best peaks are pooled and BEV NMS per class
removes the copies of an object that two cameras see. As a :class:`Detector` it has one block,
whose queries are the merged boxes, each with the camera and pixel it came from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from model.checkpoint import check_sizes
from model.detector.box_coding import encode_boxes
from model.detector.decoder import inverse_sigmoid
from model.detector.interface import Need
from model.detector.metrics3d import bev_iou
from model.detector.targets import target_rows
from model.detector.trace import FROM_PIXEL, DecoderTrace, LayerTrace, QueryOrigins
from model.geometry import box_corners, wrap_yaw
from model.priors.heatmap import draw_gaussian, gaussian_radius, neighbourhood_max
from model.priors.interface import PriorOutputs
from model.priors.losses import centernet_focal_loss, masked_l1

SINGLE_CAMERA_KIND = "single-camera"
#: Its name among the variants (the inspector, the report).
SINGLE_CAMERA_VARIANT = "single-camera"
#: Channels of the regression map, in order.
REGRESSION = ("offset_x", "offset_y", "log_depth", "log_l", "log_w", "log_h", "sin_local_yaw", "cos_local_yaw")


@dataclass(frozen=True)
class SingleCameraConfig:
    """``stride``: of the output map (the backbone's finest level); ``per_camera``: peaks decoded
    per camera; ``nms_iou``: BEV IoU above which the lower-scoring of two same-class boxes is
    dropped when the cameras are merged; ``min_depth``/``max_depth``: z-depth (m) of the targets."""

    feature_channels: int = 64
    num_levels: int = 3
    head_channels: int = 64
    num_classes: int = 2
    stride: int = 8
    per_camera: int = 60
    nms_iou: float = 0.2
    min_depth: float = 0.5
    max_depth: float = 60.0

    def __post_init__(self):
        check_sizes(self, ("feature_channels", "head_channels", "num_classes", "per_camera"), 4096)
        check_sizes(self, ("num_levels",), 3)
        check_sizes(self, ("stride",), 64)
        if not 0.0 < self.nms_iou <= 1.0:
            raise ValueError(f"nms_iou: expected 0 < nms_iou <= 1, got {self.nms_iou}")
        if not 0.0 < self.min_depth < self.max_depth <= 1000:
            raise ValueError(
                f"min_depth/max_depth: expected 0 < min < max <= 1000 m, got {self.min_depth}, {self.max_depth}"
            )


def _conv(c_in: int, c_out: int, k: int = 3) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, k, padding=k // 2)


class SingleCameraDetector(nn.Module):
    """The head (module docstring) and its decoding into merged ego-frame boxes."""

    num_layers = 1
    needs = frozenset({Need.PRIORS})
    variant = SINGLE_CAMERA_VARIANT

    def __init__(self, config: SingleCameraConfig = SingleCameraConfig()):
        super().__init__()
        self.config = config
        c, hc = config.feature_channels * config.num_levels, config.head_channels
        # A 1x1 mix of the levels, then two 3x3 convolutions: a third of the multiply-adds of two
        # 3x3 convolutions on the concatenated levels, which took 1.7 s a step beside two trainings.
        self.trunk = nn.Sequential(
            _conv(c, hc, 1), nn.ReLU(inplace=True), _conv(hc, hc), nn.ReLU(inplace=True), _conv(hc, hc),
            nn.ReLU(inplace=True),
        )  # fmt: skip
        self.heatmap = _conv(hc, config.num_classes, 1)
        self.regression = _conv(hc, len(REGRESSION), 1)
        nn.init.constant_(self.heatmap.bias, -2.19)  # CenterNet's prior: sigmoid 0.1

    def forward(self, features: list[torch.Tensor]) -> dict[str, torch.Tensor]:
        """``features``: per level ``[N, C, h_l, w_l]`` (N images). Returns ``heatmap`` [N,
        classes, h, w] logits and ``regression`` [N, 8, h, w] (:data:`REGRESSION`) at the first
        level's size."""
        size = features[0].shape[-2:]
        x = torch.cat([features[0]] + [F.interpolate(f, size=size, mode="bilinear") for f in features[1:]], dim=1)
        x = self.trunk(x)
        return {"heatmap": self.heatmap(x), "regression": self.regression(x)}

    def forward_frame(self, priors: PriorOutputs, cameras: dict, lidar=None, trace: bool | str = False, frame=None):
        """The merged boxes of one frame as one block (:class:`model.detector.interface.Detector`)."""
        maps = self(priors.features)
        found = decode_cameras(maps, cameras, priors.image_size, self.config)
        keep = merge_cameras(found["boxes"], found["scores"], found["classes"], self.config.nms_iou)
        boxes = found["boxes"][keep]
        scores = torch.zeros(len(keep), self.config.num_classes)
        scores[torch.arange(len(keep)), found["classes"][keep]] = found["scores"][keep]
        logits = inverse_sigmoid(scores, 1e-6)
        out = [{"logits": logits, "code": encode_boxes(boxes), "boxes": boxes}]
        if not trace:
            return out, None
        n = len(keep)
        none = torch.full((n,), -1, dtype=torch.long)
        origins = QueryOrigins(
            torch.full((n,), FROM_PIXEL, dtype=torch.long), found["cameras"][keep], none, none.clone(), none.clone(),
            pixel=found["pixels"][keep],
        )  # fmt: skip
        extra = {}
        if trace == "full":  # each box's source pixel, as the sampling location of its own camera
            n_cam = len(cameras["K"])
            uv, valid = torch.zeros(n_cam, n, 2), torch.zeros(n_cam, n, dtype=torch.bool)
            uv[origins.camera, torch.arange(n)] = origins.pixel
            valid[origins.camera, torch.arange(n)] = True
            extra = {"uv": uv, "valid": valid}
        layer = LayerTrace(boxes[:, :3].clone(), boxes, scores, **extra)
        return out, DecoderTrace([layer], origins, boxes[:, :3].clone(), rays_from_priors=False)


def decode_cameras(maps: dict, cameras: dict, image_size: tuple[int, int], config: SingleCameraConfig) -> dict:
    """Every camera's ``per_camera`` best heat-map peaks as ego-frame boxes: ``boxes`` [P, 7],
    ``scores`` [P], ``classes`` [P], ``cameras`` [P] and ``pixels`` [P, 2] (the projected centre,
    u, v). ``cameras``: ``K`` and ``T_ego_cam`` [N_cam, ...]."""
    heat = maps["heatmap"].sigmoid()
    n, c, h, w = heat.shape
    s = config.stride
    peaks = heat * (heat == neighbourhood_max(heat))
    scores, flat = peaks.flatten(1).topk(min(config.per_camera, c * h * w), dim=1)  # (n, k)
    classes, cell = flat // (h * w), flat % (h * w)
    reg = maps["regression"].flatten(2).gather(2, cell[:, None].expand(-1, len(REGRESSION), -1))  # (n, 8, k)
    u = s * (cell % w + reg[:, 0]) + (s - 1) / 2  # (n, k) pixels
    v = s * (cell // w + reg[:, 1]) + (s - 1) / 2
    z = reg[:, 2].clamp(max=math.log(1000.0)).exp()
    pix = torch.stack([u, v, torch.ones_like(u)], -1)  # (n, k, 3)
    p_cam = torch.einsum("nij,nkj->nki", torch.linalg.inv(cameras["K"][:n]), pix) * z[..., None]
    T = cameras["T_ego_cam"][:n]
    centre = torch.einsum("nij,nkj->nki", T[:, :3, :3], p_cam) + T[:, None, :3, 3]  # (n, k, 3) ego
    size = reg[:, 3:6].clamp(max=math.log(100.0)).exp().transpose(1, 2)  # (n, k, 3)
    cam_xy = T[:, None, :2, 3]
    azimuth = torch.atan2(centre[..., 1] - cam_xy[..., 1], centre[..., 0] - cam_xy[..., 0])
    yaw = torch.atan2(reg[:, 6], reg[:, 7]) + azimuth
    yaw = torch.remainder(yaw + math.pi, 2 * math.pi) - math.pi
    boxes = torch.cat([centre, size, yaw[..., None]], -1)  # (n, k, 7)
    return {
        "boxes": boxes.reshape(-1, 7), "scores": scores.reshape(-1), "classes": classes.reshape(-1),
        "cameras": torch.arange(n)[:, None].expand(-1, scores.shape[1]).reshape(-1),
        "pixels": torch.stack([u, v], -1).reshape(-1, 2),
    }  # fmt: skip


def merge_cameras(boxes: torch.Tensor, scores: torch.Tensor, classes: torch.Tensor, iou: float) -> torch.Tensor:
    """Indices of the boxes ``[P, 7]`` that greedy BEV NMS per class keeps (a box is dropped when a
    better-scoring box of its class overlaps it by more than ``iou``), best first."""
    order = torch.argsort(scores, descending=True)
    b, c = boxes[order].detach().numpy().astype(np.float64), classes[order].numpy()
    overlap = bev_iou(b, b) if len(b) else np.zeros((0, 0))
    alive = np.ones(len(b), bool)
    for i in range(len(b)):
        if alive[i]:
            later = np.arange(i + 1, len(b))
            alive[later[(c[later] == c[i]) & (overlap[i, later] > iou)]] = False
    return order[torch.from_numpy(np.flatnonzero(alive))]


# --- training targets and loss ------------------------------------------------------------------


def camera_targets(boxes: np.ndarray, classes: np.ndarray, camera, config: SingleCameraConfig) -> dict:
    """Training targets of one camera (``camera``: a rig :class:`Camera`) from the frame's
    ego-frame ``boxes`` [M, 7] and ``classes`` [M]: ``heatmap`` [C, h, w], ``regression`` [8, h, w]
    and ``mask`` [h, w] (1 at the peak cell of each object whose centre the camera sees, within
    the depth range). Where two objects share a peak cell, the nearer one's regression is kept."""
    s = config.stride
    h, w = camera.height // s, camera.width // s
    heatmap = np.zeros((config.num_classes, h, w), np.float32)
    regression = np.zeros((len(REGRESSION), h, w), np.float32)
    mask = np.zeros((h, w), np.float32)
    T_cam_ego = np.linalg.inv(camera.T_ego_cam)
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    if not len(boxes):
        return _as_tensors(heatmap, regression, mask)
    centres = boxes[:, :3] @ T_cam_ego[:3, :3].T + T_cam_ego[:3, 3]  # (m, 3) camera frame
    z = centres[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (centres @ camera.K.T)[:, :2] / z[:, None]
    inside = (
        (z > config.min_depth) & (z < config.max_depth)
        & (uv[:, 0] >= -0.5) & (uv[:, 0] < camera.width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < camera.height - 0.5)
    )  # fmt: skip
    cam_xy = camera.T_ego_cam[:2, 3]
    for j in np.flatnonzero(inside)[np.argsort(-z[inside])]:  # far first: the nearer object writes last
        cell = (uv[j] - (s - 1) / 2) / s  # (x, y) in cell units
        peak = np.clip(np.floor(cell + 0.5).astype(np.int64), 0, [w - 1, h - 1])
        extent = _image_extent(boxes[j], camera, T_cam_ego) / s  # (width, height) cells
        radius = int(max(gaussian_radius(extent[1], extent[0]), 0))
        draw_gaussian(heatmap[int(classes[j])], (int(peak[0]), int(peak[1])), radius)
        x, y = peak
        azimuth = math.atan2(boxes[j, 1] - cam_xy[1], boxes[j, 0] - cam_xy[0])
        local = float(wrap_yaw(boxes[j, 6] - azimuth))
        regression[:, y, x] = [
            *(cell - peak), math.log(z[j]), *np.log(np.maximum(boxes[j, 3:6], 0.05)), math.sin(local), math.cos(local),
        ]  # fmt: skip
        mask[y, x] = 1.0
    return _as_tensors(heatmap, regression, mask)


def _image_extent(box: np.ndarray, camera, T_cam_ego: np.ndarray) -> np.ndarray:
    """(width, height) pixels of the box's projected corners, clipped to the image; corners behind
    the camera are left out (at least 1 pixel each way)."""
    corners = box_corners(box[None])[0] @ T_cam_ego[:3, :3].T + T_cam_ego[:3, 3]  # (8, 3)
    front = corners[corners[:, 2] > 0.1]
    if not len(front):
        return np.ones(2)
    uv = (front @ camera.K.T)[:, :2] / front[:, 2:3]
    lo = np.clip(uv.min(0), -0.5, [camera.width - 0.5, camera.height - 0.5])
    hi = np.clip(uv.max(0), -0.5, [camera.width - 0.5, camera.height - 0.5])
    return np.maximum(hi - lo, 1.0)


def _as_tensors(heatmap, regression, mask) -> dict:
    return {
        "heatmap": torch.from_numpy(heatmap),
        "regression": torch.from_numpy(regression),
        "mask": torch.from_numpy(mask),
    }


#: Weights of the loss terms: the heat map, then each regression group.
LOSS_WEIGHTS = {"heatmap": 1.0, "offset": 1.0, "depth": 1.0, "size": 1.0, "yaw": 1.0}
_GROUPS = {"offset": slice(0, 2), "depth": slice(2, 3), "size": slice(3, 6), "yaw": slice(6, 8)}


def single_camera_loss(maps: dict, targets: dict) -> dict[str, torch.Tensor]:
    """The loss terms and their weighted ``total``: CenterNet's focal loss on the heat maps and L1
    on each regression group at the peak cells. ``maps`` as :meth:`SingleCameraDetector.forward`
    gives them, ``targets`` the stacked :func:`camera_targets` of the same images."""
    terms = {"heatmap": centernet_focal_loss(maps["heatmap"], targets["heatmap"])}
    for name, sl in _GROUPS.items():
        terms[name] = masked_l1(maps["regression"][:, sl], targets["regression"][:, sl], targets["mask"])
    terms["total"] = sum(LOSS_WEIGHTS[k] * v for k, v in terms.items())
    return terms


def frame_camera_targets(frame, config: SingleCameraConfig, target_range: float) -> dict[str, torch.Tensor]:
    """The stacked :func:`camera_targets` of every camera of ``frame`` (rig order), from its boxes
    within ``target_range`` metres (BEV) that a camera sees, as the decoder is trained on."""
    rows = target_rows(frame, target_range)
    per_camera = [camera_targets(frame.boxes[rows], frame.classes[rows], cam, config) for cam in frame.rig.cameras]
    return {k: torch.stack([t[k] for t in per_camera]) for k in per_camera[0]}
