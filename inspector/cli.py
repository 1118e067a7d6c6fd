"""The ``priorlens`` command line. Each subcommand is a thin shell over a function elsewhere.

Errors a user can cause (bad files, bad flags) print one line, ``priorlens: error: ...``, and exit
with status 2; no traceback.
"""

from __future__ import annotations

import argparse
import sys

from inspector.export.commands import add_export
from model.errors import UserError


def _add_synth(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("synth", help="generate synthetic multi-camera logs")
    p.add_argument("--preset", choices=["train", "val", "test"], required=True)
    p.add_argument("--logs", type=int, default=1, help="number of logs (default 1)")
    p.add_argument("--frames", type=int, default=40, help="frames per log (default 40)")
    p.add_argument("--seed", type=int, default=0, help="index of the first log within the preset")
    p.add_argument("--out", required=True, help="folder that receives one sub-folder per log")
    p.add_argument("--width", type=int, default=None, help="image width in pixels (default 384)")
    p.add_argument("--height", type=int, default=None, help="image height in pixels (default 224)")
    p.add_argument("--no-dense", action="store_true", help="skip depth and instance maps")
    p.add_argument("--no-lidar", action="store_true", help="skip the lidar sweep")
    p.add_argument("--sample", action="store_true", help="compact storage for committed sample logs")
    p.add_argument("--workers", type=int, default=1, help="logs generated in parallel (default 1)")

    def run(a: argparse.Namespace) -> int:
        from model.data.synth.generate import run_synth_command

        return run_synth_command(a)

    p.set_defaults(func=run)


def _add_info(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="validate a log and print its rig, frames and objects")
    p.add_argument("log", help="a log folder")
    p.add_argument("--quick", action="store_true", help="check the manifest only, not every file")

    def run(a: argparse.Namespace) -> int:
        from inspector.info import run_info

        return run_info(a.log, quick=a.quick)

    p.set_defaults(func=run)


def _add_inspect(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("inspect", help="serve the browser inspector on logs (default: the sample logs)")
    p.add_argument("logs", nargs="*", default=["sample_logs"], help="log folders, or folders that contain logs")
    p.add_argument(
        "--checkpoints",
        default="sample_logs/checkpoints",
        help="folder of decoders, detector-<variant> (default: shipped)",
    )
    p.add_argument("--backbone", default=None, help="backbone checkpoint (default: CHECKPOINTS/backbone)")
    p.add_argument("--no-model", action="store_true", help="show the logs only, without the detector")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1; others print a warning)")
    p.add_argument("--port", type=int, default=8080)

    def run(a: argparse.Namespace) -> int:
        from inspector.app import serve

        return serve(a.logs, None if a.no_model else a.checkpoints, a.backbone, host=a.host, port=a.port)

    p.set_defaults(func=run)


def _add_train_backbone(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train-backbone", help="train the multi-task 2D backbone on logs")
    p.add_argument("--logs", nargs="+", required=True, help="training logs (log folders or folders of logs)")
    p.add_argument("--val-logs", nargs="*", default=[], help="logs evaluated after each epoch")
    p.add_argument("--out", required=True, help="run folder (resumed when it holds an unfinished run)")
    p.add_argument("--epochs", type=int, default=5)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--max-frames", type=int, default=0, help="train on at most this many frames (0 = all)")
    p.add_argument("--val-frames", type=int, default=60, help="validation frames per epoch (default 60)")
    p.add_argument("--seed", type=int, default=0)

    def run(a: argparse.Namespace) -> int:
        from model.priors.commands import run_train_backbone

        return run_train_backbone(a)

    p.set_defaults(func=run)


def _add_eval_backbone(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval-backbone", help="2D AP, semantic mIoU and depth error of a backbone")
    p.add_argument("--checkpoint", required=True, help="backbone checkpoint (NAME, NAME.safetensors or NAME.json)")
    p.add_argument("--logs", nargs="*", default=None, help="logs to evaluate (default: the val and test presets)")
    p.add_argument("--presets-dir", default="data", help="where the val/test preset logs live (made if missing)")
    p.add_argument("--json", default=None, help="also write the figures as JSON to this file")
    p.add_argument("--max-frames", type=int, default=0, help="evaluate at most this many frames per set (0 = all)")

    def run(a: argparse.Namespace) -> int:
        from model.priors.commands import run_eval_backbone

        return run_eval_backbone(a)

    p.set_defaults(func=run)


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the DETR3D decoder with 2D priors (torchrun-ready)")
    p.add_argument("--priors", required=True, help="none, feat, feat,loc, feat,loc,query or feat,lidar")
    p.add_argument("--logs", nargs="+", required=True, help="training logs (log folders or folders of logs)")
    p.add_argument("--out", required=True, help="run folder (resumed when it holds an unfinished run)")
    p.add_argument("--backbone", default="sample_logs/checkpoints/backbone", help="frozen backbone checkpoint")
    p.add_argument("--cache", default="data/cache", help="feature cache folder")
    p.add_argument("--epochs", type=int, default=12)
    p.add_argument("--lr", type=float, default=4e-4)
    p.add_argument("--batch-size", type=int, default=4, help="frames per optimizer step (and process)")
    p.add_argument("--oracle", action="store_true", help="ground-truth 2D priors (the decoder's upper bound)")
    p.add_argument("--max-frames", type=int, default=0, help="train on at most this many frames (0 = all)")
    p.add_argument("--seed", type=int, default=0)

    def run(a: argparse.Namespace) -> int:
        from model.detector.commands import run_train

        return run_train(a)

    p.set_defaults(func=run)


def _add_eval(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="3D AP, smearing and reference coverage of a trained decoder")
    p.add_argument("--checkpoint", required=True, help="detector checkpoint")
    p.add_argument("--logs", nargs="+", required=True, help="logs to evaluate")
    p.add_argument("--backbone", default="sample_logs/checkpoints/backbone", help="backbone checkpoint")
    p.add_argument("--cache", default="data/cache", help="feature cache folder")
    p.add_argument("--json", default=None, help="write the figures as JSON to this file")
    p.add_argument("--dump-predictions", default=None, help="write every frame's predictions and ground truth")
    p.add_argument("--oracle", action="store_true", help="ground-truth 2D priors instead of the backbone's")

    def run(a: argparse.Namespace) -> int:
        from model.detector.commands import run_eval

        return run_eval(a)

    p.set_defaults(func=run)


def _add_cache(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("cache", help="run the backbone once over logs and keep its priors for training and eval")
    p.add_argument("--logs", nargs="+", required=True, help="log folders, or folders that contain logs")
    p.add_argument("--backbone", default="sample_logs/checkpoints/backbone", help="backbone checkpoint")
    p.add_argument("--cache", default="data/cache", help="feature cache folder")

    def run(a: argparse.Namespace) -> int:
        from model.data.log import open_logs
        from model.priors.cache import FeatureCache
        from model.priors.sources import BackboneSource

        cache = FeatureCache(a.cache, BackboneSource(a.backbone))
        computed = cache.build(open_logs(a.logs))
        print(f"{cache.folder}: {computed} frames computed, the rest were cached")
        return 0

    p.set_defaults(func=run)


def _add_diagnose(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("diagnose", help="localisation error along and across camera rays, per band and block")
    p.add_argument("--checkpoints", default="sample_logs/checkpoints", help="folder of shipped decoders")
    p.add_argument("--variants", nargs="*", default=None, help="variants to diagnose (default: all shipped)")
    p.add_argument("--logs", nargs="*", default=None, help="logs to evaluate (default: the test preset)")
    p.add_argument("--backbone", default="sample_logs/checkpoints/backbone", help="backbone checkpoint")
    p.add_argument("--cache", default="data/cache", help="feature cache folder")
    p.add_argument("--presets-dir", default="data", help="where the test preset logs live (made if missing)")
    p.add_argument("--out", default="docs/diagnosis.md")

    def run(a: argparse.Namespace) -> int:
        from pathlib import Path

        from inspector.diagnosis_report import build_diagnosis
        from model.data.log import open_logs
        from model.detector.zoo import available
        from model.errors import UserError
        from model.priors.cache import FeatureCache
        from model.priors.commands import preset_logs
        from model.priors.sources import BackboneSource

        unknown = sorted(set(a.variants or []) - set(available(Path(a.checkpoints))))
        if unknown:
            raise UserError(f"--variants: {', '.join(unknown)} not in {a.checkpoints}")
        logs = open_logs(a.logs) if a.logs else preset_logs(Path(a.presets_dir), "test")
        cache = FeatureCache(a.cache, BackboneSource(a.backbone))
        cache.build(logs)
        build_diagnosis(Path(a.checkpoints), logs, cache, Path(a.out), a.variants)
        print(f"wrote {a.out}")
        return 0

    p.set_defaults(func=run)


def _add_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="regenerate docs/results.md: the paper's tables and figures")
    p.add_argument(
        "--checkpoints",
        default="sample_logs/checkpoints",
        help="folder of shipped decoders (default: sample_logs/checkpoints)",
    )
    p.add_argument("--logs", nargs="*", default=None, help="logs to evaluate (default: the test preset)")
    p.add_argument("--backbone", default="sample_logs/checkpoints/backbone", help="backbone checkpoint")
    p.add_argument("--cache", default="data/cache", help="feature cache folder")
    p.add_argument("--presets-dir", default="data", help="where the test preset logs live (made if missing)")
    p.add_argument("--out", default="docs/results.md")

    def run(a: argparse.Namespace) -> int:
        from pathlib import Path

        from inspector.report import build_report
        from model.data.log import open_logs
        from model.priors.cache import FeatureCache
        from model.priors.commands import preset_logs
        from model.priors.sources import BackboneSource

        logs = open_logs(a.logs) if a.logs else preset_logs(Path(a.presets_dir), "test")
        cache = FeatureCache(a.cache, BackboneSource(a.backbone))
        cache.build(logs)
        build_report(Path(a.checkpoints), logs, cache, Path(a.out))
        print(f"wrote {a.out}")
        return 0

    p.set_defaults(func=run)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="priorlens", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    _add_synth(sub)
    _add_info(sub)
    _add_inspect(sub)
    _add_train_backbone(sub)
    _add_eval_backbone(sub)
    _add_train(sub)
    _add_eval(sub)
    _add_cache(sub)
    add_export(sub)
    _add_report(sub)
    _add_diagnose(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as e:
        print(f"priorlens: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
