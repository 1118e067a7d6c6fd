"""A frame's training targets: the boxes the set loss and the Hungarian matcher pair queries
with. Training trains on them; the inspector matches a frame's queries to them as training does.
"""

from __future__ import annotations

import numpy as np
import torch

from model.detector.truth import seen_by_a_camera


def target_rows(frame, max_range: float) -> np.ndarray:
    """Indices ``[M]`` of the frame's boxes that are targets: within ``max_range`` metres (BEV)
    and seen by at least one camera (visibility unknown counts as seen), in the frame's order."""
    dist_bev = np.hypot(frame.boxes[:, 0], frame.boxes[:, 1])
    return np.flatnonzero((dist_bev <= max_range) & seen_by_a_camera(frame))


def frame_targets(frame, max_range: float) -> dict[str, torch.Tensor]:
    """Targets of one frame: ``classes`` [M] and ``boxes`` [M, 7] (ego frame) of the boxes
    :func:`target_rows` keeps."""
    keep = target_rows(frame, max_range)
    return {
        "classes": torch.from_numpy(frame.classes[keep]).long(),
        "boxes": torch.from_numpy(frame.boxes[keep]).float(),
    }
