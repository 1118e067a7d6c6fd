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
from model.errors import UserError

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
    writes the worst failures of ``--failures INDEX`` in this format; ``to_file``: ``--out`` may
    name the file itself (``--out FILE.html``) where the export writes one file; ``beside``: the
    suffixes of the files written beside each file (``.layout.json``: a viewer's layout of it);
    ``opens``: the viewer or tool that opens it."""

    name: str
    what: str
    suffix: str | None
    per_variant: bool
    reads: str
    export: str
    reel: str | None = None
    to_file: bool = False
    beside: tuple[str, ...] = ()
    opens: str = ""

    def exporter(self) -> Callable:
        return _load(self.export)

    def reel_writer(self) -> Callable:
        if self.reel is None:
            raise ValueError(f"{self.name}: no failure reel in this format")
        return _load(self.reel)

    @property
    def tab_label(self) -> str:
        """The Export tab's name of it: a folder, or a file with others beside it, is sent zipped."""
        return self.name if self.suffix is not None and not self.beside else f"{self.name} (zip)"


FORMATS: dict[str, Format] = {
    f.name: f
    for f in (
        Format(
            "rrd", "a Rerun recording of each log, every variant in it", ".rrd", False, VARIANTS,
            "inspector.export.rrd:export_rrd", reel="inspector.export.failure_reel:write_reel_rrd",
            opens="the Rerun viewer: `rerun FILE.rrd`",
        ),
        Format(
            "viser", "the inspector's 3D scene over each log, played by the viser client", ".viser", True, VARIANTS,
            "inspector.export.viser_recording:export_viser",
            opens="the viser client, served: `index.html?playbackPath=FILE.viser`",
        ),
        Format(
            "mp4", "video of each log: the camera views with their overlays above the BEV", ".mp4", True, VARIANTS,
            "inspector.export.video:export_mp4", reel="inspector.export.failure_reel:write_reel_mp4",
            opens="any video player",
        ),
        Format(
            "web", "a static site of .viser recordings with the viser client", None, True, VARIANTS,
            "inspector.export.site:export_web",
            opens="any browser, from any static file server",
        ),
        Format(
            "mcap", "an MCAP file of each log for Foxglove (Rerun reads it too), every variant in it, with a layout",
            ".mcap", False, VARIANTS, "inspector.export.foxglove_mcap:export_mcap", beside=(".layout.json",),
            opens="Foxglove (desktop or web), with its layout; Rerun: `rerun FILE.mcap`",
        ),
        Format(
            "html", "one HTML file per log and variant that opens from disk: the viser client and the recording",
            ".html", True, VARIANTS, "inspector.export.html_file:export_html", to_file=True,
            opens="any browser, from disk (file://), no server",
        ),
        Format(
            "nuscenes", "the logs alone as a nuScenes dataroot (docs/nuscenes.md)", None, False, LOGS,
            "model.data.nuscenes.exporter:export_logs",
            opens="the nuScenes devkit; `priorlens import nuscenes`",
        ),
        Format(
            "csv", "the tables of a failure index, with a header row (docs/failures.md)", ".csv", False, INDEX,
            "inspector.export.failure_csv:write_csv",
            opens="a spreadsheet, DuckDB, pandas",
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
    files = [(log, v) for log in log_names for v in names]
    if names_the_file(f, out):
        if len(files) != 1:
            raise UserError(
                f"--out: {out} names one file, and {len(log_names)} logs under {len(names)} variants make "
                f"{len(files)}; pass a folder"
            )
        return [out]
    return [out / output_name(log, v, s) for log, v in files for s in (f.suffix, *f.beside)]


def names_the_file(f: Format, out: Path) -> bool:
    """Whether ``--out`` is the file itself (``FILE.html``) rather than the folder to write into."""
    return f.to_file and Path(out).suffix.lower() == f.suffix


def output_pattern(f: Format) -> str:
    """What ``f`` writes into ``--out``, as docs/exports.md shows it."""
    if f.reads == INDEX:
        return f"`<table>{f.suffix}` per table of the index"
    if f.suffix is None:
        return "`--out` itself, a folder"
    stem = "<log>-<variant>" if f.per_variant else "<log>"
    return " and ".join(f"`{stem}{s}`" for s in (f.suffix, *f.beside))


def markdown_table() -> str:
    """The table of formats in docs/exports.md (a test checks it is there)."""
    rows = [
        "| `--format` | writes into `--out` | what | opens with | with `--failures INDEX` |",
        "|---|---|---|---|---|",
    ]
    for f in FORMATS.values():
        reel = f"a reel of its worst failures, `failures-<variant>-<kind>{f.suffix}`"
        failures = reel if f.reel else ("required" if f.reads == INDEX else "-")
        rows.append(f"| `{f.name}` | {output_pattern(f)} | {f.what} | {f.opens} | {failures} |")
    return "\n".join(rows) + "\n"
