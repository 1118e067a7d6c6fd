"""Training our detectors on cached backbone outputs: ``priorlens train``. One training loop
(:func:`fit`) and a recipe per detector: the decoder (:func:`train_detector`, ``--priors ...``)
and the single-camera baseline (:func:`train_single_camera`, ``--model single-camera``).

The backbone is frozen; its outputs per frame come from the :class:`FeatureCache`, so epochs cost
only the decoder. Hungarian matching and the set loss on every block, AdamW (lr 2e-4, weight decay
1e-5) with warm-up and cosine decay, no augmentation (DESIGN.md). ``batch_size`` frames per step
per process: their query sets are padded to the largest and matched frame by frame.

Runs in one process, or under ``torchrun --nproc_per_node=N`` with DistributedDataParallel (gloo
on CPU, nccl on GPU): each process takes every N-th frame and gradients are averaged across them;
process 0 writes the checkpoints. Resumable like the backbone: ``OUT/last`` holds weights,
optimizer moments and the step.
"""

from __future__ import annotations

import os
import typing
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from tqdm import tqdm

from model.checkpoint import checkpoint_paths, load_module_state, read_checkpoint, save_checkpoint
from model.data.domain import rig_record
from model.data.log import Log
from model.detector.decoder import DETECTOR_KIND, DetectorConfig, FrameInputs, PriorDETR3D
from model.detector.interface import camera_tensors
from model.detector.losses import SetCriterion
from model.detector.postprocess import NMS_RADIUS
from model.detector.single_camera import (
    SINGLE_CAMERA_KIND,
    SingleCameraConfig,
    SingleCameraDetector,
    frame_camera_targets,
    single_camera_loss,
)
from model.detector.targets import frame_targets
from model.errors import UserError
from model.training_state import TrainingClock, resume_training_state, save_training_state, warmup_cosine_lr

STATE_KIND = "detector-training-state"
HISTORY_KEYS = ("loss", "epochs", "train_frames", "world_size", "init", "seconds", "machines", "seconds_partial")


@dataclass(frozen=True)
class DetectorTrainConfig:
    """How the decoder is trained. ``target_range``: ground-truth boxes farther than this (BEV,
    metres) or seen by no camera are not targets; ``max_frames``: cap on training frames;
    ``batch_size``: frames per optimizer step and process; ``checkpoint_every``: steps;
    ``priors_source``: where the 2D priors came from (``backbone`` or the ground-truth ``oracle``),
    recorded with the run; ``spare_suppressed``: the class loss spares the unmatched queries that
    the duplicate suppression would remove (``SetCriterion.spare_radius`` at
    ``postprocess.NMS_RADIUS``), measured from the target (``spare_around="target"``) or from the
    query matched to it (``"match"``), with ``spare_radius`` metres per class (``"2.0,0.0"``:
    vehicles only; "" takes ``NMS_RADIUS``); ``init``: a finished checkpoint of the same
    configuration whose weights the run starts from (a fine-tuning stage: fresh optimizer and
    schedule, its history continued; "" trains from scratch)."""

    epochs: int = 12
    batch_size: int = 4
    lr: float = 4e-4
    weight_decay: float = 1e-5
    warmup_steps: int = 100
    seed: int = 0
    max_frames: int = 0
    target_range: float = 60.0
    checkpoint_every: int = 200
    priors_source: str = "backbone"
    spare_suppressed: bool = False
    spare_around: str = "target"
    spare_radius: str = ""
    init: str = ""

    #: Fields added after runs were first written, with the value older run states meant.
    ADDED_FIELDS: typing.ClassVar[dict[str, object]] = {
        "spare_suppressed": False,
        "spare_around": "target",
        "spare_radius": "",
        "init": "",
    }


