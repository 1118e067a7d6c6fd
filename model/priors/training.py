"""Training the multi-task backbone on logs: ``priorlens train-backbone``.

Targets come from the logs' ground truth: CenterNet heat maps, sizes and offsets from the per-camera
2D boxes of the visible part, soft semantic maps from the instance ids, normalised depth from the
z-depth maps. AdamW with linear warm-up and cosine decay; one frame (all its cameras) per step.

Training is resumable: ``OUT/last.{safetensors,json}`` holds the weights, the optimizer moments and
the step, written atomically every ``checkpoint_every`` steps and at the end of each epoch; the
finished model is ``OUT/backbone.{safetensors,json}`` with the training history.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from model.checkpoint import build_for_weights, checkpoint_paths, read_checkpoint, save_checkpoint
from model.data.codecs import reduction
from model.data.domain import rig_record
from model.data.log import Log, open_logs
from model.errors import UserError
from model.priors.backbone import BackboneConfig, MultiTaskBackbone
from model.priors.heatmap import encode_targets
from model.priors.interface import MAP_STRIDE
from model.priors.losses import backbone_loss
from model.priors.targets import frame_dense_targets
from model.training_state import TrainingClock, resume_training_state, save_training_state, warmup_cosine_lr

BACKBONE_KIND = "backbone"
STATE_KIND = "backbone-training-state"
HISTORY_KEYS = ("loss", "epochs", "train_frames", "seconds", "machines")


@dataclass(frozen=True)
class TrainConfig:
    """How the backbone is trained. ``min_box_height``/``min_box_width``: 2D boxes smaller than
    this (pixels) are not trained on; ``max_frames``: cap on the training frames (0 = all)."""

    epochs: int = 5
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 200
    seed: int = 0
    max_frames: int = 0
    min_box_height: float = 4.0
    min_box_width: float = 2.0
    checkpoint_every: int = 200
    loss_weights: dict = field(
        default_factory=lambda: {
            "heatmap": 1.0,
            "size": 0.5,
            "offset": 1.0,
            "semantic": 1.0,
            "depth": 5.0,
            "semantic_class_weights": [1.0, 2.0, 4.0],
        }
    )


def check_one_image_size(rig, where) -> None:
    """A one-line error unless every camera of ``rig`` has the same image size: the backbone runs
    on one batch of the rig's cameras."""
    sizes = {(c.width, c.height) for c in rig.cameras}
    if len(sizes) > 1:
        each = ", ".join(f"{c.name} {c.width}x{c.height}" for c in rig.cameras)
        raise UserError(
            f"{where}: the backbone needs cameras of one image size, this rig has {each} "
            "(without a model, --no-model, the log opens)"
        )


def frame_images(frame, cameras: tuple[str, ...], size: tuple[int, int] | None = None) -> torch.Tensor:
    """The frame's camera images ``[N_cam, 3, H, W]`` uint8 (:func:`check_one_image_size`), or
    scaled to ``size`` (H, W) by area averaging."""
    check_one_image_size(frame.rig, frame.log_dir)
    if size is None:
        images = [frame.image(c) for c in cameras]
    else:  # decoded smaller where the JPEG allows (in its DCT), then scaled the rest of the way
        camera = frame.rig.camera(cameras[0])
        reduce = reduction(camera.width, camera.height, (size[1], size[0]))
        images = [frame.image(c, reduce) for c in cameras]
        images = [cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_AREA) for img in images]
    return torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).contiguous()


def detection_targets(frame, cameras: tuple[str, ...], min_height: float, min_width: float) -> dict:
    """Stacked CenterNet targets ``[N_cam, ...]`` from the frame's 2D boxes."""
    per_cam = []
    for cam_name in cameras:
        cam = frame.rig.camera(cam_name)
        b = frame.boxes_2d.get(cam_name)
        if b is None or not len(b):
            boxes, classes = np.zeros((0, 4)), np.zeros(0, np.int64)
        else:
            wh = b.xyxy[:, 2:] - b.xyxy[:, :2]
            keep = (wh[:, 1] >= min_height) & (wh[:, 0] >= min_width)
            boxes, classes = b.xyxy[keep], b.classes[keep]
        per_cam.append(encode_targets(boxes, classes, (cam.height, cam.width), stride=MAP_STRIDE))
    return {k: torch.stack([t[k] for t in per_cam]) for k in per_cam[0]}


