"""``priorlens train-backbone`` and ``priorlens eval-backbone``: the multi-task 2D backbone."""

from __future__ import annotations

import argparse
from pathlib import Path

from model.errors import UserError


def add(sub: argparse._SubParsersAction) -> None:
    add_train_backbone(sub)
    add_eval_backbone(sub)


def add_train_backbone(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train-backbone", help="train the multi-task 2D backbone on logs")
    p.add_argument("--logs", nargs="+", required=True, help="training logs (log folders or folders of logs)")
    p.add_argument("--val-logs", nargs="*", default=[], help="logs evaluated after each epoch")
    p.add_argument("--out", required=True, help="run folder (resumed when it holds an unfinished run)")
    p.add_argument("--epochs", type=int, default=5)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--max-frames", type=int, default=0, help="train on at most this many frames (0 = all)")
    p.add_argument("--val-frames", type=int, default=60, help="validation frames per epoch (default 60)")
    p.add_argument("--seed", type=int, default=0)

    p.set_defaults(func=run_train_backbone)


def run_train_backbone(a: argparse.Namespace) -> int:
    from model.data.log import open_logs
    from model.priors.evaluation import evaluate_priors
    from model.priors.training import TrainConfig, train_backbone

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


def add_eval_backbone(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval-backbone", help="2D AP, semantic mIoU and depth error of a backbone")
    p.add_argument("--checkpoint", required=True, help="backbone checkpoint (NAME, NAME.safetensors or NAME.json)")
    p.add_argument("--logs", nargs="*", default=None, help="logs to evaluate (default: the val and test presets)")
    p.add_argument("--presets-dir", default="data", help="where the val/test preset logs live (made if missing)")
    p.add_argument("--json", default=None, help="also write the figures as JSON to this file")
    p.add_argument("--max-frames", type=int, default=0, help="evaluate at most this many frames per set (0 = all)")

    p.set_defaults(func=run_eval_backbone)


def run_eval_backbone(a: argparse.Namespace) -> int:
    from model.atomic import atomic_write_json
    from model.data.log import open_logs
    from model.data.synth.generate import preset_logs
    from model.priors.evaluation import evaluate_priors
    from model.priors.training import load_backbone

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
        atomic_write_json(a.json, {name: f for name, f in rows})
        print(f"wrote {a.json}")
    return 0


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
