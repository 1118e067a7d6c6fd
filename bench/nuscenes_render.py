"""Drawing one nuScenes sample: the devkit's ``render_sample`` against our six cameras plus BEV,
on the same frame of an exported log, in one run (`make bench-nuscenes`; issue target: ours at
least 20x faster).

The log is exported with ``priorlens export --format nuscenes`` and imported back, so both sides
read the same JPEGs from disk. The devkit runs in its own environment (``.venv-nuscenes``, made by
``scripts/nuscenes_env.sh``): ``render_sample`` draws every camera and the lidar with the boxes,
through matplotlib into a PNG. Ours decodes the six JPEGs, draws the ground truth on them, tiles
them, draws the BEV and encodes both as JPEG, as the inspector serves them. Each side is timed
warm (one call first), median over ``--rounds``.

usage: python bench/nuscenes_render.py [--log LOG] [--frame K] [--rounds N] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import cv2  # noqa: E402

from inspector.frame_view import DrawOptions, bev_view, camera_tiles, camera_views  # noqa: E402
from model.data.log import read_log  # noqa: E402
from model.data.nuscenes.exporter import EXPORT_VERSION, export_logs  # noqa: E402
from model.data.nuscenes.importer import import_scene  # noqa: E402
from model.data.nuscenes.results import sample_tokens  # noqa: E402
from model.data.nuscenes.tables import Dataset  # noqa: E402

DEVKIT_PYTHON = REPO / ".venv-nuscenes" / "bin" / "python"
TARGET = 20.0

# Runs in the devkit's environment: imports nothing of priorlens.
DEVKIT_TIMER = """
import json, statistics, sys, time
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
from nuscenes.nuscenes import NuScenes
root, version, token, rounds, out = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5]
nusc = NuScenes(version=version, dataroot=root, verbose=False)
times = []
for i in range(rounds + 1):
    start = time.perf_counter()
    nusc.render_sample(token, out_path=out, verbose=False)
    plt.close("all")
    if i:
        times.append(time.perf_counter() - start)
print(json.dumps({"median_s": statistics.median(times), "times_s": times}))
"""


def ours(frame, rounds: int) -> list[float]:
    """Seconds per drawing of ``frame``'s six cameras and BEV, ground truth on, JPEG-encoded."""
    options = DrawOptions()
    times = []
    for i in range(rounds + 1):
        start = time.perf_counter()
        images = [frame.image(c) for c in frame.rig.camera_names]
        bases = camera_tiles(frame, images, gt=True)
        cameras = camera_views(frame, images, bases, None, options, gt_on_bases=True)
        bev = bev_view(frame, None, options)
        for picture in (cameras, bev):
            ok, _ = cv2.imencode(".jpg", picture[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 85])
            assert ok
        if i:
            times.append(time.perf_counter() - start)
    return times


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", default="sample_logs/test-000000")
    ap.add_argument("--frame", type=int, default=0)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    if not DEVKIT_PYTHON.exists():
        print(f"{DEVKIT_PYTHON}: missing; `bash scripts/nuscenes_env.sh` (or make check-nuscenes) makes it")
        return 2
    log = read_log(a.log)
    with tempfile.TemporaryDirectory() as tmp:
        root = export_logs([log], Path(tmp) / "nuscenes")
        version = EXPORT_VERSION
        ds = Dataset.open(root, version)
        back = read_log(import_scene(ds, ds.scenes()[0], Path(tmp) / "logs"))
        frame = back.frames[a.frame]
        token = sample_tokens(back)[a.frame]
        png = str(Path(tmp) / "devkit.png")
        run = subprocess.run(
            [str(DEVKIT_PYTHON), "-c", DEVKIT_TIMER, str(root), version, token, str(a.rounds), png],
            capture_output=True, text=True, check=False,
        )  # fmt: skip
        if run.returncode:
            print(f"the devkit's render_sample failed: {run.stderr.strip().splitlines()[-1:]}")
            return 1
        devkit = json.loads(run.stdout.strip().splitlines()[-1])
        mine = ours(frame, a.rounds)
    figures = {
        "devkit_render_sample_ms": 1000 * devkit["median_s"],
        "priorlens_cameras_bev_ms": 1000 * statistics.median(mine),
    }
    figures["speedup"] = figures["devkit_render_sample_ms"] / figures["priorlens_cameras_bev_ms"]
    print(f"frame {a.frame} of {a.log} as exported to nuScenes and imported back; median of {a.rounds}, warm")
    print(
        f"the devkit's render_sample (6 cameras + lidar, matplotlib PNG): {figures['devkit_render_sample_ms']:8.1f} ms"
    )
    print(
        f"priorlens six cameras + BEV (decode, draw, tile, JPEG):       {figures['priorlens_cameras_bev_ms']:8.1f} ms"
    )
    print(f"priorlens is {figures['speedup']:.1f}x faster (target >= {TARGET:.0f}x)")
    if a.json:
        Path(a.json).write_text(json.dumps(figures, indent=1) + "\n")
    return 0 if figures["speedup"] >= TARGET else 1


if __name__ == "__main__":
    sys.exit(main())
