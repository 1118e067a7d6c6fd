"""The rig and the data a model was trained on (``trained_on``, kept in its checkpoint's history),
and what follows for a log: whether its cameras are of that rig (:func:`out_of_domain`, the
inspector's one-line warning) and the size the backbone sees its images at
(:func:`backbone_input_size`)."""

from __future__ import annotations

import statistics
from typing import Any

#: How far (as a factor) a log's focal lengths may lie outside the training range and still count
#: as the same rig: the synthetic rig jitters each log's focal lengths by about 2 %.
FOCAL_SLACK = 1.15
#: The backbone's input sides are rounded to multiples of its coarsest stride.
STRIDE = 32


def rig_record(logs: list) -> dict[str, Any]:
    """What a model trained on ``logs`` has seen: the kinds of data (the logs' ``source.kind``),
    how many logs and frames, the cameras' image sizes and their focal lengths (``fx``, pixels:
    range and median)."""
    cameras = [c for log in logs for c in log.rig.cameras]
    fx = [float(c.K[0, 0]) for c in cameras]
    return {
        "sources": sorted({str(log.source.get("kind", "unknown")) for log in logs}),
        "logs": len(logs),
        "frames": sum(len(log) for log in logs),
        "cameras": max((len(log.rig.cameras) for log in logs), default=0),
        "image_sizes": [list(s) for s in sorted({(c.width, c.height) for c in cameras})],
        "fx_px": [round(min(fx), 2), round(max(fx), 2)] if fx else [],
        "fx_median_px": round(statistics.median(fx), 2) if fx else None,
    }


def _sizes(record: dict) -> set[tuple[int, int]]:
    return {tuple(s) for s in record.get("image_sizes", []) if isinstance(s, list) and len(s) == 2}


def _describe(sizes, fx: list[float]) -> str:
    shown = ", ".join(f"{w}x{h}" for w, h in sorted(sizes)) + " cameras"
    return f"{shown}, fx {min(fx):.0f}-{max(fx):.0f} px" if fx else shown


def out_of_domain(record: dict | None, model: str, log) -> str | None:
    """One line saying how ``log``'s cameras and data differ from those ``model`` (its name, for
    the line) was trained on, or None where they do not (or the checkpoint does not say)."""
    if not isinstance(record, dict) or not record.get("fx_px"):
        return None
    sizes = {(c.width, c.height) for c in log.rig.cameras}
    fx = [float(c.K[0, 0]) for c in log.rig.cameras]
    lo, hi = record["fx_px"]
    kind = str(log.source.get("kind", "unknown"))
    differ = []
    if kind not in record.get("sources", []):
        differ.append("data")
    if not sizes <= _sizes(record):
        differ.append("image size")
    if min(fx) < lo / FOCAL_SLACK or max(fx) > hi * FOCAL_SLACK:
        differ.append("focal lengths")
    if not differ:
        return None
    trained = ", ".join(record.get("sources", [])) or "unknown"
    return (
        f"Out of domain: the {model} was trained on {trained} logs of {_describe(_sizes(record), [lo, hi])}; "
        f"this {kind} log has {_describe(sizes, fx)} (other {', '.join(differ)}). Read its priors and boxes "
        "with care."
    )


def backbone_input_size(record: dict | None, rig) -> tuple[int, int] | None:
    """The ``(height, width)`` the backbone should see ``rig``'s images at, or None for as they
    are: images of a size it was trained on stay as they are; others are scaled so that their
    median focal length becomes the training rig's (objects then appear at the sizes the
    backbone learned, which its depth and boxes read), never up, sides rounded to multiples of
    :data:`STRIDE`. Without a record (an older checkpoint), None."""
    if not isinstance(record, dict) or not record.get("fx_median_px"):
        return None
    sizes = {(c.width, c.height) for c in rig.cameras}
    if sizes <= _sizes(record) or len(sizes) != 1:
        return None
    (width, height), fx = sizes.pop(), statistics.median(float(c.K[0, 0]) for c in rig.cameras)
    scale = min(1.0, float(record["fx_median_px"]) / fx)
    if scale >= 1.0:
        return None
    return _side(height, scale), _side(width, scale)


def _side(pixels: int, scale: float) -> int:
    return max(STRIDE, int(round(pixels * scale / STRIDE)) * STRIDE)
