"""Presets and log generation: ``priorlens synth``.

Each preset owns a disjoint range of seeds, so train, validation and test logs never share a
world. Log ``i`` of a preset uses seed ``PRESET_BASE[preset] + i``.
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.data.log import LogWriter
from model.data.synth.render import Renderer
from model.data.synth.rig import DEFAULT_HEIGHT, DEFAULT_WIDTH, make_rig
from model.data.synth.world import draw_world

PRESET_BASE = {"train": 1_000_000, "val": 2_000_000, "test": 3_000_000}
PRESET_SPAN = 1_000_000  # logs per preset
RENDER_THREADS = 2  # frames rendered at once
RENDER_AHEAD = 3  # frames in flight (bounds the memory held by rendered, unwritten frames)


@dataclass(frozen=True)
class SynthOptions:
    """What to write for each log. ``compact`` (the committed sample logs) halves the lidar's
    azimuth steps, stores its points as float16 and JPEGs at quality 80."""

    frames: int = 40
    width: int = DEFAULT_WIDTH
    height: int = DEFAULT_HEIGHT
    dense: bool = True
    lidar: bool = True
    compact: bool = False


def preset_seed(preset: str, index: int) -> int:
    if preset not in PRESET_BASE:
        raise ValueError(f"--preset: expected one of {sorted(PRESET_BASE)}, got {preset!r}")
    if not 0 <= index < PRESET_SPAN:
        raise ValueError(f"--seed: expected 0 <= seed < {PRESET_SPAN}, got {index}")
    return PRESET_BASE[preset] + index


def log_name(preset: str, index: int) -> str:
    return f"{preset}-{index:06d}"


def generate_log(preset: str, index: int, out_dir: Path, opts: SynthOptions, progress=None) -> Path:
    """Draw, render and write one log; returns its folder. ``progress`` is called once a frame."""
    seed = preset_seed(preset, index)
    world = draw_world(seed, opts.frames)
    rig = make_rig(np.random.default_rng([seed, 1]), opts.width, opts.height)
    renderer = Renderer(world, rig, lidar_beams=32 if opts.lidar else 0, lidar_azimuths=512 if opts.compact else 1024)
    source = {
        "kind": "synthetic",
        "preset": preset,
        "seed": seed,
        "lighting": world.lighting.name,
        "lanes_per_direction": world.layout.lanes_per_direction,
        "clutter": world.clutter_counts,
    }
    path = Path(out_dir) / log_name(preset, index)
    with (
        LogWriter(path, rig, name=path.name, source=source, jpeg_quality=80 if opts.compact else 90) as w,
        ThreadPoolExecutor(RENDER_THREADS) as renderers,
        ThreadPoolExecutor(1) as encoder,
    ):
        # Frames are independent given the world, so two are rendered at once (numpy, OpenCV and
        # open3d release the GIL); one encoder thread writes them in order while the next render.
        window = deque(renderers.submit(renderer.render, i) for i in range(min(RENDER_AHEAD, opts.frames)))
        pending = None
        for i in range(opts.frames):
            fr = window.popleft().result()
            if i + RENDER_AHEAD < opts.frames:
                window.append(renderers.submit(renderer.render, i + RENDER_AHEAD))
            if pending is not None:
                pending.result()
                if progress:
                    progress()
            pending = encoder.submit(_write_frame, w, fr, opts)
        if pending is not None:
            pending.result()
            if progress:
                progress()
    return path


def _write_frame(w: LogWriter, fr, opts: SynthOptions) -> None:
    lidar = None
    if opts.lidar:
        lidar = fr.lidar.astype(np.float16) if opts.compact else fr.lidar
    w.add_frame(
        index=fr.index,
        timestamp=fr.timestamp,
        T_world_ego=fr.T_world_ego,
        boxes=fr.boxes,
        images={n: c.rgb for n, c in fr.cameras.items()},
        lidar=lidar,
        depth={n: c.depth for n, c in fr.cameras.items()} if opts.dense else None,
        instances={n: c.instances for n, c in fr.cameras.items()} if opts.dense else None,
        boxes_2d={n: c.boxes_2d for n, c in fr.cameras.items()},
    )


def generate_log_quiet(args: tuple) -> Path:
    return generate_log(*args)


#: Logs of each preset that eval-backbone generates when none are on disk.
PRESET_LOGS = {"val": 6, "test": 8}
PRESET_FRAMES = 40


def preset_logs(presets_dir: Path, preset: str) -> list:
    """The preset's evaluation logs under ``presets_dir/preset``, generated when missing."""
    from model.data.log import open_logs

    folder = presets_dir / preset
    n = PRESET_LOGS[preset]
    missing = [i for i in range(n) if not (folder / log_name(preset, i) / "manifest.json").is_file()]
    for i in missing:
        print(f"generating {preset} log {i + 1}/{n} into {folder}")
        generate_log(preset, i, folder, SynthOptions(frames=PRESET_FRAMES))
    return open_logs([str(folder / log_name(preset, i)) for i in range(n)])
