"""Draw docs/backbone-training.png from a backbone checkpoint's history: the training losses per
step (log scale) and the validation figures after each epoch.

usage: python scripts/plot_backbone_history.py [CHECKPOINT] [OUT.png]
"""

from __future__ import annotations

import json
import sys

import numpy as np

from inspector.plots import line_plot, png_bytes
from model.atomic import atomic_write_bytes
from model.checkpoint import checkpoint_paths
from model.detector.zoo import SHIPPED


def main(checkpoint: str = str(SHIPPED / "backbone"), out: str = "docs/backbone-training.png") -> None:
    doc = json.loads(checkpoint_paths(checkpoint)[1].read_text())
    hist = doc["history"]
    steps = np.array([r["step"] for r in hist["loss"]], float)
    losses = {
        k: (steps, np.array([r[k] for r in hist["loss"]])) for k in ("total", "heatmap", "size", "semantic", "depth")
    }
    left = line_plot(losses, "training losses per step (log scale)", log_y=True)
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
    right = line_plot(val, "validation after each epoch", log_y=False) if val else np.full_like(left, 255)
    atomic_write_bytes(out, png_bytes(np.concatenate([left, right], 1)))
    print(out)


if __name__ == "__main__":
    main(*sys.argv[1:])
