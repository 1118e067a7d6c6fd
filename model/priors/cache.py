"""A cache of the frozen backbone's outputs, one safetensors file per frame, in float16.

The decoder trains for many epochs on the same frames; running the CNN once per frame and reading
its outputs back is much cheaper than running it every epoch. The cache is keyed by the backbone
checkpoint's weights hash (with the detection thresholds, a format version and the backbone's
precision): a new checkpoint gets a new folder, so stale outputs are never read::

    ROOT/<key>/<log name>-<manifest hash>/<frame index>.safetensors
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors
from tqdm import tqdm

from model.atomic import atomic_write_bytes
from model.data.log import Frame, Log
from model.priors.interface import Detections2D, PriorOutputs
from model.priors.sources import MAX_DETECTIONS, MIN_SCORE, BackboneSource

#: Bumped when what is stored changes; part of the key, with the decoding thresholds.
CACHE_VERSION = 1


def _manifest_hash(log_dir: Path) -> str:
    return hashlib.sha256((log_dir / "manifest.json").read_bytes()).hexdigest()[:12]


def pack_priors(priors: PriorOutputs) -> dict[str, torch.Tensor]:
    """Flatten priors into named tensors (maps and features in float16)."""
    out = {f"features.{i}": f.half() for i, f in enumerate(priors.features)}
    out["semantic"] = priors.semantic.half()
    out["depth"] = priors.depth.half()
    out["image_size"] = torch.tensor(priors.image_size)
    for c, det in enumerate(priors.detections):
        out[f"det.{c}.boxes"] = det.boxes.float()
        out[f"det.{c}.classes"] = det.classes.long()
        out[f"det.{c}.scores"] = det.scores.float()
    return out


def unpack_priors(t: dict[str, torch.Tensor]) -> PriorOutputs:
    """Inverse of :func:`pack_priors`; maps and features come back as float32."""
    n_levels = sum(1 for k in t if k.startswith("features."))
    n_cams = t["semantic"].shape[0]
    return PriorOutputs(
        features=[t[f"features.{i}"].float() for i in range(n_levels)],
        detections=[
            Detections2D(t[f"det.{c}.boxes"], t[f"det.{c}.classes"], t[f"det.{c}.scores"]) for c in range(n_cams)
        ],
        semantic=t["semantic"].float(),
        depth=t["depth"].float(),
        image_size=tuple(int(v) for v in t["image_size"]),
    )


class FeatureCache:
    """Backbone outputs per frame, computed on first use and read back afterwards."""

    def __init__(self, root: str | Path, source: BackboneSource):
        self.source = source
        key = f"{source.document['weights_sha256']}:{MAX_DETECTIONS}:{MIN_SCORE}:{CACHE_VERSION}"
        if source.precision != "float32":  # a folder of its own; float32 keeps the folders it had
            key += f":{source.precision}"
        self.root = Path(root)
        self.folder = self.root / hashlib.sha256(key.encode()).hexdigest()[:16]

    def path(self, frame: Frame) -> Path:
        log_dir = Path(frame.log_dir)
        return self.folder / f"{log_dir.name}-{_manifest_hash(log_dir)}" / f"{frame.index:06d}.safetensors"

    def __call__(self, frame: Frame) -> PriorOutputs:
        path = self.path(frame)
        if path.is_file():
            try:
                return unpack_priors(load_safetensors(path.read_bytes()))
            except (SafetensorError, KeyError, ValueError):
                pass  # a damaged entry is recomputed below
        priors = self.source(frame)
        atomic_write_bytes(path, save_safetensors(pack_priors(priors)))
        return priors

    def build(self, logs: list[Log], progress: bool = True) -> int:
        """Fill the cache for every frame of ``logs``; returns how many frames were computed."""
        computed = 0
        frames = [fr for log in logs for fr in log.frames]
        for frame in tqdm(frames, unit="frame", desc="feature cache", disable=not progress):
            if not self.path(frame).is_file():
                self(frame)
                computed += 1
        return computed

    def prune(self) -> list[Path]:
        """Delete the folders of other checkpoints; returns what was removed."""
        removed = []
        if self.root.is_dir():
            for p in self.root.iterdir():
                if p.is_dir() and p != self.folder:
                    shutil.rmtree(p)
                    removed.append(p)
        return removed
