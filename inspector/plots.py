"""Plots as images (RGB arrays), drawn with OpenCV: learning curves, precision-recall curves.

Pure functions from arrays to arrays, shared by the inspector, the report and the docs figures.
"""

from __future__ import annotations

import cv2
import numpy as np

from inspector.colours import PLOT_COLOURS


def line_plot(series: dict[str, tuple[np.ndarray, np.ndarray]], title: str, log_y: bool, size=(560, 360)) -> np.ndarray:
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 60, 150, 30, 40
    xs = np.concatenate([np.asarray(x, float) for x, _ in series.values()] or [np.zeros(0)])
    ys = np.concatenate([np.asarray(y, float) for _, y in series.values()] or [np.zeros(0)])
    ys = np.log10(np.clip(ys, 1e-4, None)) if log_y else ys
    seen = np.isfinite(xs) & np.isfinite(ys)  # a series of no value yet (all NaN) draws no line
    xs, ys = (xs[seen], ys[seen]) if seen.any() else (np.zeros(1), np.zeros(1))
    x0, x1 = float(xs.min()), float(xs.max()) or 1.0
    y0, y1 = float(ys.min()), float(ys.max())
    if y1 - y0 < 1e-9:
        y1 = y0 + 1.0

    def px(x, y):
        u = left + (x - x0) / max(x1 - x0, 1e-9) * (w - left - right)
        v = h - bottom - (y - y0) / (y1 - y0) * (h - top - bottom)
        return np.stack([u, v], -1)

    cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    for k in range(5):  # y ticks
        yv = y0 + (y1 - y0) * k / 4
        v = int(px(np.array([x0]), np.array([yv]))[0, 1])
        label = f"{10**yv:.3g}" if log_y else f"{yv:.2f}"
        cv2.putText(img, label, (4, v + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, f"{x0:.0f}", (left - 5, h - 22), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, f"{x1:.0f}", (w - right - 20, h - 22), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, title, (left, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for k, (name, (x, y)) in enumerate(series.items()):
        x, y = np.asarray(x, float), np.asarray(y, float)
        yy = np.log10(np.clip(y, 1e-4, None)) if log_y else y
        ok = np.isfinite(yy) & np.isfinite(x)
        pts = np.round(px(x[ok], yy[ok])).astype(np.int32)
        colour = PLOT_COLOURS[k % len(PLOT_COLOURS)]
        cv2.polylines(img, [pts], False, colour, 2 if len(pts) > 1 else 1, cv2.LINE_AA)
        for p in pts if len(pts) < 20 else []:
            cv2.circle(img, tuple(int(c) for c in p), 3, colour, -1, cv2.LINE_AA)
        cv2.putText(
            img, name, (w - right + 8, top + 16 * (k + 1)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA
        )
    return img


def png_bytes(rgb: np.ndarray) -> bytes:
    """PNG encoding of an RGB image."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise ValueError("image could not be encoded as PNG")
    return buf.tobytes()
