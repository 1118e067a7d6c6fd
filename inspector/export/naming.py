"""File names of exported recordings and videos."""

from __future__ import annotations

from model.detector.zoo import slug


def output_name(log_name: str, variant: str | None, suffix: str) -> str:
    """``<log>-<variant><suffix>`` (``<log><suffix>`` without a model)."""
    return f"{log_name}-{slug(variant)}{suffix}" if variant else f"{log_name}{suffix}"
