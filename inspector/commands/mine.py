"""``priorlens mine``: the failure index of decoders or results files over a set of logs
(docs/failures.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from model.errors import UserError


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("mine", help="build the failure index: every object, prediction and frame, what went wrong")
    p.add_argument("--logs", nargs="+", required=True, help="log folders, or folders that contain logs")
    p.add_argument("--checkpoints", default=None, help="folder of decoders (with its backbone) to index")
    p.add_argument("--variants", default="all", help="'all' (default) or a ';' list like 'none;feat,loc'")
    p.add_argument("--results", nargs="+", default=[], metavar="NAME=FILE.json", help="nuScenes results files")
    p.add_argument(
        "--traces", nargs="+", default=[], metavar="NAME=FILE.safetensors",
        help="trace files of other models (docs/trace-format.md; the backbone of --checkpoints gives the priors)",
    )  # fmt: skip
    p.add_argument("--out", required=True, help="the index folder (Parquet tables, docs/failures.md)")
    p.add_argument("--force", action="store_true", help="replace an existing index")
    p.add_argument("--compare", nargs=2, metavar=("A", "B"), default=None,
                   help="also print what variant B fixed and broke against A, object by object")  # fmt: skip
    p.add_argument("--min-score", type=float, default=0.3, help="the score a find needs in --compare (default 0.3)")
    p.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    from tqdm import tqdm

    from inspector.commands.export import _variants
    from inspector.commands.inspect import named_runs
    from model.data.log import open_logs
    from model.detector.failures import FP_KINDS
    from model.failure_index import FailureIndex, build_index, decoder_detector, results_detector

    out = Path(a.out)
    if out.exists() and not a.force:
        raise UserError(f"--out: {out} exists; pass --force to replace it")
    if out.exists() and not out.is_dir():
        raise UserError(f"--out: {out} exists and is not a folder")
    if a.checkpoints is None and not a.results:
        raise UserError("mine: expected --checkpoints or --results (what to index)")
    if a.traces and a.checkpoints is None:
        raise UserError("--traces: a trace file's views need the backbone of --checkpoints")
    logs = open_logs(a.logs)
    results, traces = named_runs(a.results, a.traces)
    detectors = {}
    if a.checkpoints is not None:
        from model.detector.inspection import Inspection
        from model.detector.results import TraceDetector
        from model.detector.trace_file import read_trace_file
        from model.detector.zoo import available

        variants = _variants(a.variants, list(available(a.checkpoints))) if available(a.checkpoints) else []
        plugged = {name: TraceDetector(read_trace_file(path), logs) for name, path in traces.items()}
        inspection = Inspection(Path(a.checkpoints) / "backbone", a.checkpoints, plugged)
        for v in [*variants, *plugged]:
            detectors[v] = decoder_detector(inspection, v)
    if results:
        from model.data.nuscenes.results import read_results

        for name, path in results.items():
            detectors[name] = results_detector(read_results(path, logs))
    missing = [v for v in a.compare or [] if v not in detectors]
    if missing:
        raise UserError(f"--compare: no variant {missing[0]!r} among those indexed ({', '.join(detectors)})")
    total = sum(len(log) for log in logs) * len(detectors)
    with tqdm(total=total, unit="frame", desc="mine") as bar:
        build_index(logs, detectors, out, progress=bar.update)
    index = FailureIndex.open(out)
    print(f"wrote {out}: {len(detectors)} variants, {sum(len(log) for log in logs)} frames")
    kinds = [f"fp_{k}" for k in FP_KINDS]
    print(
        f"{'variant':<20} {'class':<8} {'objects':>7} {'found':>6} {'4 m':>6}  " + "  ".join(f"{k:>15}" for k in kinds)
    )
    for r in index.breakdown():
        fps = "  ".join(f"{r.get(k) or 0:>15}" for k in kinds)
        print(f"{r['variant']:<20} {r['class']:<8} {r['objects']:>7} {r['found_iou']:>6} {r['found_4m']:>6}  {fps}")
    print("AP at BEV IoU 0.1 and what each kind of error costs (dAP: the AP gained when an oracle fixes it)")
    kinds = ("duplicate", "class", "localisation", "background", "miss")
    print(f"{'variant':<20} {'class':<8} {'AP':>6}  " + "  ".join(f"{k:>12}" for k in kinds))
    for variant, figures in index.manifest["breakdown"].items():
        for c in figures["ap"]:
            cells = "  ".join(_cell(figures[k][c], 12) for k in kinds)
            print(f"{variant:<20} {c:<8} {_cell(figures['ap'][c], 6)}  {cells}")
    if a.compare:
        _print_changes(index, *a.compare, a.min_score)
    return 0


def _print_changes(index, a: str, b: str, min_score: float, shown: int = 10) -> None:
    """What ``b`` fixed and broke against ``a``: the counts, then the first few of each."""
    changed = index.compare(a, b, min_score)
    fixed, broke = len(changed["fixed"]), len(changed["broke"])
    print(f"{b} against {a}, found by a score >= {min_score:g}: fixed {fixed} objects, broke {broke}")
    for what in ("fixed", "broke"):
        for r in changed[what][:shown]:
            where = r["cameras"] or "no camera"
            print(f"  {what} {r['class']} {r['distance']:.0f} m, {r['log']} frame {r['frame']}, {where}")


def _cell(value, width: int) -> str:
    return f"{value:>{width}.3f}" if value is not None else f"{'-':>{width}}"
