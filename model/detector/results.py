"""Any detector's predictions from a nuScenes results file, as a :class:`Detector`: one block
whose queries are the file's boxes for the frame (in the ego frame), scored by their class."""

from __future__ import annotations

import numpy as np
import torch

from model.classes import CLASS_NAMES
from model.detector.box_coding import encode_boxes
from model.detector.decoder import DecoderTrace, LayerTrace
from model.detector.queries import QueryOrigins

#: The logit a box's score becomes for the classes it is not (a sigmoid of about 1e-4).
ABSENT_LOGIT = -9.0


class ResultsDetector:
    """``found``: ``(log folder, frame index) -> (boxes [N, 7], scores [N], class ids [N])``, as
    :func:`model.data.nuscenes.read_results` gives it; a frame it has no entry for has no boxes."""

    num_layers = 1
    needs_lidar = False
    reads_frame = True  # run_on_frame passes the frame: the file's boxes are per frame

    def __init__(self, found: dict):
        self.found = found

    def forward_frame(self, priors, cameras, lidar=None, trace=False, frame=None):
        empty = (np.zeros((0, 7)), np.zeros(0), np.zeros(0, np.int64))
        boxes, scores, classes = self.found.get((str(frame.log_dir), frame.index), empty) if frame else empty
        boxes = torch.as_tensor(np.asarray(boxes, np.float32)).reshape(-1, 7)
        p = torch.as_tensor(np.clip(np.asarray(scores, np.float32), 1e-6, 1 - 1e-6))
        logits = torch.full((len(boxes), len(CLASS_NAMES)), ABSENT_LOGIT)
        logits[torch.arange(len(boxes)), torch.as_tensor(np.asarray(classes, np.int64))] = torch.log(p / (1 - p))
        out = [{"logits": logits, "code": encode_boxes(boxes), "boxes": boxes}]
        if not trace:
            return out, None
        layer = LayerTrace(boxes[:, :3], boxes, torch.sigmoid(logits))
        return out, DecoderTrace([layer], QueryOrigins.learned(len(boxes)), boxes[:, :3].clone())
