"""The export formats and the names of what they write: the one table the command, the
exporters and the overwrite check read."""

from __future__ import annotations

import re
from pathlib import Path

from model.detector.variants import slug

#: format -> (file suffix, one file per variant?); ``web`` writes a whole site folder.
EXPORTS: dict[str, tuple[str | None, bool]] = {
    "rrd": (".rrd", False),  # every variant of a log in one recording
    "viser": (".viser", True),
    "mp4": (".mp4", True),
    "web": (None, True),
}


#: Longest file-name stem we write (bytes of ASCII); file systems allow 255 with the suffix.
MAX_STEM = 120


def safe_name(text: str) -> str:
    """A log's name (data from its manifest) made safe as one file-name component: every
    character outside ``A-Z a-z 0-9 . _ -`` (separators, control characters, anything else)
    becomes ``_``, leading dots go (no ``..``, no hidden files), and it is cut to
    :data:`MAX_STEM`; an empty result is ``log``."""
    name = re.sub(r"[^A-Za-z0-9._-]", "_", str(text)).lstrip(".")[:MAX_STEM]
    return name or "log"


def output_name(log_name: str, variant: str | None, suffix: str) -> str:
    """``<log>-<variant><suffix>`` (``<log><suffix>`` without a model), the log's name made safe
    by :func:`safe_name`: a name from a manifest never becomes a path."""
    stem = safe_name(log_name)
    return f"{stem}-{slug(variant)}{suffix}" if variant else f"{stem}{suffix}"


def output_paths(fmt: str, log_names: list[str], variants: list[str], out: Path) -> list[Path]:
    """Every path an export of ``fmt`` writes into ``out`` (the site folder itself for ``web``)."""
    suffix, per_variant = EXPORTS[fmt]
    if suffix is None:
        return [out]
    names = variants if per_variant and variants else [None]
    return [out / output_name(log, v, suffix) for log in log_names for v in names]