def spare_radii(text: str, num_classes: int, default: tuple[float, ...]) -> tuple[float, ...]:
    """The sparing radii of ``DetectorTrainConfig.spare_radius``: ``text`` as metres per class
    (``"2.0,0.0"``), or ``default``'s first ``num_classes`` when it is empty. Anything else is a
    ValueError that names what was expected."""
    if not text:
        return tuple(default[:num_classes])
    try:
        radii = tuple(float(r) for r in text.split(","))
    except ValueError:
        radii = ()
    if len(radii) != num_classes or not all(0.0 <= r < 100.0 for r in radii):
        raise ValueError(f"expected {num_classes} comma-separated metres in [0, 100), got {text!r}")
    return radii


def lr_at(step: int, total: int, config: DetectorTrainConfig) -> float:
    return warmup_cosine_lr(step, total, config.lr, config.warmup_steps)


def distributed_context(device: str = "cpu") -> tuple[int, int]:
    """``(rank, world size)``; joins the process group when started by torchrun (nccl for a GPU
    run, each process on the GPU of its local rank; gloo on the CPU)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        if device == "cuda":
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
        dist.init_process_group("nccl" if device == "cuda" else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def training_device(name: str) -> str:
    """``cpu`` or ``cuda`` (the process's GPU under torchrun); a GPU that is not there is a
    one-line error."""
    if name not in ("cpu", "cuda"):
        raise UserError(f"--device: expected cpu or cuda, got {name!r}")
    if name == "cuda" and not torch.cuda.is_available():
        raise UserError("--device: cuda asked for, but torch sees no GPU on this machine")
    return name


def training_frames(logs: list[Log], config: DetectorTrainConfig) -> list[tuple[Log, int]]:
    items = [(log, i) for log in logs for i in range(len(log))]
    if config.max_frames and len(items) > config.max_frames:
        rng = np.random.default_rng(config.seed)
        keep = np.sort(rng.choice(len(items), config.max_frames, replace=False))
        items = [items[k] for k in keep]
    return items


def training_step(
    model, criterion: SetCriterion, optimizer, inputs: list[FrameInputs], targets: list[dict], bf16: bool = False
) -> dict:
    """One optimizer step on a batch of frames (``model`` may be wrapped in DDP); returns the
    losses, detached. ``bf16``: forward and loss under bfloat16 autocast."""
    with torch.autocast(next(model.parameters()).device.type, dtype=torch.bfloat16, enabled=bf16):
        outputs, _ = model(inputs)
        losses = criterion(outputs, targets)
    optimizer.zero_grad(set_to_none=True)
    losses["total"].backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 35.0)
    optimizer.step()
    return {k: v.detach() for k, v in losses.items()}


def batch_inputs(frames, priors_of, lidar: bool, cameras_of: dict, device: str = "cpu") -> list[FrameInputs]:
    """What the decoder reads of each frame, on ``device``; ``cameras_of`` caches the camera
    tensors per rig. Lidar points stay on the CPU, where the ablation draws its queries."""
    for frame in frames:
        if id(frame.rig) not in cameras_of:
            cameras_of[id(frame.rig)] = {k: v.to(device) for k, v in camera_tensors(frame.rig).items()}
    return [
        FrameInputs(
            priors_of(frame).to(device),
            cameras_of[id(frame.rig)],
            torch.from_numpy(frame.lidar()) if lidar else None,
        )
        for frame in frames
    ]


def train_detector(
    logs: list[Log],
    priors_of,
    out: Path,
    config: DetectorConfig,
    train: DetectorTrainConfig = DetectorTrainConfig(),
    progress: bool = True,
    device: str = "cpu",
) -> tuple[Path, PriorDETR3D]:
    """Train (or resume) a decoder; ``priors_of(frame) -> PriorOutputs`` (the feature cache).
    ``device``: ``cpu`` or ``cuda``; a run may resume on another device than it started on.

    Returns the finished checkpoint's weights path and the trained model (on every rank, on the
    CPU).
    """
    torch.manual_seed(train.seed)
    model = PriorDETR3D(config).to(device)
    spare = spare_radii(train.spare_radius, config.num_classes, NMS_RADIUS) if train.spare_suppressed else None
    criterion = SetCriterion(num_classes=config.num_classes, spare_radius=spare, spare_around=train.spare_around)
    criterion = criterion.to(device)
    cameras_of: dict[int, dict] = {}

    def step_fn(ddp, optimizer, frames) -> float:
        inputs = batch_inputs(frames, priors_of, config.priors.lidar, cameras_of, device)
        targets = [frame_targets(frame, train.target_range) for frame in frames]
        return training_step(ddp, criterion, optimizer, inputs, targets)["total"].item()

    # Frames without detections leave the query-prior layers unused: tell DDP not to wait for them.
    return fit(model, DETECTOR_KIND, config, train, logs, out, step_fn, f"train {config.priors.name}", progress, device)


def train_single_camera(
    logs: list[Log],
    priors_of,
    out: Path,
    config: SingleCameraConfig,
    train: DetectorTrainConfig = DetectorTrainConfig(),
    progress: bool = True,
    device: str = "cpu",
) -> tuple[Path, SingleCameraDetector]:
    """Train (or resume) the baseline on the frozen backbone's cached features (``priors_of``, the
    feature cache), in the decoder's training loop (:func:`fit`): same frames, schedule and
    checkpointing. Returns the checkpoint's weights path and the model."""
    torch.manual_seed(train.seed)
    model = SingleCameraDetector(config).to(device)
    cached: dict[tuple[str, int], dict] = {}

    def step_fn(ddp, optimizer, frames) -> float:
        features = [priors_of(f).to(device).features for f in frames]
        shapes = {tuple(level.shape[1:]) for feats in features for level in feats[:1]}
        if len(shapes) > 1:
            raise UserError(f"train: frames of one batch need cameras of one image size, got {sorted(shapes)}")
        levels = [torch.cat([feats[k] for feats in features]) for k in range(config.num_levels)]  # (b * n, c, h, w)
        targets = []
        for f in frames:
            key = (str(f.log_dir), f.index)
            if key not in cached:
                cached[key] = frame_camera_targets(f, config, train.target_range)
            targets.append(cached[key])
        stacked = {k: torch.cat([t[k] for t in targets]).to(device) for k in targets[0]}
        terms = single_camera_loss(ddp(levels), stacked)
        optimizer.zero_grad(set_to_none=True)
        terms["total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 35.0)
        optimizer.step()
        return terms["total"].item()

    return fit(
        model, SINGLE_CAMERA_KIND, config, train, logs, out, step_fn, "train single-camera", progress, device, False
    )


def fit(
    model: torch.nn.Module,
    kind: str,
    config,
    train: DetectorTrainConfig,
    logs: list[Log],
    out: Path,
    step_fn,
    desc: str,
    progress: bool = True,
    device: str = "cpu",
    find_unused: bool = True,
) -> tuple[Path, torch.nn.Module]:
    """The training loop a detector's recipe runs in: AdamW with warm-up and cosine decay over
    ``train.epochs``, the frames of ``logs`` in a seeded order per epoch (each process its share),
    ``step_fn(model, optimizer, frames) -> loss`` for one optimizer step, the resumable state in
    ``OUT/last`` and the finished checkpoint ``OUT/detector`` of ``kind``."""
    rank, world = distributed_context(device)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    optimizer = torch.optim.AdamW(model.parameters(), lr=train.lr, weight_decay=train.weight_decay)
    items = training_frames(logs, train)
    per_rank = len(items) // world
    if per_rank == 0:
        raise UserError(f"train: {len(items)} training frames cannot be shared by {world} processes")
    if train.batch_size < 1:
        raise UserError(f"--batch-size: expected at least 1 frame per step, got {train.batch_size}")
    per_epoch = -(-per_rank // train.batch_size)  # steps; the last batch of an epoch may be smaller
    total = per_epoch * train.epochs
    history: dict = {"loss": [], "epochs": [], "train_frames": len(items), "world_size": world}
    step = 0
    state_kind = STATE_KIND if kind == DETECTOR_KIND else f"{kind}-training-state"
    resumed = resume_training_state(
        out / "last", state_kind, config, model, optimizer, asdict(train), HISTORY_KEYS, train.ADDED_FIELDS
    )
    if resumed is not None:
        step, history = resumed
    elif train.init:
        history.update(start_from(model, kind, config, train.init))
    # A fine-tuning stage counts its steps and epochs on from those of the checkpoint it started from.
    step0, epoch0 = (history["init"]["step"], history["init"]["epoch"]) if history.get("init") else (0, 0)
    clock = TrainingClock(history, device, world)
    ddp = model
    if world > 1:
        ids = [torch.cuda.current_device()] if device == "cuda" else None
        ddp = torch.nn.parallel.DistributedDataParallel(model, device_ids=ids, find_unused_parameters=find_unused)
    bar = tqdm(total=total, initial=step, unit="step", desc=desc, disable=not progress or rank)
    running, count = 0.0, 0
    model.train()
    while step < total:
        epoch = step // per_epoch
        g = torch.Generator().manual_seed(train.seed + epoch0 + epoch)  # the same order on every rank
        order = torch.randperm(len(items), generator=g).tolist()
        mine = order[rank::world][:per_rank]
        batches = [mine[i : i + train.batch_size] for i in range(0, per_rank, train.batch_size)]
        for batch in batches[step - epoch * per_epoch :]:
            frames = [items[k][0].frames[items[k][1]] for k in batch]
            for group in optimizer.param_groups:
                group["lr"] = lr_at(step, total, train)
            running += step_fn(ddp, optimizer, frames)
            step += 1
            count += 1
            bar.update(1)
            if count == 25 or (count and step % per_epoch == 0):  # every 25 steps and at each epoch's end
                at = {"step": step0 + step, "epoch": epoch0 + step / per_epoch}
                history["loss"].append({**at, "total": running / count})
                bar.set_postfix(loss=f"{running / count:.3f}")
                running, count = 0.0, 0
            if rank == 0 and (step % train.checkpoint_every == 0 or step % per_epoch == 0):
                if step % per_epoch == 0:
                    history["epochs"].append({"epoch": epoch0 + step // per_epoch, "step": step0 + step})
                clock.lap()
                save_training_state(out / "last", state_kind, config, model, optimizer, step, asdict(train), history)
            if step >= total:
                break
    bar.close()
    final = out / "detector"
    if rank == 0:
        clock.lap()
        history["train_config"] = asdict(train)
        history["trained_on"] = rig_record(logs)
        save_checkpoint(final, kind, config, model.state_dict(), history)
    if world > 1:
        dist.barrier()
    return checkpoint_paths(final)[0], model.cpu()


def start_from(model: torch.nn.Module, kind: str, config, path: str) -> dict:
    """Load the weights of the finished checkpoint ``path`` (``--init``) into ``model``; it must be
    of ``kind`` and of ``config``. Returns the history the run continues: the checkpoint's losses
    and epochs, its training time and machines, and ``init`` (the checkpoint, its weights' hash,
    its last step and epoch, whether it spared the suppressed queries)."""
    saved, tensors, doc = read_checkpoint(path, kind, type(config))
    meta = checkpoint_paths(path)[1]
    if saved != config:
        raise UserError(f"--init: {meta} is a checkpoint of another configuration than this run's")
    load_module_state(model, tensors, meta)
    before = doc.get("history", {})
    epochs = before.get("epochs") or [{"epoch": 0, "step": 0}]
    sparing = bool(before.get("train_config", {}).get("spare_suppressed", False))
    init = {"checkpoint": str(path), "weights_sha256": doc["weights_sha256"], "spare_suppressed": sparing, **epochs[-1]}
    carried = {k: before[k] for k in ("seconds", "machines") if k in before}  # the stage before counts too
    if "seconds" not in before:  # a checkpoint from before the clock: this stage's time is not all of it
        carried["seconds_partial"] = True
    return {"loss": list(before.get("loss", [])), "epochs": list(before.get("epochs", [])), "init": init} | carried
