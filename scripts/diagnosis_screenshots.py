"""Screenshots of the inspector for docs/detector.md's diagnosis: the same frame under vanilla and
under all priors, at the last decoder block, with the BEV beside the 3D scene.

usage: python scripts/diagnosis_screenshots.py [--log LOG] [--frame N] [--checkpoints DIR] [--out DIR]

The inspector runs in this process on 127.0.0.1; each variant is set on the server side of the
tab (as a click on the variant dropdown would), then Debian's Chromium saves what the page shows.
"""

from __future__ import annotations

import argparse
import re
import socket
import sys
import time
from pathlib import Path

from playwright.sync_api import expect, sync_playwright

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from inspector.server import serve  # noqa: E402
from model.detector.zoo import SHIPPED  # noqa: E402
from scripts.chromium import CHROMIUM, CHROMIUM_ARGS  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", default="sample_logs/test-000000")
    ap.add_argument("--frame", type=int, default=12)
    ap.add_argument("--checkpoints", default=str(SHIPPED))
    ap.add_argument("--variants", nargs="+", default=["none", "feat,loc,query"])
    ap.add_argument("--out", default="docs")
    a = ap.parse_args()
    server = serve([a.log], a.checkpoints, host="127.0.0.1", port=free_port(), block=False)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.goto(f"http://127.0.0.1:{server.get_port()}")
            expect(page.get_by_text(re.compile(r"Frame 0 / \d+"))).to_be_visible(timeout=120_000)
            # viser's notice that this browser renders WebGL in software covers part of the scene.
            notice = page.get_by_text("Software WebGL rendering detected")
            if notice.count():
                page.locator(".mantine-Notification-root").filter(has=notice).locator("button").click()
                expect(notice).to_have_count(0)
            (view,) = server.views.values()
            view.playback.frame_slider.value = a.frame
            for variant in a.variants:
                view.set_variant(variant)
                time.sleep(4.0)  # the scene and the images reach the page
                out = Path(a.out) / f"diagnosis-{variant.replace(',', '-')}.png"
                page.screenshot(path=str(out))
                print(out)
            browser.close()
    finally:
        server.stop()


if __name__ == "__main__":
    main()
