"""The multi-task 2D backbone: a small residual CNN with an FPN and three heads.

The paper's premise (Sec. III) is that a convnet well trained on 2D tasks hands the transformer
three priors: 2D detections, a semantic map and a depth map. This network is that convnet, in plain
torch: a residual stem and stages down to stride 32, a feature pyramid, and at stride
``MAP_STRIDE`` a CenterNet-style detector (class heat maps, log box size, sub-cell offset), a
semantic head (background / vehicle / human) and a depth head (z-depth / ``MAX_DEPTH`` in [0, 1]).
The pyramid levels at ``FEATURE_STRIDES`` are the decoder's image features.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from model.checkpoint import check_sizes
from model.priors.interface import FEATURE_STRIDES, MAP_STRIDE, NUM_SEMANTIC

# ImageNet-like statistics are as good as any for synthetic images; fixed so that a checkpoint
# does not depend on the data it was trained on.
PIXEL_MEAN = (0.45, 0.45, 0.45)
PIXEL_STD = (0.25, 0.25, 0.25)


@dataclass(frozen=True)
class BackboneConfig:
    """Widths of the stride-2, 4, 8, 16 and 32 stages, residual blocks per stage from stride 4 on,
    pyramid and head channels, and the number of 3D classes."""

    widths: tuple[int, ...] = (16, 32, 48, 96, 160)
    blocks: tuple[int, ...] = (1, 2, 2, 2)
    fpn_channels: int = 64
    head_channels: int = 64
    num_classes: int = 2

    def __post_init__(self):
        check_sizes(self, ("widths", "fpn_channels", "head_channels"), 4096)
        check_sizes(self, ("blocks",), 64)  # built one by one: a huge count would take minutes
        check_sizes(self, ("num_classes",), 64)
        if len(self.widths) != 5 or len(self.blocks) != 4:
            raise ValueError(f"widths/blocks: expected 5 widths and 4 block counts, got {self.widths}, {self.blocks}")

    @property
    def feature_channels(self) -> int:
        return self.fpn_channels


class ConvBNReLU(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, stride: int = 1, kernel: int = 3):
        super().__init__(
            nn.Conv2d(c_in, c_out, kernel, stride, kernel // 2, bias=False),
            nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True),
        )


class ResidualBlock(nn.Module):
    """Two 3x3 convolutions with a skip connection (a 1x1 projection when the shape changes)."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1):
        super().__init__()
        self.conv1 = ConvBNReLU(c_in, c_out, stride)
        self.conv2 = nn.Sequential(nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False), nn.BatchNorm2d(c_out))
        self.skip = (
            nn.Identity()
            if stride == 1 and c_in == c_out
            else nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv2(self.conv1(x))
        out += self.skip(x)  # in place: no new tensor per block (autograd keeps the BN's input, not this)
        return F.relu_(out)


class MultiTaskBackbone(nn.Module):
    """Images ``[B, 3, H, W]`` (RGB in [0, 1], H and W multiples of 32) to a dict of tensors:

    - ``features``: list over ``FEATURE_STRIDES`` of ``[B, fpn_channels, H / s, W / s]``;
    - ``heatmap``: ``[B, num_classes, H / 4, W / 4]`` logits of object centres;
    - ``size``: ``[B, 2, H / 4, W / 4]`` log of box width and height in pixels;
    - ``offset``: ``[B, 2, H / 4, W / 4]`` sub-cell centre offset in cells;
    - ``semantic``: ``[B, NUM_SEMANTIC, H / 4, W / 4]`` logits;
    - ``depth``: ``[B, 1, H / 4, W / 4]`` logits of the normalised depth (sigmoid gives [0, 1]).
    """

    def __init__(self, config: BackboneConfig = BackboneConfig()):
        super().__init__()
        self.config = config
        w = config.widths
        self.stem = nn.Sequential(ConvBNReLU(3, w[0], stride=2), ConvBNReLU(w[0], w[1], stride=2))
        stages = []
        for i, n in enumerate(config.blocks):
            c_in, c_out = w[i + 1 - (i > 0)], w[i + 1]
            stride = 1 if i == 0 else 2
            blocks = [ResidualBlock(c_in, c_out, stride)] + [ResidualBlock(c_out, c_out) for _ in range(n - 1)]
            stages.append(nn.Sequential(*blocks))
        self.stages = nn.ModuleList(stages)  # strides 4, 8, 16, 32
        c = config.fpn_channels
        self.lateral = nn.ModuleList(nn.Conv2d(w[i + 1], c, 1) for i in range(len(config.blocks)))
        # Stride 4 is smoothed by the heads' trunk, so only the coarser levels get their own conv.
        self.smooth = nn.ModuleList(ConvBNReLU(c, c) if i else nn.Identity() for i in range(len(config.blocks)))
        # One shared trunk at stride 4 for all dense heads (it is the costliest layer: it runs at the
        # finest resolution), then a 1x1 projection per task.
        self.trunk = ConvBNReLU(c, config.head_channels)
        h = config.head_channels
        self.heatmap = nn.Conv2d(h, config.num_classes, 1)
        self.box = nn.Conv2d(h, 4, 1)  # log size (2) and offset (2)
        self.semantic = nn.Conv2d(h, NUM_SEMANTIC, 1)
        self.depth = nn.Conv2d(h, 1, 1)
        # CenterNet's prior: heat-map logits start at -2.19 (sigmoid 0.1), so early training is not
        # swamped by the loss of the many background cells.
        nn.init.constant_(self.heatmap.bias, -2.19)
        self.register_buffer("pixel_mean", torch.tensor(PIXEL_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("pixel_std", torch.tensor(PIXEL_STD).view(1, 3, 1, 1), persistent=False)

    def pyramid(self, images: torch.Tensor) -> list[torch.Tensor]:
        """FPN levels at strides 4, 8, 16, 32: ``[B, fpn_channels, H / s, W / s]`` each."""
        # In place where a new tensor is already made: a fresh image-sized tensor per operation cost
        # the inference CNN 6 to 20 % of its time (docs/performance.md), for the same values.
        x = self.stem((images - self.pixel_mean).div_(self.pixel_std))
        levels = []
        for stage in self.stages:
            x = stage(x)
            levels.append(x)
        out = [None] * len(levels)
        top = self.lateral[-1](levels[-1])
        out[-1] = self.smooth[-1](top)
        for i in range(len(levels) - 2, -1, -1):
            top = self.lateral[i](levels[i]) + F.interpolate(top, size=levels[i].shape[-2:], mode="nearest")
            out[i] = self.smooth[i](top)
        return out

    def features(self, images: torch.Tensor) -> list[torch.Tensor]:
        """The decoder's image features: pyramid levels at ``FEATURE_STRIDES``."""
        levels = self.pyramid(images)
        return [levels[_level_index(s)] for s in FEATURE_STRIDES]

    def forward(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        levels = self.pyramid(images)
        p = self.trunk(levels[_level_index(MAP_STRIDE)])
        box = self.box(p)
        return {
            "features": [levels[_level_index(s)] for s in FEATURE_STRIDES],
            "heatmap": self.heatmap(p),
            "size": box[:, :2],
            "offset": box[:, 2:],
            "semantic": self.semantic(p),
            "depth": self.depth(p),
        }


def _level_index(stride: int) -> int:
    """Index into the pyramid (strides 4, 8, 16, 32) of a stride."""
    return {4: 0, 8: 1, 16: 2, 32: 3}[stride]


def for_inference(model: MultiTaskBackbone) -> MultiTaskBackbone:
    """An eval-mode copy of ``model`` for inference only: each BatchNorm that follows a
    convolution in a ``Sequential`` is folded into it, and the weights are in channels-last order
    (oneDNN's fast layout on CPU). The outputs agree with ``model``'s within float rounding
    (about 1e-4); a frame takes 114 ms instead of 135 on two cores (``bench/backbone_speed.py``).
    Its outputs are channels-last too: make them contiguous before storing them."""
    folded = copy.deepcopy(model).eval()
    _fold_batch_norms(folded)
    return folded.to(memory_format=torch.channels_last)


def _fold_batch_norms(module: nn.Module) -> None:
    children = list(module.named_children())
    for (name, child), (next_name, after) in zip(children, children[1:] + [(None, None)]):
        if isinstance(child, nn.Conv2d) and isinstance(after, nn.BatchNorm2d) and isinstance(module, nn.Sequential):
            setattr(module, name, fuse_conv_bn_eval(child, after))
            setattr(module, next_name, nn.Identity())
        else:
            _fold_batch_norms(child)
