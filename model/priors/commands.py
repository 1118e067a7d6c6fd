"""``priorlens train-backbone`` and ``priorlens eval-backbone``: thin shells over training and
evaluation."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from model.atomic import atomic_write_text
from model.data.log import open_logs
from model.errors import UserError
from model.priors.evaluation import evaluate_priors
from model.priors.training import TrainConfig, load_backbone, train_backbone

#: Logs of each preset that eval-backbone generates when none are on disk.
PRESET_LOGS = {"val": 6, "test": 8}
PRESET_FRAMES = 40


def run_train_backbone(a: argparse.Namespace) -> int:
    if a.epochs < 1 or a.lr <= 0 or a.max_frames < 0:
        raise UserError("--epochs, --lr, --max-frames: expected epochs >= 1, lr > 0, max-frames >= 0")
    train_logs = open_logs(a.logs)
    val_logs = open_logs(a.val_logs) if a.val_logs else []
    config = TrainConfig(epochs=a.epochs, lr=a.lr, max_frames=a.max_frames, seed=a.seed)

    def evaluate(model, logs):
        figures = evaluate_priors(model, logs, max_frames=a.val_frames)
        figures.pop("pr_curves")
        return figures

    path = train_backbone(train_logs, Path(a.out), train=config, val_logs=val_logs, evaluate=evaluate)
    print(f"wrote {path}")
    return 0


def preset_logs(presets_dir: Path, preset: str) -> list:
    """The preset's evaluation logs under ``presets_dir/preset``, generated when missing."""
    from model.data.synth.generate import SynthOptions, generate_log, log_name

    folder = presets_dir / preset
    n = PRESET_LOGS[preset]
    missing = [i for i in range(n) if not (folder / log_name(preset, i) / "manifest.json").is_file()]
    for i in missing:
        print(f"generating {preset} log {i + 1}/{n} into {folder}")
        generate_log(preset, i, folder, SynthOptions(frames=PRESET_FRAMES))
    return open_logs([str(folder / log_name(preset, i)) for i in range(n)])


def format_figures(rows: list[tuple[str, dict]]) -> str:
    head = (
        f"{'set':<12} {'frames':>6} {'AP50 vehicle':>12} {'AP50 human':>10} {'mIoU':>6}  "
        f"{'IoU bg/veh/hum':<16} {'depth AbsRel':>12} {'RMSE m':>7}"
    )
    lines = [head, "-" * len(head)]
    for name, f in rows:
        iou = "/".join(f"{v:.2f}" for v in f["iou"].values())
        lines.append(
            f"{name:<12} {f['frames']:>6} {f['ap']['vehicle']:>12.3f} {f['ap']['human']:>10.3f} {f['miou']:>6.3f}  "
            f"{iou:<16} {f['depth_abs_rel']:>12.3f} {f['depth_rmse_m']:>7.2f}"
        )
    return "\n".join(lines)


def run_eval_backbone(a: argparse.Namespace) -> int:
    model, doc = load_backbone(a.checkpoint)
    if a.logs:
        sets = [("logs", open_logs(a.logs))]
    else:
        sets = [(p, preset_logs(Path(a.presets_dir), p)) for p in ("val", "test")]
    rows = [(name, evaluate_priors(model, logs, max_frames=a.max_frames, progress=True)) for name, logs in sets]
    epochs = doc.get("history", {}).get("train_config", {}).get("epochs")
    print(f"backbone {a.checkpoint} (trained {epochs} epochs on {doc.get('history', {}).get('train_frames')} frames)")
    print("2D AP at IoU 0.5 (boxes under 8 px tall or under 20 % visible are ignored); depth within 0.5-60 m")
    print(format_figures(rows))
    if a.json:
        atomic_write_text(a.json, json.dumps({name: f for name, f in rows}, indent=1) + "\n")
        print(f"wrote {a.json}")
    return 0
