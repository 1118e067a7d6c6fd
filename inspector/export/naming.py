"""The export formats and the names of what they write: the one table the command, the
exporters and the overwrite check read."""

from __future__ import annotations

from pathlib import Path

from model.detector.variants import slug
from model.naming import safe_name

#: format -> (file suffix, one file per variant?); ``web`` writes a whole site folder.
EXPORTS: dict[str, tuple[str | None, bool]] = {
    "rrd": (".rrd", False),  # every variant of a log in one recording
    "viser": (".viser", True),
    "mp4": (".mp4", True),
    "web": (None, True),
}


def output_name(log_name: str, variant: str | None, suffix: str) -> str:
    """``<log>-<variant><suffix>`` (``<log><suffix>`` without a model), the log's name made safe
    by :func:`safe_name`: a name from a manifest never becomes a path."""
    stem = safe_name(log_name)
    return f"{stem}-{safe_name(slug(variant), 'variant')}{suffix}" if variant else f"{stem}{suffix}"


def output_paths(fmt: str, log_names: list[str], variants: list[str], out: Path) -> list[Path]:
    """Every path an export of ``fmt`` writes into ``out`` (the site folder itself for ``web``)."""
    suffix, per_variant = EXPORTS[fmt]
    if suffix is None:
        return [out]
    names = variants if per_variant and variants else [None]
    return [out / output_name(log, v, suffix) for log in log_names for v in names]
