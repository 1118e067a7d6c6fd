"""Synthetic frames per second on this machine: 6 cameras at the default resolution, dense ground
truth and lidar, with and without encoding the files a log stores.

usage: python bench/synth_fps.py [--frames N] [--workers W]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from model.data.log import DEPTH_SCALE, encode_jpeg, encode_png16
from model.data.synth.generate import SynthOptions, generate_log, generate_log_quiet, preset_seed
from model.data.synth.render import Renderer
from model.data.synth.rig import DEFAULT_HEIGHT, DEFAULT_WIDTH, make_rig
from model.data.synth.world import draw_world


def encode(frame) -> int:
    """Encode a rendered frame as a log stores it; returns the bytes written."""
    size = 0
    for cam in frame.cameras.values():
        size += len(encode_jpeg(cam.rgb, 90))
        size += len(encode_png16(np.clip(np.round(cam.depth * DEPTH_SCALE), 0, 65535)))
        size += len(encode_png16(cam.instances))
    return size + frame.lidar.nbytes


def run(log_index: int, frames: int) -> tuple[float, float, float]:
    """Seconds to render ``frames`` frames, seconds to encode them, and seconds to draw the world."""
    t0 = time.perf_counter()
    seed = preset_seed("test", log_index)
    world = draw_world(seed, frames)
    renderer = Renderer(world, make_rig(np.random.default_rng([seed, 1])))
    t_world = time.perf_counter() - t0
    render = enc = 0.0
    for i in range(frames):
        t = time.perf_counter()
        fr = renderer.render(i)
        render += time.perf_counter() - t
        t = time.perf_counter()
        encode(fr)
        enc += time.perf_counter() - t
    return render, enc, t_world


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None, help="also write the figures to this file")
    a = ap.parse_args()
    figures = {}
    print(f"synthetic world, 6 cameras at {DEFAULT_WIDTH}x{DEFAULT_HEIGHT}, {os.cpu_count()} cores, {a.frames} frames")
    render, enc, t_world = run(0, a.frames)
    print(f"  draw world:              {t_world:6.2f} s per log")
    print(f"  render only:             {a.frames / render:6.2f} frames/s ({1000 * render / a.frames:.0f} ms/frame)")
    print(
        f"  render + encode:         {a.frames / (render + enc):6.2f} frames/s "
        f"(encode {1000 * enc / a.frames:.0f} ms/frame)"
    )
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        generate_log("test", 0, Path(tmp), SynthOptions(frames=a.frames))
        wall = time.perf_counter() - t
    print(f"  priorlens synth, 1 log:  {a.frames / wall:6.2f} frames/s (draw, render, encode, write; overlapped)")
    figures["render_fps"], figures["synth_fps_1_process"] = a.frames / render, a.frames / wall
    if a.workers > 1:
        t = time.perf_counter()
        with ProcessPoolExecutor(a.workers) as pool:
            list(pool.map(run, range(a.workers), [a.frames] * a.workers))
        wall = time.perf_counter() - t
        total = a.workers * a.frames
        print(f"  {a.workers} workers (one log each): {total / wall:6.2f} frames/s, world drawing included")
        figures[f"synth_fps_{a.workers}_workers"] = total / wall
        with tempfile.TemporaryDirectory() as tmp:
            jobs = [("test", i, Path(tmp), SynthOptions(frames=a.frames)) for i in range(a.workers)]
            t = time.perf_counter()
            with ProcessPoolExecutor(a.workers) as pool:
                list(pool.map(generate_log_quiet, jobs))
            wall = time.perf_counter() - t
        print(f"  priorlens synth --workers {a.workers}: {total / wall:6.2f} frames/s (the command: files written too)")
        figures[f"synth_cli_fps_{a.workers}_workers"] = total / wall
    if a.json:
        Path(a.json).write_text(json.dumps(figures, indent=1) + "\n")


if __name__ == "__main__":
    main()
