"""The inspector server's memory over a long session: RSS against frames shown.

A headless Chromium tab is connected (the server draws and sends for a real client). The session
steps through every frame of the logs, one after another and round again, and flips the query
priors on every step, so that the caches see new (frame, variant) keys all along and have to
evict. The server's RSS is read every ``--every`` frames. The issue's target: once the caches have
filled, RSS levels off within 20 % of its value at frame 200.

usage: python bench/memory.py [--frames 1000] [--every 50] [--cache-mb 1024] [--png docs/memory.png]
"""

from __future__ import annotations

import argparse
import ctypes
import json
from pathlib import Path

from common import inspector_tab, rss_mb
from tqdm import tqdm

from model.detector.zoo import SAMPLE_LOGS, SHIPPED


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="*", default=list(SAMPLE_LOGS))
    ap.add_argument("--checkpoints", default=str(SHIPPED))
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--every", type=int, default=50)
    ap.add_argument("--cache-mb", type=int, default=1024)
    ap.add_argument("--png", default=None, help="write the curve as a PNG")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    with inspector_tab(a.logs, a.checkpoints, cache_bytes=a.cache_mb << 20) as (_, _page, view):
        names = view.shared.names
        curve = [(0, rss_mb(), 0.0)]
        for shown in tqdm(range(1, a.frames + 1), desc="frames", unit="frame"):
            if view.state.frame == len(view.log) - 1 and len(names) > 1:  # on to the next log
                dropdown = view.playback.log_dropdown
                dropdown.value = names[(names.index(dropdown.value) + 1) % len(names)]
            else:
                view.playback.step(1)
            query = view.model_panel.prior_boxes["query"]
            query.value = not query.value
            if shown % a.every == 0:
                cached = view.shared.inspection.cached_bytes / 2**20 if view.shared.inspection else 0.0
                curve.append((shown, rss_mb(), cached))
    print(f"server RSS over {a.frames} frames (cache budget {a.cache_mb} MB)")
    print(f"{'frames':>7} {'RSS MB':>8} {'cached MB':>10}")
    for shown, rss, cached in curve:
        print(f"{shown:>7} {rss:>8.0f} {cached:>10.0f}")
    summary = {}
    at_200 = next((rss for shown, rss, _ in curve if shown >= 200), None)
    if at_200:
        last = curve[-1][1]
        peak = max(rss for shown, rss, _ in curve if shown >= 200)
        summary = {"rss_mb_at_200": at_200, "rss_mb_end": last, "growth_after_200": peak / at_200 - 1}
        print(
            f"RSS at frame 200 {at_200:.0f} MB, at the end {last:.0f} MB ({last / at_200 - 1:+.0%}), "
            f"peak after 200 {peak:.0f} MB ({peak / at_200 - 1:+.0%}); target within +20 %"
        )
    try:  # what the allocator holds but does not use
        ctypes.CDLL("libc.so.6").malloc_trim(0)
        print(f"after malloc_trim: {rss_mb():.0f} MB")
    except OSError:
        pass
    if a.json:
        points = [dict(zip(("frames", "rss_mb", "cached_mb"), c)) for c in curve]
        Path(a.json).write_text(json.dumps({"curve": points, **summary}, indent=1) + "\n")
    if a.png:
        import numpy as np

        from inspector.plots import line_plot, png_bytes
        from model.atomic import atomic_write_bytes

        x = np.array([c[0] for c in curve], float)
        series = {"server RSS": (x, np.array([c[1] for c in curve])), "cached": (x, np.array([c[2] for c in curve]))}
        atomic_write_bytes(a.png, png_bytes(line_plot(series, "inspector server memory (MB) over frames shown", False)))
        print(f"wrote {a.png}")


if __name__ == "__main__":
    main()
