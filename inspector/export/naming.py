"""The names of what the exports write: a log's name and a variant's, made safe, with a suffix
(the formats and their suffixes: :mod:`inspector.export.formats`)."""

from __future__ import annotations

from model.detector.variants import slug
from model.naming import safe_name


def output_name(log_name: str, variant: str | None, suffix: str) -> str:
    """``<log>-<variant><suffix>`` (``<log><suffix>`` without a model), the log's name made safe
    by :func:`safe_name`: a name from a manifest never becomes a path."""
    stem = safe_name(log_name)
    return f"{stem}-{safe_name(slug(variant), 'variant')}{suffix}" if variant else f"{stem}{suffix}"
