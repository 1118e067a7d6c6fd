"""What a frame of the 3D view costs the page, by what the scene holds: Debian's Chromium (the
tests' software renderer) on the inspector's first sample frame, the scene kept re-rendering (a
hidden dummy node switched from the server every 40 ms) while the frame period is measured in the
page; first with every drawing layer on, then with each turned off, then with all off and test
nodes added (line segments and points in the numbers one frame has and four times as many).

In a software-rendered browser, a change shows after the frame being drawn when it arrives: this
is what the scene's content adds to every change's latency (docs/performance.md).

usage: python bench/page_frames.py [--log LOG] [--seconds S] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from browser_latency import PROBE, _settle
from common import inspector_tab

from inspector.scene import ground_truth_segments
from model.data.log import read_log
from model.detector.zoo import SHIPPED


def frame_period(page, view, seconds: float) -> dict:
    """p50 and p90 of the page's frame period (ms) while the scene re-renders for ``seconds``."""
    dummy = view.client.scene.add_point_cloud(
        "/bench/dummy", np.array([[0.0, 0.0, -50.0]]), np.zeros((1, 3), np.uint8), point_size=0.01
    )
    time.sleep(0.5)
    page.evaluate("() => { window.__frames = []; }")
    end, on = time.monotonic() + seconds, True
    while time.monotonic() < end:
        on = not on
        dummy.visible = on
        time.sleep(0.04)
    starts = [t for t, _ in page.evaluate("() => window.__frames")]
    dummy.remove()
    gaps = np.diff(starts)
    gaps = gaps[gaps < 500]  # an idle gap is not a frame
    if not len(gaps):
        return {"p50_ms": float("nan"), "p90_ms": float("nan"), "frames": len(starts)}
    return {"p50_ms": float(np.median(gaps)), "p90_ms": float(np.percentile(gaps, 90)), "frames": len(starts)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", default="sample_logs/test-000000")
    ap.add_argument("--checkpoints", default=str(SHIPPED))
    ap.add_argument("--seconds", type=float, default=3.0, help="of re-rendering per measurement")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    frame = read_log(a.log).frames[0]
    segments, colours = ground_truth_segments(frame.boxes, frame.classes)
    lidar = frame.lidar()[:, :3]
    rows = {}
    with inspector_tab([a.log], a.checkpoints) as (_, page, view):
        page.evaluate(PROBE)
        page.get_by_text("next ▶").wait_for(timeout=60_000)
        _settle(page, 1.0)
        show = view.layers.show
        rows["everything on"] = frame_period(page, view, a.seconds)
        for key in [k for k, box in show.items() if box.value]:
            show[key].value = False
            _settle(page)
            rows[f"without {key}"] = frame_period(page, view, a.seconds)
            show[key].value = True
            _settle(page)
        for box in show.values():
            box.value = False
        _settle(page)
        rows["every layer off"] = frame_period(page, view, a.seconds)
        scene = view.client.scene
        for n in (1, 4):
            node = scene.add_line_segments(
                "/bench/segments", np.tile(segments, (n, 1, 1)), np.tile(colours, (n, 1, 1)), thickness=2.5,
                thickness_units="screen",
            )  # fmt: skip
            rows[f"off, + {n * len(segments)} segments"] = frame_period(page, view, a.seconds)
            node.remove()
        for n in (1, 4):
            jitter = np.random.default_rng(0).normal(0.0, 0.05, (n * len(lidar), 3))
            points = np.tile(lidar, (n, 1)) + jitter
            node = scene.add_point_cloud(
                "/bench/points", points, np.full((len(points), 3), 200, np.uint8), point_size=0.06,
                point_shape="circle",
            )  # fmt: skip
            rows[f"off, + {len(points)} points"] = frame_period(page, view, a.seconds)
            node.remove()
    print(f"3D view frame period in Chromium (software rendering), {a.log} frame 0")
    print(f"{'scene':<28} {'p50 ms':>8} {'p90 ms':>8} {'frames':>7}")
    for name, r in rows.items():
        print(f"{name:<28} {r['p50_ms']:>8.1f} {r['p90_ms']:>8.1f} {r['frames']:>7}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
