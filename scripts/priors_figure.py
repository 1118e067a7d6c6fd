"""Draw docs/backbone-priors.png: for one frame's six cameras, the image with the backbone's 2D
detections, its semantic map and its depth map side by side.

usage: python scripts/priors_figure.py [CHECKPOINT] [LOG] [FRAME] [OUT.png]
"""

from __future__ import annotations

import sys

import cv2
import numpy as np

from inspector.scene import MOSAIC_ORDER
from model.atomic import atomic_write_bytes
from model.classes import HUMAN, VEHICLE
from model.data.log import read_log
from model.detector.zoo import SHIPPED
from model.priors.sources import BackboneSource

BOX_COLOURS = {VEHICLE: (255, 140, 0), HUMAN: (40, 120, 255)}  # RGB
SEMANTIC_COLOURS = np.array([[40, 40, 40], [255, 140, 0], [40, 120, 255]], np.float32)  # bg, vehicle, human


def tile_row(image: np.ndarray, name: str, det, semantic: np.ndarray, depth: np.ndarray) -> np.ndarray:
    h, w = image.shape[:2]
    img = image.copy()
    for box, cls, score in zip(det.boxes.numpy(), det.classes.numpy(), det.scores.numpy()):
        x0, y0, x1, y1 = np.round(box + [0.5, 0.5, -0.5, -0.5]).astype(int)
        cv2.rectangle(img, (x0, y0), (x1, y1), BOX_COLOURS[int(cls)], 1)
        cv2.putText(img, f"{score:.2f}", (x0, max(8, y0 - 2)), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (255, 255, 0), 1)
    cv2.putText(img, name, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    sem = np.einsum("chw,cd->hwd", semantic, SEMANTIC_COLOURS)
    sem = cv2.resize(sem.clip(0, 255).astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
    dep = cv2.applyColorMap((255 * (1 - depth[0])).clip(0, 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)[..., ::-1]
    dep = cv2.resize(dep, (w, h), interpolation=cv2.INTER_NEAREST)
    return np.concatenate([img, sem, dep], axis=1)


def main(
    checkpoint: str = str(SHIPPED / "backbone"),
    log_path: str = "sample_logs/test-000000",
    index: str = "12",
    out: str = "docs/backbone-priors.png",
) -> None:
    source = BackboneSource(checkpoint)
    log = read_log(log_path)
    frame = log.frames[int(index)]
    priors = source(frame)
    names = log.rig.camera_names
    rows = []
    for name in MOSAIC_ORDER:
        c = names.index(name)
        rows.append(
            tile_row(frame.image(name), name, priors.detections[c], priors.semantic[c].numpy(), priors.depth[c].numpy())
        )
    figure = np.concatenate(rows, axis=0)
    ok, buf = cv2.imencode(".png", figure[..., ::-1])
    atomic_write_bytes(out, buf.tobytes())
    print(out)


if __name__ == "__main__":
    main(*sys.argv[1:])
