"""Server-side latency at real size: the frame step (backbone included) and the prior toggle on
the real nuScenes keyframe (six 1600x900 cameras), against the synthetic sample log (six 384x224
cameras) in the same run, with the shipped models (DESIGN.md: a real-size frame step within
400 ms, p50; a prior toggle within 100 ms).

The keyframe is one frame; the benchmark writes it ``2 * --steps + 1`` times into a scratch log
(the same JPEGs, new frame indices), so that every step is to a frame the inspector has not seen:
its images are decoded, the backbone runs and the decoder runs, as on a real sequence. A headless
Chromium tab is connected, and each change is made through its GUI handles and timed from the
change to the last message queued for the tab (as ``bench/inspector_latency.py``). Each log gets
``--steps`` frame steps each followed at once by a toggle of the query priors (a decoder run),
then ``--steps`` more whose toggle waits until the inspector has prepared what the tab likely
shows next (a user looking first: the toggle is drawing only). The backbone sees a 1600x900
camera scaled to its training rig's focal length (``model.data.domain``).

usage: python bench/real_size.py [--real LOG] [--synthetic LOG] [--steps N] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
from common import inspector_tab

from model.data.domain import backbone_input_size
from model.data.log import LogWriter, read_log
from model.detector.zoo import SHIPPED
from model.priors.sources import BackboneSource

BUDGETS_MS = {"frame": 400.0, "prior toggle": 100.0, "toggle after a look": 100.0}
CHECKPOINTS = str(SHIPPED)


def repeated(log_dir: str, frames: int, out: Path) -> Path:
    """The first frame of the log ``log_dir`` written ``frames`` times into a log at ``out``."""
    log = read_log(log_dir)
    frame = log.frames[0]
    boxes = [
        {"track_id": int(t), "class": ("vehicle", "human")[int(c)], "center": b[:3].tolist(), "size": b[3:6].tolist(),
         "yaw": float(b[6])}
        for b, c, t in zip(frame.boxes, frame.classes, frame.track_ids)
    ]  # fmt: skip
    jpegs = {c: frame.jpeg(c) for c in log.rig.camera_names}
    with LogWriter(out, log.rig, name=f"{log.name} x{frames}", source=log.source) as writer:
        for k in range(frames):
            writer.add_frame(
                index=k, timestamp=0.5 * k, T_world_ego=frame.T_world_ego, boxes=boxes, images=None, jpegs=jpegs,
                lidar=frame.lidar(), camera_poses=frame.camera_poses,
            )  # fmt: skip
    return out


def measure(view, steps: int) -> dict[str, dict[str, float]]:
    """The p50 and p95 of ``steps`` frame steps, each followed at once by a prior toggle (a
    decoder run), then of ``steps`` more, each toggle made once the inspector has prepared what
    the tab likely shows next (the variants one checkbox away: as when a user looks first)."""
    view.timings.clear()
    query = view.model_panel.prior_boxes["query"]
    for _ in range(steps):
        view.playback.step(1)
        query.value = not query.value
    for _ in range(steps):
        view.playback.step(1)
        view.timings["frame"].pop()  # prepared while the last frame was looked at: not counted
        if not view.shared.prefetch.wait_settled(timeout=60):
            sys.exit("real_size: error: the prefetcher did not settle within 60 s")
        query.value = not query.value
        view.timings.setdefault("toggle after a look", []).append(view.timings["prior toggle"].pop())
    out = {}
    for name in BUDGETS_MS:
        t = np.array(view.timings.get(name, [np.nan]))
        out[name] = {"p50_ms": float(np.percentile(t, 50)), "p95_ms": float(np.percentile(t, 95)), "n": len(t)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real", default="sample_logs/nuscenes-demo")
    ap.add_argument("--synthetic", default="sample_logs/test-000000")
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        real = repeated(a.real, 2 * a.steps + 1, Path(tmp) / "real")
        rig = read_log(real).rig
        size = backbone_input_size(BackboneSource(SHIPPED / "backbone").trained_on, rig)
        rows = {}
        with inspector_tab([a.synthetic, str(real)], CHECKPOINTS, viewport=(1280, 720)) as (_, _page, view):
            if view.shared.inspection is None or "feat,loc" not in view.shared.inspection.variants:
                sys.exit(f"real_size: error: {CHECKPOINTS}: expected the feat,loc and feat,loc,query decoders")
            rows["synthetic"] = measure(view, a.steps)
            view.set_log(1)
            rows["real"] = measure(view, a.steps)
    camera = rig.cameras[0]
    rows["real"]["backbone_input"] = {"height": size[0], "width": size[1]} if size else None
    seen = f"{size[1]}x{size[0]}" if size else "them as they are"
    print(f"real-size latency, server side, {a.steps} steps a log; real: {camera.width}x{camera.height} cameras, "
          f"the backbone sees {seen}")  # fmt: skip
    print(f"{'log':<10} {'change':<20} {'p50 ms':>8} {'p95 ms':>8} {'budget':>8}")
    for log in ("synthetic", "real"):
        for name, budget in BUDGETS_MS.items():
            r = rows[log][name]
            shown = 300.0 if (log, name) == ("synthetic", "frame") else budget
            print(f"{log:<10} {name:<20} {r['p50_ms']:>8.1f} {r['p95_ms']:>8.1f} {shown:>8.0f}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
