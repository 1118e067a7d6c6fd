"""The oracle prior source: ground-truth 2D priors with controllable degradation (DESIGN.md, "The 2D
priors").

It hands the decoder the same :class:`PriorOutputs` as the trained backbone, so experiments can ask
how the 3D queries react when one prior gets worse while the others stay exact. Features still come
from the backbone's extractor, so the decoder's keys and values are of the same kind.

Noise is a pure function of ``(seed, log name, frame index, camera)``, so scrubbing back and forth
shows the same noisy priors. Each knob draws from its own random stream, and per-box noise is keyed
by the box's track id, so moving one knob (or filtering boxes) does not re-roll the others; raising
``miss_rate`` drops a superset of boxes and raising ``false_rate`` adds to the same false boxes.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from scipy.ndimage import gaussian_filter

from model.classes import CLASS_NAMES, HUMAN, VEHICLE
from model.data.log import Boxes2D, Frame
from model.errors import UserError
from model.priors.interface import Detections2D, PriorOutputs
from model.priors.targets import frame_dense_targets

#: Score of every detection, true or false: with scores carrying no information a false detection
#: cannot be told from a true one by its score (the hardest case for the decoder).
DETECTION_SCORE = 1.0
#: Smallest side (pixels) of a jittered or false box: one pixel column or row.
MIN_BOX_PX = 1.0
#: False boxes: height log-uniform in [FALSE_MIN_HEIGHT_PX, image height / 3], width / height
#: log-uniform in the class's range, bottom edge in the lower half of the image (objects stand on
#: the ground, which level cameras see below the horizon).
FALSE_MIN_HEIGHT_PX = 4.0
FALSE_ASPECT = {VEHICLE: (0.8, 3.0), HUMAN: (0.25, 0.6)}

# Random streams, one per knob.
_JITTER, _MISS, _FALSE_COUNT, _FALSE_BOXES, _DEPTH = range(5)


@dataclass(frozen=True)
class OracleKnobs:
    """How far the oracle's priors are from ground truth; all zero is exact ground truth.

    ``box_jitter_px``: std (pixels) of Gaussian noise on each box coordinate; ``miss_rate``:
    probability that a ground-truth box is dropped; ``false_rate``: expected number of false
    detections per camera (Poisson); ``depth_noise``: relative std, ``d * (1 + N(0, depth_noise))``;
    ``semantic_blur``: Gaussian sigma (map cells) on the semantic probabilities; ``seed``: picks the
    noise, together with log, frame and camera.
    """

    box_jitter_px: float = 0.0
    miss_rate: float = 0.0
    false_rate: float = 0.0
    depth_noise: float = 0.0
    semantic_blur: float = 0.0
    seed: int = 0

    def __post_init__(self):
        for name in ("box_jitter_px", "false_rate", "depth_noise", "semantic_blur"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise UserError(f"oracle knob {name}: expected a finite number >= 0, got {value}")
        if not 0 <= self.miss_rate <= 1:
            raise UserError(f"oracle knob miss_rate: expected a probability in [0, 1], got {self.miss_rate}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise UserError(f"oracle knob seed: expected an integer >= 0, got {self.seed}")


@dataclass
class CameraPriors:
    """One camera's priors as numpy arrays: the ground truth, or the oracle's degraded version of it.

    ``boxes`` [M, 4] float32 pixels (x0, y0, x1, y1; pixel centres at integers); ``classes`` [M]
    int64 class ids; ``scores`` [M] float32; ``track_ids`` [M] int64, the track of the ground-truth
    box a detection comes from, 0 for a false detection; ``semantic`` [NUM_SEMANTIC, h, w] float32
    probabilities; ``depth`` [1, h, w] float32 in [0, 1] (h, w = image size / MAP_STRIDE).
    """

    boxes: np.ndarray
    classes: np.ndarray
    scores: np.ndarray
    track_ids: np.ndarray
    semantic: np.ndarray
    depth: np.ndarray

    @staticmethod
    def ground_truth(boxes_2d: Boxes2D, semantic: np.ndarray, depth: np.ndarray) -> CameraPriors:
        """Exact priors of one camera from its 2D boxes and dense targets (model.priors.targets)."""
        m = len(boxes_2d)
        return CameraPriors(
            boxes=np.asarray(boxes_2d.xyxy, np.float32).reshape(m, 4),
            classes=np.asarray(boxes_2d.classes, np.int64),
            scores=np.full(m, DETECTION_SCORE, np.float32),
            track_ids=np.asarray(boxes_2d.track_ids, np.int64),
            semantic=np.asarray(semantic, np.float32),
            depth=np.asarray(depth, np.float32),
        )

    def detections(self) -> Detections2D:
        return Detections2D(torch.from_numpy(self.boxes), torch.from_numpy(self.classes), torch.from_numpy(self.scores))


def noise_key(seed: int, log: str, frame_index: int, camera: str) -> tuple[int, ...]:
    """Entropy of one camera's noise in one frame: stable across runs and machines (not ``hash()``)."""
    return (seed, zlib.crc32(log.encode()), frame_index, zlib.crc32(camera.encode()))


