"""Playback as the server alone sustains it: the frames a tab draws and sends per second while it
plays, with no page rendering on these cores. The tab is connected by a websocket client that
reads every message and drops it (it speaks just enough of viser's protocol to be taken for a
browser: the camera message that opens a tab). A browser on a machine with a GPU costs the
server's cores next to nothing; the software-rendered Chromium of ``bench/browser_latency.py``
takes about one of the two, which is why its playback is lower.

Plays at ``--fps`` until 30 frames have been drawn, twice: first over frames never computed (the
backbone and the decoder run, in the background worker or the tab), then from the first frame
again once every frame's result is cached (drawing and sending only). For each: frames drawn per second,
frames dropped to keep time, the tab's step p50, and the process's CPU per frame drawn and cores
busy (the reading client included: a few percent).

usage: python bench/server_playback.py [--log LOG] [--checkpoints DIR] [--fps N] [--json OUT]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import resource
import sys
import threading
import time
from pathlib import Path

import msgspec
import numpy as np
import viser
import websockets
from common import free_port, serve

from model.detector.zoo import SHIPPED

FRAMES = 30


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _reader(port: int, received: list[int]) -> None:
    """A tab that reads and drops what the server sends; opened by the camera message a browser's
    client sends first (viser counts a client as connected after it)."""

    async def run() -> None:
        url = f"ws://127.0.0.1:{port}"
        async with websockets.connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
            camera = {
                "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, -10.0, 10.0],
                "fov": 1.0, "near": 0.01, "far": 1000.0, "image_height": 900, "image_width": 700,
                "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0],
            }  # fmt: skip
            await ws.send(msgspec.msgpack.encode(camera))
            while True:
                received[0] += len(await ws.recv())

    with contextlib.suppress(websockets.exceptions.ConnectionClosed):  # the server stopped
        asyncio.run(run())


def play(view, fps: int) -> dict:
    """Play at ``fps`` until :data:`FRAMES` frames are drawn; what it sustained."""
    playback = view.playback
    playback.fps.value = fps
    view.timings.pop("frame", None)
    shown, dropped, cpu, start = playback.shown, playback.dropped, _cpu_s(), time.monotonic()
    playback.playing.value = True
    deadline = start + FRAMES / fps * 10 + 30
    while playback.shown - shown < FRAMES and time.monotonic() < deadline:
        time.sleep(0.01)
    playback.playing.value = False
    seconds, cpu = time.monotonic() - start, _cpu_s() - cpu
    drawn = playback.shown - shown
    steps = view.timings.get("frame", [])
    return {
        "fps_asked": fps,
        "drawn": drawn,
        "drawn_per_s": drawn / seconds,
        "dropped": playback.dropped - dropped,
        "step_p50_ms": float(np.median(steps)) if steps else float("nan"),
        "cpu_ms_per_frame": 1000 * cpu / max(drawn, 1),
        "cores_busy": cpu / seconds,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", default="sample_logs/test-000000")
    ap.add_argument("--checkpoints", default=str(SHIPPED))
    ap.add_argument("--fps", type=int, default=10)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    port = free_port()
    server = serve([a.log], a.checkpoints, host="127.0.0.1", port=port, block=False)
    try:
        received = [0]
        threading.Thread(target=_reader, args=(port, received), daemon=True).start()
        deadline = time.monotonic() + 60
        while not server.views and time.monotonic() < deadline:
            time.sleep(0.05)
        if not server.views:
            sys.exit("server_playback: error: the reading client did not connect within 60 s")
        view = next(iter(server.views.values()))
        if len(view.log) < FRAMES:
            sys.exit(f"server_playback: error: {a.log}: expected at least {FRAMES} frames, got {len(view.log)}")
        time.sleep(2.0)  # the first frame drawn, the prefetching of the next ones settled
        rows = {"first play": play(view, a.fps)}
        view.playback.frame_slider.value = 0
        for frame in view.log.frames[:FRAMES]:  # the frames a second play shows, each computed now
            view.shared.inspection.run(frame, view.state.variant, view.state.what)
        time.sleep(1.0)
        rows["cached"] = play(view, a.fps)
    finally:
        server.stop()
    print(f"playback on the server alone (no page rendering), {a.log}, {a.fps} FPS asked, {FRAMES} frames")
    print(f"{'play':<11} {'drawn/s':>8} {'dropped':>8} {'step p50':>9} {'CPU/frame':>10} {'cores':>6}")
    for name, r in rows.items():
        print(
            f"{name:<11} {r['drawn_per_s']:>8.2f} {r['dropped']:>8} {r['step_p50_ms']:>7.1f}ms "
            f"{r['cpu_ms_per_frame']:>8.0f}ms {r['cores_busy']:>6.2f}"
        )
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
