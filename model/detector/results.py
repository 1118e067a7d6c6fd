"""Detectors read from files, as :class:`model.detector.interface.Detector`s: any detector's
predictions from a nuScenes results file (one block whose queries are the file's boxes), and any
DETR3D-family decoder's per-layer trace from a trace file (docs/trace-format.md)."""

from __future__ import annotations

import numpy as np
import torch

from model.classes import CLASS_NAMES
from model.data.nuscenes.results import frames_by_token
from model.detector.box_coding import encode_boxes
from model.detector.decoder import inverse_sigmoid
from model.detector.interface import Need
from model.detector.trace import DecoderTrace, LayerTrace, QueryOrigins
from model.detector.trace_file import TraceFile, camera_order, ego_boxes, our_scores
from model.errors import UserError

#: The logit a box's score becomes for the classes it is not (a sigmoid of about 1e-4).
ABSENT_LOGIT = -9.0
#: A file's scores of 0 or 1 become finite logits (inverse_sigmoid clamps them to this).
SCORE_EPS = 1e-6


def _outputs(boxes: torch.Tensor, logits: torch.Tensor) -> dict:
    return {"logits": logits, "code": encode_boxes(boxes), "boxes": boxes}


class ResultsDetector:
    """``found``: ``(log folder, frame index) -> (boxes [N, 7], scores [N], class ids [N])``, as
    :func:`model.data.nuscenes.results.read_results` gives it; a frame it has no entry for has no boxes."""

    variant = None
    num_layers = 1
    needs = frozenset({Need.FRAME})  # the file's boxes are per frame

    def __init__(self, found: dict):
        self.found = found

    def forward_frame(self, priors, cameras, lidar=None, trace=False, frame=None):
        empty = (np.zeros((0, 7)), np.zeros(0), np.zeros(0, np.int64))
        boxes, scores, classes = self.found.get((str(frame.log_dir), frame.index), empty) if frame else empty
        boxes = torch.as_tensor(np.asarray(boxes, np.float32)).reshape(-1, 7)
        p = torch.as_tensor(np.asarray(scores, np.float32))
        logits = torch.full((len(boxes), len(CLASS_NAMES)), ABSENT_LOGIT)
        logits[torch.arange(len(boxes)), torch.as_tensor(np.asarray(classes, np.int64))] = inverse_sigmoid(p, SCORE_EPS)
        out = [_outputs(boxes, logits)]
        if not trace:
            return out, None
        layer = LayerTrace(boxes[:, :3], boxes, torch.sigmoid(logits))
        return out, DecoderTrace([layer], QueryOrigins.learned(len(boxes)), boxes[:, :3].clone())


