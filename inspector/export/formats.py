"""The formats of ``priorlens export``: the one table the command line (``--format``'s choices and
help), the Export tab, the exporters' file names and docs/exports.md loop over.

A format's functions are named ``module:function`` and imported when an export runs, so the
command line lists the formats without loading Rerun, OpenCV and viser.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from inspector.export.naming import output_name

#: What a format's ``export`` reads, and so its signature:
#: the logs under decoder variants, ``(logs, inspection, variants, out, progress) -> [Path]``;
VARIANTS = "variants"
#: the logs alone, ``(logs, out, progress) -> Path``;
LOGS = "logs"
#: a failure index (``--failures INDEX``), ``(index, out) -> [Path]``.
INDEX = "index"


@dataclass(frozen=True)
class Format:
    """One ``--format``: ``suffix`` None writes a folder; ``per_variant`` writes a file per log and
    variant (else one per log, every variant in it); ``reel`` (``(steps, path, progress) -> Path``)
    writes the worst failures of ``--failures INDEX`` in this format."""

    name: str
    what: str
    suffix: str | None
    per_variant: bool
    reads: str
    export: str
    reel: str | None = None

    def exporter(self) -> Callable:
        return _load(self.export)

    def reel_writer(self) -> Callable:
        if self.reel is None:
            raise ValueError(f"{self.name}: no failure reel in this format")
        return _load(self.reel)

    @property
    def tab_label(self) -> str:
        """The Export tab's name of it: a folder is sent zipped."""
        return self.name if self.suffix is not None else f"{self.name} (zip)"


FORMATS: dict[str, Format] = {
    f.name: f
    for f in (
        Format(
            "rrd", "a Rerun recording of each log, every variant in it", ".rrd", False, VARIANTS,
            "inspector.export.rrd:export_rrd", reel="inspector.export.failure_reel:write_reel_rrd",
        ),
        Format(
            "viser", "the inspector's 3D scene over each log, played by the viser client", ".viser", True, VARIANTS,
            "inspector.export.viser_recording:export_viser",
        ),
        Format(
            "mp4", "video of each log: the camera views with their overlays above the BEV", ".mp4", True, VARIANTS,
            "inspector.export.video:export_mp4", reel="inspector.export.failure_reel:write_reel_mp4",
        ),
        Format(
            "web", "a static site of .viser recordings with the viser client", None, True, VARIANTS,
            "inspector.export.site:export_web",
        ),
        Format(
            "nuscenes", "the logs alone as a nuScenes dataroot (docs/nuscenes.md)", None, False, LOGS,
            "model.data.nuscenes.exporter:export_logs",
        ),
        Format(
            "csv", "the tables of a failure index, with a header row (docs/failures.md)", ".csv", False, INDEX,
            "inspector.export.failure_csv:write_csv",
        ),
    )
}  # fmt: skip
#: The formats that write a reel of a failure index's worst failures.
REELS: tuple[str, ...] = tuple(f.name for f in FORMATS.values() if f.reel is not None)


def _load(ref: str) -> Callable:
    module, _, function = ref.partition(":")
    return getattr(importlib.import_module(module), function)


def output_paths(fmt: str, log_names: list[str], variants: list[str], out: Path) -> list[Path]:
    """Every path an export of the logs in ``fmt`` writes into ``out`` (the folder itself for a
    folder format)."""
    f = FORMATS[fmt]
    if f.reads == INDEX:
        raise ValueError(f"{fmt}: writes a failure index's tables, not the logs")
    if f.suffix is None:
        return [out]
    names = variants if f.per_variant and variants else [None]
    return [out / output_name(log, v, f.suffix) for log in log_names for v in names]


def output_pattern(f: Format) -> str:
    """What ``f`` writes into ``--out``, as docs/exports.md shows it."""
    if f.reads == INDEX:
        return f"`<table>{f.suffix}` per table of the index"
    if f.suffix is None:
        return "`--out` itself, a folder"
    return f"`<log>-<variant>{f.suffix}`" if f.per_variant else f"`<log>{f.suffix}`"


def markdown_table() -> str:
    """The table of formats in docs/exports.md (a test checks it is there)."""
    rows = ["| `--format` | writes into `--out` | what | with `--failures INDEX` |", "|---|---|---|---|"]
    for f in FORMATS.values():
        reel = f"a reel of its worst failures, `failures-<variant>-<kind>{f.suffix}`"
        failures = reel if f.reel else ("required" if f.reads == INDEX else "-")
        rows.append(f"| `{f.name}` | {output_pattern(f)} | {f.what} | {failures} |")
    return "\n".join(rows) + "\n"
