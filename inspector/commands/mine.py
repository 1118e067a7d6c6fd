"""``priorlens mine``: the failure index of decoders or results files over a set of logs
(docs/failures.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from inspector.commands.list_flags import add_variants, named_runs, variants_of
from model.errors import UserError


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("mine", help="build the failure index: every object, prediction and frame, what went wrong")
    p.add_argument("positional_logs", nargs="*", metavar="LOGS", help="log folders, or folders that contain logs")
    p.add_argument("--logs", nargs="+", default=None, help="the same, as a flag (either, or both)")
    p.add_argument("--checkpoints", default=None, help="folder of decoders (with its backbone) to index")
    add_variants(p, alone="none of them (only --results and --traces)")
    p.add_argument("--results", nargs="+", default=[], metavar="NAME=FILE.json", help="nuScenes results files")
    p.add_argument(
        "--traces", nargs="+", default=[], metavar="NAME=FILE.safetensors",
        help="trace files of other models (docs/trace-format.md; the backbone of --checkpoints gives the priors)",
    )  # fmt: skip
    p.add_argument("--out", required=True, help="the index folder (Parquet tables, docs/failures.md); '{rank}' "
                   "in it becomes the shard's number")  # fmt: skip
    p.add_argument("--force", action="store_true", help="compute every file again (default: keep what is unchanged)")
    p.add_argument("--workers", type=int, default=1, help="worker processes, one log at a time each (default 1)")
    p.add_argument("--shard", default=None, metavar="K/N",
                   help="index only the logs K, K+N, ... of the list (0 <= K < N); 'env': K and N from "
                   "RANK and WORLD_SIZE (torchrun)")  # fmt: skip
    p.add_argument("--merge", nargs="+", default=None, metavar="INDEX",
                   help="put shards built apart together into --out (no --logs needed)")  # fmt: skip
    p.add_argument("--drop-camera", default=None, metavar="CAMERA", help="what-if: our decoders without that "
                   "camera's 2D boxes")  # fmt: skip
    p.add_argument("--oracle", default=None, metavar="KNOB=VALUE,...", help="what-if: our decoders on the "
                   "ground-truth oracle's priors with these knobs (e.g. depth_noise=0.2; '' for exact)")  # fmt: skip
    p.add_argument("--compare", nargs=2, metavar=("A", "B"), default=None,
                   help="also print what variant B fixed and broke against A, object by object")  # fmt: skip
    p.add_argument("--min-score", type=float, default=0.3, help="the score a find needs in --compare (default 0.3)")
    p.set_defaults(func=run)


def shard_of(text: str | None, environ: dict) -> tuple[int, int]:
    """``--shard``: (K, N); ``env`` reads RANK and WORLD_SIZE as torchrun sets them."""
    if text is None:
        return 0, 1
    if text == "env":
        try:
            k, n = int(environ["RANK"]), int(environ["WORLD_SIZE"])
        except (KeyError, ValueError):
            raise UserError("--shard env: expected RANK and WORLD_SIZE (torchrun sets them)") from None
    else:
        k_text, sep, n_text = text.partition("/")
        if not (sep and k_text.isdigit() and n_text.isdigit()):
            raise UserError(f"--shard: expected K/N like 0/4 or 'env', got {text!r}")
        k, n = int(k_text), int(n_text)
    if not 0 <= k < n:
        raise UserError(f"--shard: expected 0 <= K < N, got {k}/{n}")
    return k, n


def what_if_of(a: argparse.Namespace):
    """The what-ifs of ``--drop-camera`` and ``--oracle`` (None: none)."""
    from model.detector.what_ifs import WhatIf
    from model.priors.oracle import OracleKnobs

    if a.drop_camera is None and a.oracle is None:
        return None
    knobs = None
    if a.oracle is not None:
        values = {}
        for item in filter(None, (part.strip() for part in a.oracle.split(","))):
            name, sep, value = item.partition("=")
            if not sep or name not in OracleKnobs.__dataclass_fields__:
                fields = ", ".join(OracleKnobs.__dataclass_fields__)
                raise UserError(f"--oracle: expected KNOB=VALUE with a knob of {fields}; got {item!r}")
            try:
                values[name] = int(value) if name == "seed" else float(value)
            except ValueError:
                raise UserError(f"--oracle: {name}: expected a number, got {value!r}") from None
        knobs = OracleKnobs(**values)
    return WhatIf(drop_camera=a.drop_camera, oracle=knobs)


def run(a: argparse.Namespace) -> int:
    import os

    from tqdm import tqdm

    from model.data.log import open_logs
    from model.failure_index import FailureIndex, build_index, detector_specs, merge_indexes, read_manifest

    if a.workers < 1:
        raise UserError(f"--workers: expected at least 1, got {a.workers}")
    k, n = shard_of(a.shard, os.environ)
    out = Path(a.out.replace("{rank}", str(k)))
    if out.exists() and not out.is_dir():
        raise UserError(f"--out: {out} exists and is not a folder")
    is_index = (out / "index.json").is_file()
    if out.exists() and not is_index and not a.force:
        raise UserError(f"--out: {out} exists and is not a failure index; pass --force to replace it")
    a.logs = [*(a.logs or []), *a.positional_logs]
    if a.merge is not None:
        if a.logs or a.checkpoints or a.results or a.traces:
            raise UserError("--merge: takes the indexes to merge and --out, nothing to index")
        merge_indexes(a.merge, out)
        print(f"wrote {out}: {len(a.merge)} shards merged")
        return _summary(FailureIndex.open(out), a)
    if not a.logs:
        raise UserError("mine: expected --logs (what to index), or --merge")
    if a.checkpoints is None and not a.results:
        raise UserError("mine: expected --checkpoints or --results (what to index)")
    if a.traces and a.checkpoints is None:
        raise UserError("--traces: a trace file's views need the backbone of --checkpoints")
    what = what_if_of(a)
    if what is not None and a.checkpoints is None:
        raise UserError("--drop-camera/--oracle: what-ifs change our decoders' priors; pass --checkpoints")
    logs = open_logs(a.logs)
    ordinals = list(range(len(logs)))[k::n]
    logs = [logs[i] for i in ordinals]
    if not logs:
        raise UserError(f"--shard {k}/{n}: no log falls to this shard (of {len(ordinals)})")
    results, traces = named_runs(a.results, a.traces)
    variants = []
    if a.checkpoints is not None:
        from model.detector.zoo import available

        variants = variants_of(a.variants, available(a.checkpoints))
    detectors = detector_specs(a.checkpoints, variants, results, traces, what=what)
    if not detectors:
        raise UserError(f"--checkpoints: no decoder in {a.checkpoints} and no --results or --traces")
    if what is not None and a.drop_camera is not None:
        cameras = {c for log in logs for c in log.rig.camera_names}
        if a.drop_camera not in cameras:
            raise UserError(f"--drop-camera: no camera {a.drop_camera!r} in the logs ({', '.join(sorted(cameras))})")
    missing = [v for v in a.compare or [] if v not in detectors]
    if missing:
        raise UserError(f"--compare: no variant {missing[0]!r} among those indexed ({', '.join(detectors)})")
    if is_index and not a.force:
        read_manifest(out)  # an index of another version: one line, nothing replaced
    total = sum(len(log) for log in logs) * len(detectors)
    with tqdm(total=total, unit="frame", desc="mine") as bar:
        built = build_index(
            logs, detectors, out, progress=bar.update, workers=a.workers,
            reuse=None if a.force else out, ordinals=ordinals,
        )  # fmt: skip
    print(f"wrote {out}: {len(detectors)} variants, {sum(len(log) for log in logs)} frames", end="")
    print(f" ({built['computed']} log files computed, {built['reused']} unchanged and kept)")
    for unit in built["units"]:
        for bad in unit.get("skipped", []) if unit["variant"] == next(iter(detectors)) else []:
            print(f"skipped: log {unit['log']!r} frame {bad['frame']}: {bad['error']}")
    return _summary(FailureIndex.open(out), a)


def _summary(index, a: argparse.Namespace) -> int:
    """The breakdown the index holds, per variant and class; with ``--compare``, the changes."""
    from model.detector.error_breakdown import KINDS
    from model.detector.failures import FP_KINDS

    kinds = [f"fp_{k}" for k in FP_KINDS]
    print(
        f"{'variant':<20} {'class':<8} {'objects':>7} {'found':>6} {'4 m':>6}  " + "  ".join(f"{k:>15}" for k in kinds)
    )
    for r in index.breakdown():
        fps = "  ".join(f"{r.get(k) or 0:>15}" for k in kinds)
        print(f"{r['variant']:<20} {r['class']:<8} {r['objects']:>7} {r['found_iou']:>6} {r['found_4m']:>6}  {fps}")
    print("AP at BEV IoU 0.1 and what each kind of error costs (dAP: the AP gained when an oracle fixes it)")
    print(f"{'variant':<20} {'class':<8} {'band':<6} {'AP':>6}  " + "  ".join(f"{k:>12}" for k in KINDS))
    for variant, splits in index.manifest["breakdown"].items():
        for split, figures in (splits or {}).items():
            for c in figures["ap"]:
                cells = "  ".join(_cell(figures[k][c], 12) for k in KINDS)
                print(f"{variant:<20} {c:<8} {split:<6} {_cell(figures['ap'][c], 6)}  {cells}")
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
