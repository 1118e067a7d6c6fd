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

Two logs of the synthetic test preset (seeds never used for training), written by

    make sample-logs   # priorlens synth --preset test --logs 2 --frames 30 --seed 0 --out sample_logs --sample

`--sample` stores them compactly: JPEG quality 80 and a lidar of 32 beams x 512 azimuth steps in
float16. Each frame has six 384x224 camera images, z-depth and instance maps per camera, 3D boxes
and per-camera 2D boxes. `make demo` opens them. Box counts are instances over all frames; tracks
are distinct objects; distance is bird's-eye-view distance from the ego.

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
        parts.append(
            f"\n## {log.name}\n\nseed {src.get('seed')}, {src.get('lighting')} lighting, "
            f"{src.get('lanes_per_direction')} lane(s) per direction, {len(log)} frames\n\n"
            + statistics_markdown(stats)
        )
    atomic_write_text(Path(root) / "README.md", "\n".join(parts))
    print(Path(root) / "README.md")


if __name__ == "__main__":
    main(*sys.argv[1:])
