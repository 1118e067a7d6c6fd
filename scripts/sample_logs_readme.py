"""Write sample_logs/README.md: what the committed sample logs hold, per class and distance band.

usage: python scripts/sample_logs_readme.py [sample_logs]
"""

from __future__ import annotations

import sys
from pathlib import Path

from inspector.info import log_statistics, statistics_markdown
from model.atomic import atomic_write_text
from model.data.log import read_log

HEADER = """# Sample logs

Two logs of the synthetic test preset (seeds never used for training) and one real nuScenes
keyframe, written by

    make sample-logs   # priorlens synth --preset test --logs 2 --frames 30 --seed 0 --out sample_logs --sample
                       # priorlens import mmdet3d ../shared/data/nuscenes-demo/...pkl (into nuscenes-demo)

`--sample` stores the synthetic logs compactly: JPEG quality 80 and a lidar of 32 beams x 512
azimuth steps in float16. Each of their frames has six 384x224 camera images, z-depth and instance
maps per camera, 3D boxes and per-camera 2D boxes.

`nuscenes-demo` is the keyframe that mmdetection3d ships in `demo/data/nuscenes/` (nuScenes
v1.0-mini, scene log n015-2018-07-24-11-22-45+0800, sample ca9a282c9e77460f8360f564131a8af5,
Singapore one-north), imported from its info file: six 1600x900 camera JPEGs byte for byte, the
LIDAR_TOP sweep, 42 annotations of our classes, and each camera posed at its own time
(docs/nuscenes.md). **Licence: nuScenes is © Motional, released under CC BY-NC-SA 4.0
(non-commercial, share-alike, attribution); this log keeps that licence.** The shipped models were
trained on the synthetic world only: on this frame the inspector says so.

`make demo` opens all three, the synthetic ones first. Box counts are instances over all frames;
tracks are distinct objects; distance is bird's-eye-view distance from the ego.

`checkpoints/` holds what we trained, in float16: `backbone.{safetensors,json}`, the 2D prior
backbone (`docs/backbone.md`), and `detector-<variant>.{safetensors,json}` for the five decoder
variants (`none`, `feat`, `feat-loc`, `feat-loc-query`, `feat-lidar`), the depth-guided variant
(`feat-loc-depth-query`) and the single-camera baseline (`single-camera`), with the learning histories
of the two overfitting runs, `overfit-<variant>.json` (`docs/detector.md`, `docs/results.md`).
`make retrain` retrains all of it from scratch.
"""


def main(root: str = "sample_logs") -> None:
    parts = [HEADER]
    for path in sorted(p for p in Path(root).iterdir() if (p / "manifest.json").is_file()):
        log = read_log(path)
        stats = log_statistics(log)
        src = log.source
        if src.get("kind") == "synthetic":
            said = f"seed {src.get('seed')}, {src.get('lighting')} lighting, "
            said += f"{src.get('lanes_per_direction')} lane(s) per direction, {len(log)} frames"
        else:
            said = f"{path.name}: real, imported from {src.get('kind')} ({src.get('info', '')}), {len(log)} frame(s)"
        parts.append(f"\n## {log.name}\n\n{said}\n\n" + statistics_markdown(stats))
    atomic_write_text(Path(root) / "README.md", "\n".join(parts))
    print(Path(root) / "README.md")


if __name__ == "__main__":
    main(*sys.argv[1:])
