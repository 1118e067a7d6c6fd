"""Dense 2D ground truth from a log's instance and depth maps, at the stride of the dense heads.

Used twice: as training targets of the backbone's semantic and depth heads, and as the oracle's
noise-free semantic and depth priors. Both are area averages over ``MAP_STRIDE`` x ``MAP_STRIDE``
pixel cells, so a cell half covered by a person is 0.5 human.
"""

from __future__ import annotations

import numpy as np
import torch

from model.classes import semantic_channel
from model.data.log import Frame
from model.errors import UserError
from model.priors.interface import MAP_STRIDE, MAX_DEPTH, NUM_SEMANTIC


def semantic_labels(instances: np.ndarray, track_ids: np.ndarray, classes: np.ndarray) -> np.ndarray:
    """Per-pixel semantic channel ``[H, W]`` int64 (0 background, ``1 + class id`` for objects) from
    instance ids ``[H, W]`` and the classes ``[N]`` of track ids ``[N]``."""
    lut = np.zeros(int(max(instances.max(initial=0), track_ids.max(initial=0))) + 1, np.int64)
    lut[track_ids] = [semantic_channel(int(c)) for c in classes]
    return lut[instances]


def pool_cells(values: np.ndarray, stride: int = MAP_STRIDE) -> np.ndarray:
    """Mean over ``stride`` x ``stride`` cells of ``[..., H, W]`` (H, W multiples of ``stride``)."""
    *lead, h, w = values.shape
    if h % stride or w % stride:
        raise ValueError(f"image size {w}x{h} is not a multiple of the map stride {stride}")
    return values.reshape(*lead, h // stride, stride, w // stride, stride).mean(axis=(-3, -1))


def semantic_target(labels: np.ndarray, stride: int = MAP_STRIDE) -> np.ndarray:
    """Soft semantic map ``[NUM_SEMANTIC, H / s, W / s]`` float32: the fraction of each cell's
    pixels in each channel (sums to 1 over channels)."""
    one_hot = (labels[None] == np.arange(NUM_SEMANTIC)[:, None, None]).astype(np.float32)
    return pool_cells(one_hot, stride).astype(np.float32)


def depth_target(depth_m: np.ndarray, stride: int = MAP_STRIDE, max_depth: float = MAX_DEPTH) -> np.ndarray:
    """Depth prior ``[1, H / s, W / s]`` float32 in [0, 1]: z-depth / ``max_depth`` clipped, with
    pixels that hit nothing (depth 0, the sky) as 1, averaged over each cell."""
    norm = np.where(depth_m > 0, np.clip(depth_m / max_depth, 0.0, 1.0), 1.0).astype(np.float32)
    return pool_cells(norm[None], stride).astype(np.float32)


def frame_dense_targets(frame: Frame, cameras: tuple[str, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """Semantic ``[N_cam, NUM_SEMANTIC, h, w]`` and depth ``[N_cam, 1, h, w]`` targets of one frame
    (h, w = image size / MAP_STRIDE). Needs the frame's instance and depth maps."""
    sem, dep = [], []
    for cam in cameras:
        instances, depth = frame.instances(cam), frame.depth(cam)
        if instances is None or depth is None:
            raise UserError(
                f"{frame.log_dir}: frames[{frame.index}]: camera {cam} has no depth/instance maps "
                "(dense ground truth is needed here)"
            )
        b2d = frame.boxes_2d.get(cam)
        tracks = np.concatenate([frame.track_ids, b2d.track_ids if b2d is not None else []]).astype(np.int64)
        classes = np.concatenate([frame.classes, b2d.classes if b2d is not None else []]).astype(np.int64)
        sem.append(semantic_target(semantic_labels(instances, tracks, classes)))
        dep.append(depth_target(depth))
    return torch.from_numpy(np.stack(sem)), torch.from_numpy(np.stack(dep))
