"""``priorlens export``: recordings, video or the static site of logs under some variants
(docs/exports.md)."""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

from inspector.commands.detector import add_precision
from inspector.commands.list_flags import add_variants, named_runs, variants_of
from inspector.export.formats import FORMATS, INDEX, LOGS, REELS, names_the_file, output_paths
from model.detector.zoo import SHIPPED
from model.errors import UserError


def run_export(a: argparse.Namespace) -> int:
    from tqdm import tqdm

    from model.data.log import open_logs
    from model.detector.inspection import Inspection
    from model.detector.zoo import available

    fmt = FORMATS[a.format]
    logs = open_logs(a.logs)
    if a.failures is not None or fmt.reads == INDEX:
        if a.frames is not None:
            raise UserError("--frames: not with --failures INDEX (a reel takes the frames of its failures)")
        if a.traces:
            raise UserError("--traces: not with --failures INDEX (a reel runs a decoder or a --results file)")
        return _export_failures(a, logs)
    given = (("--top", a.top), ("--variant", a.variant), ("--kind", a.kind))
    reel_flags = [flag for flag, value in given if value is not None]
    if reel_flags:
        raise UserError(f"{reel_flags[0]}: only with --failures INDEX (a reel of its worst failures)")
    plugged = _plugged(a, logs) if fmt.reads != LOGS else {}  # by the whole logs: a file may hold every frame
    if a.frames is not None:
        logs = [clip(log, a.frames) for log in logs]
    if fmt.reads == LOGS:
        if a.results or a.traces:
            raise UserError(f"--{'results' if a.results else 'traces'}: --format {fmt.name} writes the logs alone")
        return _export_logs_alone(fmt, logs, Path(a.out), a.force)
    found = list(available(a.checkpoints)) if Path(a.checkpoints).is_dir() else []
    decoders = variants_of(a.variants, found)
    variants = decoders + list(plugged)
    backbone = a.backbone or Path(a.checkpoints) / "backbone"
    # This process runs nothing else while it exports: its frames may be computed in forked workers.
    checkpoints = a.checkpoints if found else {}
    inspection = (
        Inspection(backbone, checkpoints, plugged, precision=a.backbone_precision, frame_processes=True)
        if variants
        else None
    )
    out = Path(a.out)
    if out.exists() and not out.is_dir() and not names_the_file(fmt, out):
        raise UserError(f"--out: {out} exists and is not a folder")
    existing = [p for p in output_paths(a.format, [log.name for log in logs], variants, out) if p.exists()]
    if existing and not a.force:
        raise UserError(f"--out: {existing[0]} exists; pass --force to overwrite")
    frames = sum(len(log) for log in logs) * max(1, len(variants) if fmt.per_variant else 1)
    tqdm.monitor_interval = 0  # no monitor thread: the frames may be computed in forked workers
    start = time.perf_counter()
    with tqdm(total=frames, unit="frame", desc=f"export {a.format}") as bar:
        written = fmt.exporter()(logs, inspection, variants, out, progress=lambda: bar.update(1))
    for path in written:
        print(f"wrote {path}")
    ran = ("the backbone and decoders" if decoders else "the backbone") if inspection is not None else None
    print(rate_line(frames, time.perf_counter() - start, ran))
    return 0


def frame_range(text: str) -> slice:
    """``--frames START:END``: the frames at positions START to END - 1 of each log (either end may
    be left out: ``:30``, ``100:``), as a slice."""
    start, sep, end = text.partition(":")
    try:
        if not sep:
            raise ValueError
        first, last = (int(start) if start else None), (int(end) if end else None)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:END (positions, like 0:30 or 100:), got {text!r}") from None
    if (first is not None and first < 0) or (last is not None and last < 0):
        raise argparse.ArgumentTypeError(f"expected positions of 0 or more, got {text!r}")
    return slice(first, last)


def clip(log, frames: slice):
    """``log`` with only the frames of ``--frames`` (one line where none is left)."""
    kept = log.frames[frames]
    if not kept:
        raise UserError(f"--frames: {log.path} has {len(log)} frames, none at {frames.start or 0}:{frames.stop or ''}")
    return dataclasses.replace(log, frames=kept)


def rate_line(frames: int, seconds: float, ran: str | None) -> str:
    """What an export says of its speed: the frames written, the time, the rate and which networks
    ran for them (``ran`` None: none, as for the logs alone or results files without views)."""
    rate = frames / seconds if seconds > 0 else float("inf")
    what = f"ran {ran} on every frame" if ran else "no model run"
    return f"exported {frames} frames in {seconds:.1f} s: {rate:.1f} frames/s ({what})"