class TraceDetector:
    """A decoder's trace file as a detector: every layer's references, boxes and scores, and where
    the file has them, sampling locations, attention weights and query provenance. ``logs``: the
    opened logs the file's frames belong to; a frame id that names none of them, or a camera
    outside a log's rig, is a one-line error. Frames the file leaves out have no queries."""

    variant = None
    needs = frozenset({Need.FRAME})  # the file's layers are per frame

    def __init__(self, file: TraceFile, logs: list):
        self.file = file
        self.num_layers = file.num_layers
        by_token = frames_by_token(logs)
        by_name = {(log.name, frame.index): (log, frame) for log in logs for frame in log.frames}
        self._frames: dict[tuple[str, int], int] = {}
        self._cameras: dict[str, np.ndarray] = {}
        for i, ident in enumerate(file.header.frames):
            found = by_token.get(ident.get("sample_token")) or by_name.get((ident.get("log"), ident.get("frame")))
            if found is None:
                raise UserError(f"{file.path}: frames[{i}]: {_ident(ident)} is a frame of none of the logs")
            log, frame = found
            if (str(frame.log_dir), frame.index) in self._frames:
                raise UserError(f"{file.path}: frames[{i}]: {_ident(ident)} names a frame an earlier id names")
            if str(log.path) not in self._cameras:
                where = f"{file.path}: metadata.priorlens_trace"
                self._cameras[str(log.path)] = camera_order(file.header, log.rig.camera_names, where)
            self._frames[(str(frame.log_dir), frame.index)] = i  # log.path is its frames' log_dir

    def forward_frame(self, priors, cameras, lidar=None, trace=False, frame=None):
        i = self._frames.get((str(frame.log_dir), frame.index)) if frame is not None else None
        if i is None:
            return self._empty(trace)
        t, header = self.file.traces[i], self.file.header
        reference, boxes, initial = (None if a is None else torch.from_numpy(a).float() for a in ego_boxes(t, header))
        scores = torch.from_numpy(our_scores(t.scores, header.classes))
        logits = inverse_sigmoid(scores, SCORE_EPS)
        out = [_outputs(boxes[k], logits[k]) for k in range(len(boxes))]
        if not trace:
            return out, None
        order = self._cameras[str(frame.log_dir)]
        layers = []
        for k in range(len(boxes)):
            extra = {}
            if trace == "full":
                extra = _camera_fields(t, k, order)
            layers.append(LayerTrace(reference[k], boxes[k], scores[k], **extra))
        start = reference[0].clone() if initial is None else initial
        return out, DecoderTrace(layers, _origins(t, order), start, rays_from_priors=False)

    def _empty(self, trace):
        boxes, logits = torch.zeros(0, 7), torch.zeros(0, len(CLASS_NAMES))
        out = [_outputs(boxes, logits) for _ in range(self.num_layers)]
        if not trace:
            return out, None
        layers = [LayerTrace(boxes[:, :3], boxes, logits.clone()) for _ in range(self.num_layers)]
        return out, DecoderTrace(layers, QueryOrigins.learned(0), torch.zeros(0, 3), rays_from_priors=False)


def _ident(ident: dict) -> str:
    if "sample_token" in ident:
        return f"sample_token {ident['sample_token']!r}"
    return f"log {ident['log']!r} frame {ident['frame']}"


def _per_rig_camera(value: np.ndarray, order: np.ndarray, axis: int, fill) -> np.ndarray:
    """``value`` with its camera ``axis`` in the rig's order (``order``: file index per rig camera,
    -1 for a camera the file leaves out, which gets ``fill``)."""
    taken = np.take(value, np.clip(order, 0, None), axis=axis)
    missing = [slice(None)] * value.ndim
    missing[axis] = order < 0
    taken[tuple(missing)] = fill
    return taken


def _camera_fields(t, k: int, order: np.ndarray) -> dict:
    """Layer ``k``'s sampling locations, validity and weights, cameras in the rig's order."""
    extra = {}
    if t.uv is not None:
        extra["uv"] = torch.from_numpy(_per_rig_camera(t.uv[k], order, 0, 0.0))
        extra["valid"] = torch.from_numpy(_per_rig_camera(t.valid[k], order, 0, False))
    if t.weights is not None:
        extra["weights"] = torch.from_numpy(_per_rig_camera(t.weights[k], order, 1, 0.0))
    return extra


def _origins(t, order: np.ndarray) -> QueryOrigins:
    """The file's query provenance, cameras renumbered to the rig's order; without any, learned."""
    q = t.reference.shape[1]
    if t.origin_kind is None:
        return QueryOrigins.learned(q)
    to_rig = np.full(int(order.max(initial=-1)) + 2, -1, np.int64)  # file camera -> rig camera
    for r, f in enumerate(order):
        if f >= 0:
            to_rig[f] = r
    camera = np.full(q, -1, np.int64) if t.origin_camera is None else to_rig[t.origin_camera]  # -1 maps to -1

    def given(a):
        return torch.full((q,), -1, dtype=torch.long) if a is None else torch.from_numpy(a.astype(np.int64))

    pixel = None if t.origin_pixel is None else torch.from_numpy(t.origin_pixel.astype(np.float32))
    return QueryOrigins(
        given(t.origin_kind), torch.from_numpy(camera), given(t.origin_source), given(t.origin_step),
        given(t.origin_lidar_index), pixel,
    )  # fmt: skip
