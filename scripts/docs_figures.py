"""Draw docs/synthetic-frame.png: one frame of a log, its six cameras with 2D boxes, depth and
instance maps, and a bird's-eye view of the 3D boxes over the lidar.

usage: python scripts/docs_figures.py [LOG] [FRAME] [OUT.png]
"""

from __future__ import annotations

import sys

import cv2
import numpy as np

from model.atomic import atomic_write_bytes
from model.classes import HUMAN, VEHICLE
from model.data.log import read_log
from model.geometry import bev_polygons

COLOURS = {VEHICLE: (255, 140, 0), HUMAN: (40, 120, 255)}  # RGB
ORDER = ("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT")


def camera_tile(frame, name: str) -> np.ndarray:
    img = frame.image(name).copy()
    for cls, box in zip(frame.boxes_2d[name].classes, frame.boxes_2d[name].xyxy):
        x0, y0, x1, y1 = np.round(box + [0.5, 0.5, -0.5, -0.5]).astype(int)
        cv2.rectangle(img, (x0, y0), (x1, y1), COLOURS[int(cls)], 1)
    cv2.putText(img, name, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def depth_tile(frame, name: str) -> np.ndarray:
    depth = frame.depth(name)
    vis = np.clip(depth / 60.0, 0, 1)
    vis = cv2.applyColorMap((255 * (1 - vis)).astype(np.uint8), cv2.COLORMAP_VIRIDIS)[..., ::-1]
    vis[depth == 0] = 0
    ids = frame.instances(name)
    edges = cv2.Canny((ids % 251).astype(np.uint8), 1, 1) > 0
    vis[edges] = 255
    return vis


def bev_panel(frame, size: int = 448, extent: float = 60.0) -> np.ndarray:
    img = np.full((size, size, 3), 250, np.uint8)
    scale = size / (2 * extent)

    def px(xy: np.ndarray) -> np.ndarray:  # ego x up, y left
        return np.stack([size / 2 - xy[..., 1] * scale, size / 2 - xy[..., 0] * scale], -1)

    for r in (20, 40, 60):
        cv2.circle(img, (size // 2, size // 2), int(r * scale), (210, 210, 210), 1, cv2.LINE_AA)
    pts = frame.lidar()
    if pts is not None:
        p = px(pts[:, :2]).astype(int)
        ok = (p >= 0).all(1) & (p < size).all(1)
        for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):  # 2x2 dots
            q = np.clip(p[ok] + (dx, dy), 0, size - 1)
            img[q[:, 1], q[:, 0]] = (150, 150, 150)
    for cls, poly in zip(frame.classes, bev_polygons(frame.boxes)):
        cv2.polylines(img, [np.round(px(poly) * 4).astype(np.int32)], True, COLOURS[int(cls)], 1, cv2.LINE_AA, 2)
    cv2.rectangle(img, (size // 2 - 4, size // 2 - 10), (size // 2 + 4, size // 2 + 10), (0, 0, 0), -1)
    cv2.putText(img, "BEV, rings at 20/40/60 m", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def main(log_path: str = "sample_logs/test-000000", index: str = "12", out: str = "docs/synthetic-frame.png") -> None:
    log = read_log(log_path)
    frame = log.frames[int(index)]
    cams = [camera_tile(frame, n) for n in ORDER]
    grid = np.concatenate([np.concatenate(cams[:3], 1), np.concatenate(cams[3:], 1)], 0)
    dense = np.concatenate([depth_tile(frame, n) for n in ORDER[:3]], 1)
    left = np.concatenate([grid, dense], 0)
    bev = bev_panel(frame, size=left.shape[0])
    figure = np.concatenate([left, bev], 1)
    ok, buf = cv2.imencode(".png", figure[..., ::-1])
    atomic_write_bytes(out, buf.tobytes())
    print(out)


if __name__ == "__main__":
    main(*sys.argv[1:])
