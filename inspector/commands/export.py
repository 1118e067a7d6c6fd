"""``priorlens export``: recordings, video or the static site of logs under some variants
(docs/exports.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from inspector.commands.detector import add_precision
from inspector.export.naming import EXPORTS, output_paths
from model.errors import UserError


def _variants(text: str, found: list[str]) -> list[str]:
    from model.detector.variants import name_of, prior_names

    if text == "all":
        return found
    if text == "":
        return []
    out = []
    for part in text.split(";"):
        try:
            name = name_of(prior_names(part.strip()))
        except ValueError as e:
            raise UserError(str(e).replace("--priors", "--variants")) from None
        if name not in found:
            raise UserError(f"--variants: no checkpoint for {name}; available: {', '.join(found) or 'none'}")
        out.append(name)
    return out


def run_export(a: argparse.Namespace) -> int:
    from tqdm import tqdm

    from inspector.export.rrd import export_rrd
    from inspector.export.site import export_web
    from inspector.export.video import export_mp4
    from inspector.export.viser_recording import export_viser
    from model.data.log import open_logs
    from model.detector.inspection import Inspection
    from model.detector.zoo import available

    logs = open_logs(a.logs)
    if a.format == "nuscenes":
        return _export_nuscenes(logs, Path(a.out), a.force)
    found = list(available(a.checkpoints)) if Path(a.checkpoints).is_dir() else []
    variants = _variants(a.variants, found)
    backbone = a.backbone or Path(a.checkpoints) / "backbone"
    # This process runs nothing else while it exports: its frames may be computed in forked workers.
    inspection = (
        Inspection(backbone, a.checkpoints, precision=a.backbone_precision, frame_processes=True) if variants else None
    )
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out: {out} exists and is not a folder")
    existing = [p for p in output_paths(a.format, [log.name for log in logs], variants, out) if p.exists()]
    if existing and not a.force:
        raise UserError(f"--out: {existing[0]} exists; pass --force to overwrite")
    frames = sum(len(log) for log in logs) * max(1, len(variants) if a.format != "rrd" else 1)
    exporter = {"rrd": export_rrd, "viser": export_viser, "mp4": export_mp4, "web": export_web}[a.format]
    tqdm.monitor_interval = 0  # no monitor thread: the frames may be computed in forked workers
    with tqdm(total=frames, unit="frame", desc=f"export {a.format}") as bar:
        written = exporter(logs, inspection, variants, out, progress=lambda: bar.update(1))
    for path in written:
        print(f"wrote {path}")
    return 0


def _export_nuscenes(logs, out: Path, force: bool) -> int:
    """The logs alone (no variants) as one nuScenes dataroot."""
    from tqdm import tqdm

    from model.data.nuscenes.exporter import EXPORT_VERSION, export_logs

    if out.exists() and not out.is_dir():
        raise UserError(f"--out: {out} exists and is not a folder")
    if out.exists() and any(out.iterdir()) and not force:
        raise UserError(f"--out: {out} is not empty; pass --force to replace it")
    with tqdm(total=sum(len(log) for log in logs), unit="frame", desc="export nuscenes") as bar:
        export_logs(logs, out, progress=lambda: bar.update(1))
    print(f"wrote {out} ({EXPORT_VERSION}, {len(logs)} scenes)")
    return 0


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export", help="write .rrd or .viser recordings, .mp4 video, the static web site or a nuScenes dataroot"
    )
    p.add_argument("logs", nargs="+", help="log folders, or folders that contain logs")
    p.add_argument("--format", choices=[*sorted(EXPORTS), "nuscenes"], required=True)
    p.add_argument("--out", required=True, help="output folder (one file per log and variant; the site for web)")
    p.add_argument(
        "--variants", default="all", help="'all' (default), '' for the logs alone, or a ';' list like 'none;feat,loc'"
    )
    p.add_argument("--checkpoints", default="sample_logs/checkpoints", help="folder of decoders (default: shipped)")
    p.add_argument("--backbone", default=None, help="backbone checkpoint (default: CHECKPOINTS/backbone)")
    add_precision(p, "auto")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.set_defaults(func=run_export)
