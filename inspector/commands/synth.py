"""``priorlens synth``: generate synthetic multi-camera logs of a preset."""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from tqdm import tqdm

from model.errors import UserError


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("synth", help="generate synthetic multi-camera logs")
    p.add_argument("--preset", choices=["train", "val", "test"], required=True)
    p.add_argument("--logs", type=int, default=1, help="number of logs (default 1)")
    p.add_argument("--frames", type=int, default=40, help="frames per log (default 40)")
    p.add_argument("--seed", type=int, default=0, help="index of the first log within the preset")
    p.add_argument("--out", required=True, help="folder that receives one sub-folder per log")
    p.add_argument("--width", type=int, default=None, help="image width in pixels (default 384)")
    p.add_argument("--height", type=int, default=None, help="image height in pixels (default 224)")
    p.add_argument("--no-dense", action="store_true", help="skip depth and instance maps")
    p.add_argument("--no-lidar", action="store_true", help="skip the lidar sweep")
    p.add_argument("--sample", action="store_true", help="compact storage for committed sample logs")
    p.add_argument("--workers", type=int, default=1, help="logs generated in parallel (default 1)")
    p.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    """Generate ``--logs`` logs of ``--preset`` into ``--out``."""
    from model.data.synth.generate import PRESET_SPAN, SynthOptions, generate_log, generate_log_quiet, preset_seed
    from model.data.synth.rig import DEFAULT_HEIGHT, DEFAULT_WIDTH

    for flag, value, lo in (("--logs", a.logs, 1), ("--frames", a.frames, 1), ("--workers", a.workers, 1)):
        if value < lo:
            raise UserError(f"{flag}: expected an integer >= {lo}, got {value}")
    try:
        preset_seed(a.preset, a.seed)
    except ValueError as e:
        raise UserError(str(e)) from None
    if a.seed + a.logs > PRESET_SPAN:
        raise UserError(
            f"--seed/--logs: logs {a.seed}..{a.seed + a.logs - 1} run past the preset's {PRESET_SPAN} seeds"
        )
    width, height = a.width or DEFAULT_WIDTH, a.height or DEFAULT_HEIGHT
    if width < 32 or height < 32:
        raise UserError(f"--width/--height: expected at least 32 pixels, got {width}x{height}")
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out: {out} exists and is not a folder")
    opts = SynthOptions(a.frames, width, height, not a.no_dense, not a.no_lidar, a.sample)
    jobs = [(a.preset, a.seed + i, out, opts) for i in range(a.logs)]
    with tqdm(total=a.logs * a.frames, unit="frame", desc=f"synth {a.preset}") as bar:
        if a.workers == 1:
            for job in jobs:
                path = generate_log(*job, progress=bar.update)
                bar.write(f"wrote {path}")
        else:
            with ProcessPoolExecutor(a.workers) as pool:
                for path in pool.map(generate_log_quiet, jobs):
                    bar.update(a.frames)
                    bar.write(f"wrote {path}")
    return 0
