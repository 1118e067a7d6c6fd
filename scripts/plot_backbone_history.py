"""Draw docs/backbone-training.png from a backbone checkpoint's history: the training losses per
step (log scale) and the validation figures after each epoch.

usage: python scripts/plot_backbone_history.py [CHECKPOINT] [OUT.png]
"""

from __future__ import annotations

import json
import sys

import cv2
import numpy as np

from model.atomic import atomic_write_bytes
from model.checkpoint import checkpoint_paths

COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (90, 90, 90)]  # RGB


def panel(series: dict[str, tuple[np.ndarray, np.ndarray]], title: str, log_y: bool, size=(560, 360)) -> np.ndarray:
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 60, 150, 30, 40
    xs = np.concatenate([x for x, _ in series.values()])
    ys = np.concatenate([y for _, y in series.values()])
    ys = np.log10(np.clip(ys, 1e-4, None)) if log_y else ys
    x0, x1 = float(xs.min()), float(xs.max()) or 1.0
    y0, y1 = float(np.nanmin(ys)), float(np.nanmax(ys))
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
        yy = np.log10(np.clip(y, 1e-4, None)) if log_y else y
        ok = np.isfinite(yy)
        pts = np.round(px(x[ok], yy[ok])).astype(np.int32)
        colour = COLOURS[k % len(COLOURS)]
        cv2.polylines(img, [pts], False, colour, 2 if len(pts) > 1 else 1, cv2.LINE_AA)
        for p in pts if len(pts) < 20 else []:
            cv2.circle(img, tuple(int(c) for c in p), 3, colour, -1, cv2.LINE_AA)
        cv2.putText(
            img, name, (w - right + 8, top + 16 * (k + 1)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA
        )
    return img


def main(checkpoint: str = "sample_logs/checkpoints/backbone", out: str = "docs/backbone-training.png") -> None:
    doc = json.loads(checkpoint_paths(checkpoint)[1].read_text())
    hist = doc["history"]
    steps = np.array([r["step"] for r in hist["loss"]], float)
    losses = {
        k: (steps, np.array([r[k] for r in hist["loss"]])) for k in ("total", "heatmap", "size", "semantic", "depth")
    }
    left = panel(losses, "training losses per step (log scale)", log_y=True)
    epochs = hist["epochs"]
    ep = np.array([r["epoch"] for r in epochs], float)
    val = {}
    if epochs and "ap" in epochs[0]:
        val = {
            "AP50 vehicle": (ep, np.array([r["ap"]["vehicle"] for r in epochs])),
            "AP50 human": (ep, np.array([r["ap"]["human"] for r in epochs])),
            "mIoU": (ep, np.array([r["miou"] for r in epochs])),
            "depth AbsRel": (ep, np.array([r["depth_abs_rel"] for r in epochs])),
        }
    right = panel(val, "validation after each epoch", log_y=False) if val else np.full_like(left, 255)
    ok, buf = cv2.imencode(".png", np.concatenate([left, right], 1)[..., ::-1])
    atomic_write_bytes(out, buf.tobytes())
    print(out)


if __name__ == "__main__":
    main(*sys.argv[1:])