def _plugged(a: argparse.Namespace, logs) -> dict:
    """The detectors of ``--results NAME=FILE`` and ``--traces NAME=FILE``, by their names, each
    opened by its kind (model.detector.kinds) over ``logs``: exported as one more variant each."""
    from model.detector.kinds import files_by_kind, open_files

    results, traces = named_runs(a.results, a.traces)
    return open_files(files_by_kind(results=results, traces=traces), logs)


def _export_logs_alone(fmt, logs, out: Path, force: bool) -> int:
    """The logs alone (no variants) into the folder ``out`` (a nuScenes dataroot)."""
    from tqdm import tqdm

    if out.exists() and not out.is_dir():
        raise UserError(f"--out: {out} exists and is not a folder")
    if out.exists() and any(out.iterdir()) and not force:
        raise UserError(f"--out: {out} is not empty; pass --force to replace it")
    frames = sum(len(log) for log in logs)
    start = time.perf_counter()
    with tqdm(total=frames, unit="frame", desc=f"export {fmt.name}") as bar:
        fmt.exporter()(logs, out, progress=lambda: bar.update(1))
    print(f"wrote {out} ({fmt.what}, {len(logs)} logs)")
    print(rate_line(frames, time.perf_counter() - start, None))
    return 0


def _export_failures(a: argparse.Namespace, logs) -> int:
    """``--failures INDEX``: a reel of its worst failures (the formats of :data:`REELS`), or its
    tables (csv)."""
    from tqdm import tqdm

    from inspector.export.failure_csv import csv_paths
    from inspector.export.failure_reel import failure_steps, reel_name
    from model.detector.failures import FP_KINDS, MISSED
    from model.failure_index import FailureIndex

    fmt = FORMATS[a.format]
    tables = [f.name for f in FORMATS.values() if f.reads == INDEX]
    if a.failures is None:
        raise UserError(f"--format {fmt.name}: writes {fmt.what}; pass --failures INDEX")
    if fmt.reel is None and fmt.reads != INDEX:
        raise UserError(
            f"--failures: a reel is {' or '.join(REELS)} and the tables {' or '.join(tables)}, not {fmt.name}"
        )
    try:
        index = FailureIndex.open(a.failures, logs)
    except UserError as e:
        raise UserError(f"--failures: {e}") from None
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out: {out} exists and is not a folder")
    if fmt.reads == INDEX:
        _refuse_existing(csv_paths(out), a.force)
        for path in fmt.exporter()(index, out):
            print(f"wrote {path}")
        return 0
    variants = [v.get("name") for v in index.manifest.get("variants", []) if isinstance(v, dict)]
    variant = a.variant if a.variant is not None else (variants[0] if variants else None)
    if variant not in variants:
        raise UserError(f"--variant: {variant!r} is not a variant of the index ({', '.join(map(repr, variants))})")
    kind = a.kind if a.kind is not None else MISSED
    if kind not in (MISSED, *FP_KINDS):
        raise UserError(f"--kind: expected {MISSED} or one of {', '.join(FP_KINDS)}, not {kind!r}")
    top = 10 if a.top is None else a.top
    if top < 1:
        raise UserError(f"--top: expected at least 1 failure, got {top}")
    path = out / reel_name(variant, kind, fmt.suffix)
    _refuse_existing([path], a.force)
    run = _frame_run(a, logs, variant, index)
    rows = index.worst_failures(variant, kind, logs=[log.name for log in logs], limit=top)
    if not rows:
        raise UserError(f"--kind: variant {variant!r} has no {kind} failures in these logs")
    out.mkdir(parents=True, exist_ok=True)
    with tqdm(total=len(rows), unit="failure", desc=f"export {a.format} failures") as bar:
        fmt.reel_writer()(failure_steps(rows, logs, run, str(index.path)), path, progress=lambda: bar.update(1))
    print(f"wrote {path} ({len(rows)} {kind} failures of {variant}, the worst first)")
    return 0