class BackboneFrames(Dataset):
    """One item per frame: ``images`` [N_cam, 3, H, W] uint8 and the head targets."""

    def __init__(self, logs: list[Log], config: TrainConfig):
        self.items = [(log, i) for log in logs for i in range(len(log))]
        if config.max_frames:
            rng = np.random.default_rng(config.seed)
            keep = np.sort(rng.choice(len(self.items), min(config.max_frames, len(self.items)), replace=False))
            self.items = [self.items[k] for k in keep]
        self.config = config

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, k: int) -> dict:
        log, i = self.items[k]
        frame = log.frames[i]
        cams = log.rig.camera_names
        semantic, depth = frame_dense_targets(frame, cams)
        out = detection_targets(frame, cams, self.config.min_box_height, self.config.min_box_width)
        out.update(images=frame_images(frame, cams), semantic=semantic, depth=depth)
        return out


def _collate(items: list[dict]) -> dict:
    return {k: torch.cat([it[k] for it in items]) for k in items[0]}


def lr_at(step: int, total: int, config: TrainConfig) -> float:
    return warmup_cosine_lr(step, total, config.lr, config.warmup_steps)


def train_backbone(
    train_logs: list[Log],
    out: Path,
    config: BackboneConfig = BackboneConfig(),
    train: TrainConfig = TrainConfig(),
    val_logs: list[Log] | None = None,
    evaluate=None,
    progress: bool = True,
) -> Path:
    """Train (or resume training) a backbone; returns the path of the finished checkpoint.

    ``evaluate(model, val_logs) -> dict`` runs after each epoch when given; its figures go into
    the history next to the running losses.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(train.seed)
    model = MultiTaskBackbone(config)
    optimizer = torch.optim.AdamW(model.parameters(), lr=train.lr, weight_decay=train.weight_decay)
    data = BackboneFrames(train_logs, train)
    if not len(data):
        raise UserError("train-backbone: the training logs hold no frames")
    steps_per_epoch = len(data)
    total = steps_per_epoch * train.epochs
    history: dict = {"loss": [], "epochs": [], "train_frames": len(data)}
    step = 0
    resumed = resume_training_state(out / "last", STATE_KIND, config, model, optimizer, asdict(train), HISTORY_KEYS)
    if resumed is not None:
        step, history = resumed
    clock = TrainingClock(history)
    generator = torch.Generator().manual_seed(train.seed)
    bar = tqdm(total=total, initial=step, unit="frame", desc="train-backbone", disable=not progress)
    running: dict[str, float] = {}
    window = 0
    while step < total:
        epoch = step // steps_per_epoch
        # Each epoch visits the frames in a fixed order per (seed, epoch), so a resumed run sees
        # the same sequence; the first ``skip`` frames were done before the interruption.
        order = torch.randperm(len(data), generator=generator.manual_seed(train.seed + epoch)).tolist()
        skip = step - epoch * steps_per_epoch
        loader = DataLoader(
            torch.utils.data.Subset(data, order[skip:]),
            batch_size=1,
            collate_fn=_collate,
            num_workers=1,
            persistent_workers=False,
        )
        model.train()
        for batch in loader:
            for group in optimizer.param_groups:
                group["lr"] = lr_at(step, total, train)
            images = batch.pop("images").float() / 255.0
            losses = backbone_loss(model(images), batch, train.loss_weights)
            optimizer.zero_grad(set_to_none=True)
            losses["total"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            optimizer.step()
            step += 1
            for k, v in losses.items():
                running[k] = running.get(k, 0.0) + v.item()
            window += 1
            bar.update(1)
            if step % 50 == 0:  # a resumed run's first window may hold fewer steps
                mean = {k: v / window for k, v in running.items()}
                history["loss"].append({"step": step, "lr": lr_at(step, total, train), **mean})
                bar.set_postfix(loss=f"{mean['total']:.3f}")
                running, window = {}, 0
            if step % train.checkpoint_every == 0 or step % steps_per_epoch == 0:
                if step % steps_per_epoch == 0:
                    record = {"epoch": step // steps_per_epoch, "step": step}
                    if evaluate is not None and val_logs:
                        model.eval()
                        record.update(evaluate(model, val_logs))
                        model.train()
                    history["epochs"].append(record)
                clock.lap()
                save_training_state(out / "last", STATE_KIND, config, model, optimizer, step, asdict(train), history)
            if step >= total:
                break
    bar.close()
    clock.lap()
    history["train_config"] = asdict(train)
    history["trained_on"] = rig_record(train_logs)
    final = out / "backbone"
    save_checkpoint(final, BACKBONE_KIND, config, model.state_dict(), history)
    return checkpoint_paths(final)[0]


def load_backbone(path: str | Path) -> tuple[MultiTaskBackbone, dict]:
    """A trained backbone in eval mode, and its checkpoint document (config, history)."""
    config, tensors, doc = read_checkpoint(path, BACKBONE_KIND, BackboneConfig)
    model = build_for_weights(lambda: MultiTaskBackbone(config), tensors, checkpoint_paths(path)[0])
    return model.eval(), doc


__all__ = ["BackboneFrames", "TrainConfig", "load_backbone", "open_logs", "train_backbone"]