def _rng(key: tuple[int, ...], *stream: int) -> np.random.Generator:
    return np.random.default_rng([*key, *stream])


def valid_boxes(boxes: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """Boxes ``[M, 4]`` pixels made valid: coordinates ordered, inside the image (which spans -0.5 ..
    W - 0.5 with pixel centres at integers), sides at least ``MIN_BOX_PX``."""
    h, w = image_size
    out = boxes.astype(np.float64, copy=True)
    for lo, hi, size in ((0, 2, w), (1, 3, h)):
        a, b = np.minimum(out[:, lo], out[:, hi]), np.maximum(out[:, lo], out[:, hi])
        a = np.clip(a, -0.5, size - 0.5 - MIN_BOX_PX)
        out[:, lo], out[:, hi] = a, np.clip(b, a + MIN_BOX_PX, size - 0.5)
    return out


def _poisson_quantile(u: float, rate: float) -> int:
    """Smallest k with P(Poisson(rate) <= k) >= u; for a fixed u it never falls as the rate grows."""
    k, p = 0, math.exp(-rate)
    cdf = p
    while cdf < u and p > 0:
        k += 1
        p *= rate / k
        cdf += p
    return k


def false_boxes(n: int, image_size: tuple[int, int], key: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """``n`` false boxes ``[n, 4]`` float64 pixels and their classes ``[n]`` int64, plausible in size,
    shape and position (see ``FALSE_ASPECT``). The first k of n are the k boxes drawn for n = k."""
    h, w = image_size
    u = _rng(key, _FALSE_BOXES).random((n, 5))  # rows are drawn in order, so prefixes are stable
    classes = np.minimum((u[:, 0] * len(CLASS_NAMES)).astype(np.int64), len(CLASS_NAMES) - 1)
    lo, hi = np.log(FALSE_MIN_HEIGHT_PX), np.log(max(h / 3, FALSE_MIN_HEIGHT_PX))
    height = np.exp(lo + u[:, 1] * (hi - lo))
    aspect_lo = np.log([FALSE_ASPECT[int(c)][0] for c in classes])
    aspect_hi = np.log([FALSE_ASPECT[int(c)][1] for c in classes])
    width = np.minimum(height * np.exp(aspect_lo + u[:, 2] * (aspect_hi - aspect_lo)), w)
    x0 = -0.5 + u[:, 3] * (w - width)
    y1 = h / 2 - 0.5 + u[:, 4] * h / 2
    boxes = np.stack([x0, y1 - height, x0 + width, y1], axis=1)
    return valid_boxes(boxes, image_size), classes


def degrade_camera(
    truth: CameraPriors, image_size: tuple[int, int], knobs: OracleKnobs, key: tuple[int, ...]
) -> CameraPriors:
    """One camera's ground-truth priors degraded by ``knobs``, with noise picked by ``key``
    (:func:`noise_key`). Pure: the same arguments give the same result; ``truth`` is not changed.

    Detections are the kept true boxes, in their order, then the false ones (track id 0).
    ``image_size`` is (H, W) pixels.
    """
    boxes = truth.boxes.astype(np.float64)
    if knobs.box_jitter_px > 0:
        noise = np.array([_rng(key, _JITTER, int(t)).standard_normal(4) for t in truth.track_ids]).reshape(-1, 4)
        boxes = valid_boxes(boxes + knobs.box_jitter_px * noise, image_size)
    keep = np.ones(len(boxes), bool)
    if knobs.miss_rate > 0:
        keep = np.array([_rng(key, _MISS, int(t)).random() >= knobs.miss_rate for t in truth.track_ids], bool)
    boxes, classes, track_ids = boxes[keep], truth.classes[keep], truth.track_ids[keep]
    if knobs.false_rate > 0:
        n = _poisson_quantile(_rng(key, _FALSE_COUNT).random(), knobs.false_rate)
        fake_boxes, fake_classes = false_boxes(n, image_size, key)
        boxes = np.concatenate([boxes, fake_boxes])
        classes = np.concatenate([classes, fake_classes])
        track_ids = np.concatenate([track_ids, np.zeros(n, np.int64)])

    semantic = truth.semantic
    if knobs.semantic_blur > 0:
        s = knobs.semantic_blur
        blurred = gaussian_filter(semantic.astype(np.float64), sigma=(0, s, s), mode="nearest")
        semantic = (blurred / blurred.sum(axis=0, keepdims=True)).astype(np.float32)
    depth = truth.depth
    if knobs.depth_noise > 0:
        noise = _rng(key, _DEPTH).standard_normal(depth.shape)
        depth = np.clip(depth * (1.0 + knobs.depth_noise * noise), 0.0, 1.0).astype(np.float32)

    return CameraPriors(
        boxes=boxes.astype(np.float32).reshape(-1, 4),
        classes=classes.astype(np.int64),
        scores=np.full(len(boxes), DETECTION_SCORE, np.float32),
        track_ids=track_ids.astype(np.int64),
        semantic=semantic.copy(),
        depth=depth.copy(),
    )


class OracleSource:
    """A :class:`~model.priors.interface.PriorSource` that derives detections, semantic and depth
    priors from a frame's ground truth (its 2D boxes, instance and depth maps) and degrades them by
    ``knobs``; features come from ``features``, the backbone's extractor (images ``[N_cam, 3, H, W]``
    float in [0, 1] -> one ``[N_cam, C, H / s, W / s]`` tensor per stride in FEATURE_STRIDES).

    ``knobs`` may be replaced between calls: ``source.knobs = dataclasses.replace(source.knobs, ...)``.
    """

    def __init__(self, features: Callable[[torch.Tensor], list[torch.Tensor]], knobs: OracleKnobs | None = None):
        self.features = features
        self.knobs = knobs or OracleKnobs()

    def camera_priors(self, frame: Frame) -> list[CameraPriors]:
        """Degraded priors of each rig camera, in rig order. Needs the frame's dense ground truth."""
        cams = frame.rig.camera_names
        semantic, depth = frame_dense_targets(frame, cams)
        size = _image_size(frame)
        out = []
        for i, cam in enumerate(cams):
            truth = CameraPriors.ground_truth(
                frame.boxes_2d.get(cam, Boxes2D.empty()), semantic[i].numpy(), depth[i].numpy()
            )
            key = noise_key(self.knobs.seed, frame.log_dir.name, frame.index, cam)
            out.append(degrade_camera(truth, size, self.knobs, key))
        return out

    def __call__(self, frame: Frame) -> PriorOutputs:
        cams = frame.rig.camera_names
        images = torch.from_numpy(np.stack([frame.image(cam) for cam in cams]))  # [N_cam, H, W, 3] uint8
        with torch.no_grad():
            features = list(self.features(images.permute(0, 3, 1, 2).float() / 255.0))
        return self.with_features(frame, features)

    def with_features(self, frame: Frame, features: list[torch.Tensor]) -> PriorOutputs:
        """The oracle's priors of ``frame`` around image features computed elsewhere (a cache)."""
        priors = self.camera_priors(frame)
        return PriorOutputs(
            features=features,
            detections=[p.detections() for p in priors],
            semantic=torch.from_numpy(np.stack([p.semantic for p in priors])),
            depth=torch.from_numpy(np.stack([p.depth for p in priors])),
            image_size=_image_size(frame),
        )


def _image_size(frame: Frame) -> tuple[int, int]:
    """(H, W) pixels shared by the rig's cameras (PriorOutputs has one image size)."""
    sizes = {(c.height, c.width) for c in frame.rig.cameras}
    if len(sizes) != 1:
        raise ValueError(f"{frame.log_dir}: the oracle needs cameras of one image size, got {sorted(sizes)}")
    return sizes.pop()


__all__ = [
    "CameraPriors",
    "OracleKnobs",
    "OracleSource",
    "degrade_camera",
    "false_boxes",
    "noise_key",
    "valid_boxes",
]
