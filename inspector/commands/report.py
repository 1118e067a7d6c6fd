"""``priorlens report`` (the paper's tables, docs/results.md) and ``priorlens diagnose`` (where
the localisation error lies, docs/diagnosis.md)."""

from __future__ import annotations

import argparse

from inspector.commands.list_flags import add_variants, variants_of
from model.detector.zoo import SHIPPED


def add(sub: argparse._SubParsersAction) -> None:
    add_report(sub)
    add_diagnose(sub)


def _add_test_logs(p: argparse.ArgumentParser) -> None:
    p.add_argument("--logs", nargs="*", default=None, help="logs to evaluate (default: the test preset)")
    p.add_argument("--backbone", default=str(SHIPPED / "backbone"), help="backbone checkpoint")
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
    p.add_argument("--checkpoints", default=str(SHIPPED), help=f"folder of shipped decoders (default: {SHIPPED})")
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
    p.add_argument("--checkpoints", default=str(SHIPPED), help=f"folder of shipped decoders (default: {SHIPPED})")
    add_variants(p)
    _add_test_logs(p)
    p.add_argument("--out", default="docs/diagnosis.md")
    p.set_defaults(func=run_diagnose)


def run_diagnose(a: argparse.Namespace) -> int:
    from pathlib import Path

    from inspector.diagnosis_report import build_diagnosis
    from model.detector.zoo import available

    variants = variants_of(a.variants, available(Path(a.checkpoints)))
    logs, cache = _test_logs(a)
    build_diagnosis(Path(a.checkpoints), logs, cache, Path(a.out), variants)
    print(f"wrote {a.out}")
    return 0
