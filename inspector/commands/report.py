"""``priorlens report`` (the paper's tables, docs/results.md) and ``priorlens diagnose`` (where
the localisation error lies, docs/diagnosis.md)."""

from __future__ import annotations

import argparse


def add(sub: argparse._SubParsersAction) -> None:
    add_report(sub)
    add_diagnose(sub)


def _add_test_logs(p: argparse.ArgumentParser) -> None:
    p.add_argument("--logs", nargs="*", default=None, help="logs to evaluate (default: the test preset)")
    p.add_argument("--backbone", default="sample_logs/checkpoints/backbone", help="backbone checkpoint")
    p.add_argument("--cache", default="data/cache", help="feature cache folder")
    p.add_argument("--presets-dir", default="data", help="where the test preset logs live (made if missing)")


def _test_logs(a: argparse.Namespace):
    """The logs to evaluate (``--logs``, or the test preset, generated when missing) and the
    feature cache of their backbone priors, filled."""
    from pathlib import Path

    from model.data.log import open_logs
    from model.data.synth.generate import preset_logs
    from model.priors.cache import FeatureCache
    from model.priors.sources import BackboneSource

    logs = open_logs(a.logs) if a.logs else preset_logs(Path(a.presets_dir), "test")
    cache = FeatureCache(a.cache, BackboneSource(a.backbone))
    cache.build(logs)
    return logs, cache


def add_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="regenerate docs/results.md: the paper's tables and figures")
    p.add_argument(
        "--checkpoints",
        default="sample_logs/checkpoints",
        help="folder of shipped decoders (default: sample_logs/checkpoints)",
    )
    _add_test_logs(p)
    p.add_argument("--out", default="docs/results.md")
    p.set_defaults(func=run_report)


def run_report(a: argparse.Namespace) -> int:
    from pathlib import Path

    from inspector.report import build_report

    logs, cache = _test_logs(a)
    build_report(Path(a.checkpoints), logs, cache, Path(a.out))
    print(f"wrote {a.out}")
    return 0


def add_diagnose(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("diagnose", help="localisation error along and across camera rays, per band and block")
    p.add_argument("--checkpoints", default="sample_logs/checkpoints", help="folder of shipped decoders")
    p.add_argument("--variants", nargs="*", default=None, help="variants to diagnose (default: all shipped)")
    _add_test_logs(p)
    p.add_argument("--out", default="docs/diagnosis.md")
    p.set_defaults(func=run_diagnose)


def run_diagnose(a: argparse.Namespace) -> int:
    from pathlib import Path

    from inspector.diagnosis_report import build_diagnosis
    from model.detector.zoo import available
    from model.errors import UserError

    unknown = sorted(set(a.variants or []) - set(available(Path(a.checkpoints))))
    if unknown:
        raise UserError(f"--variants: {', '.join(unknown)} not in {a.checkpoints}")
    logs, cache = _test_logs(a)
    build_diagnosis(Path(a.checkpoints), logs, cache, Path(a.out), a.variants)
    print(f"wrote {a.out}")
    return 0