def _frame_run(a: argparse.Namespace, logs, variant: str, index):
    """How a reel runs ``variant`` on a failure's frame as the index did: its ``--results`` file,
    or its decoder under ``--checkpoints`` (the backbone in float32, as ``mine`` runs it); one
    line when the index was built from other files (``FailureIndex.check_keys``)."""
    from model.failure_index import DetectorSpec, decoder_detector, results_detector

    variants = [v.get("name") for v in index.manifest.get("variants", []) if isinstance(v, dict)]
    results, _ = named_runs(a.results or [], [])
    foreign = next((name for name in results if name not in variants), None)
    if foreign is not None:
        raise UserError(f"--results: {foreign!r} is not a variant of the index ({', '.join(map(repr, variants))})")
    if variant in results:
        from model.data.nuscenes.results import read_results

        detect = results_detector(read_results(results[variant], logs))
        _check_key(index, variant, DetectorSpec("results", str(results[variant])))
        return lambda frame: (*detect(frame), None)
    from model.detector.zoo import available

    if not Path(a.checkpoints).is_dir() or variant not in available(a.checkpoints):
        raise UserError(
            f"--variant: the reel runs {variant!r} again and finds no decoder of it in {a.checkpoints}; "
            f"pass --checkpoints, or --results {variant}=FILE.json for a results file's variant"
        )
    from model.detector.inspection import Inspection

    backbone = str(a.backbone or Path(a.checkpoints) / "backbone")
    inspection = Inspection(backbone, a.checkpoints, precision="float32")
    _check_key(index, variant, DetectorSpec("decoder", str(a.checkpoints), variant, backbone))
    detect = decoder_detector(inspection, variant)

    def run(frame):
        result = inspection.run(frame, variant, full=True)  # cached: detect reads the same run
        pred, queries, origins, _rays = detect(frame)
        return pred, queries, origins, result

    return run


def _check_key(index, variant: str, spec) -> None:
    """One line when ``variant`` of ``index`` was built from other files than ``spec``'s (an index
    whose variant has no key, built from detectors in memory, is left to the reel's row check)."""
    built = {v.get("name"): v.get("key") for v in index.manifest.get("variants", []) if isinstance(v, dict)}
    if isinstance(built.get(variant), str):
        try:
            index.check_keys({variant: spec.key()})
        except UserError as e:
            raise UserError(f"--failures: {e}") from None


def _refuse_existing(paths: list[Path], force: bool) -> None:
    existing = next((p for p in paths if p.exists()), None)
    if existing is not None and not force:
        raise UserError(f"--out: {existing} exists; pass --force to overwrite")


def add(sub: argparse._SubParsersAction) -> None:
    what = f"write logs and their decoders' outputs as {', '.join(FORMATS)} (docs/exports.md)"
    p = sub.add_parser("export", help=what)
    p.add_argument("logs", nargs="+", help="log folders, or folders that contain logs")
    p.add_argument(
        "--format", choices=list(FORMATS), required=True,
        help="; ".join(f"{f.name}: {f.what}" for f in FORMATS.values()),
    )  # fmt: skip
    p.add_argument(
        "--out",
        required=True,
        help="output folder (a file per log and variant; the site for web); FILE.html for one html file",
    )
    add_variants(p, alone="the logs alone")
    p.add_argument("--checkpoints", default=str(SHIPPED), help=f"folder of decoders (default: {SHIPPED})")
    p.add_argument("--backbone", default=None, help="backbone checkpoint (default: CHECKPOINTS/backbone)")
    p.add_argument(
        "--results", nargs="+", default=[], metavar="NAME=FILE.json",
        help="nuScenes results files of any detector, each exported as one more variant (with --failures: "
        "the results file a variant of the index was built from)",
    )  # fmt: skip
    p.add_argument(
        "--traces", nargs="+", default=[], metavar="NAME=FILE.safetensors",
        help="decoder trace files (docs/trace-format.md), each exported as one more variant",
    )  # fmt: skip
    add_precision(p, "auto")
    p.add_argument(
        "--frames", type=frame_range, default=None, metavar="START:END",
        help="only these frames of each log, by position (0:30, 100:); a shorter recording",
    )  # fmt: skip
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    reels = p.add_argument_group("failure reels and CSV (docs/failures.md)")
    tables = " or ".join(f.name for f in FORMATS.values() if f.reads == INDEX)
    reels.add_argument(
        "--failures", default=None, metavar="INDEX",
        help=f"a failure index: {' or '.join(REELS)} of its worst failures, or {tables} of its tables",
    )  # fmt: skip
    reels.add_argument(
        "--top", type=int, default=None, metavar="N", help="how many failures, the worst first (default 10)"
    )
    reels.add_argument("--variant", default=None, help="whose failures (default: the index's first variant)")
    reels.add_argument("--kind", default=None, help="missed (default), duplicate, class, localisation or background")
    p.set_defaults(func=run_export)
