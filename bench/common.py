"""What the browser benchmarks share: Debian's Chromium as the tests run it, the inspector served
in this process with one tab connected, and this process's memory."""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from inspector.export.viser_recording import free_port  # noqa: E402
from inspector.server import serve  # noqa: E402
from scripts.chromium import CHROMIUM, CHROMIUM_ARGS  # noqa: E402


def rss_mb() -> float:
    """This process's resident memory, MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


@contextmanager
def inspector_tab(logs: list[str], checkpoints: str, viewport=(1400, 900), **serve_args):
    """``(server, page, view)``: the inspector on ``logs`` on a free loopback port, one Chromium
    tab open on it, and that tab's :class:`ClientView`; everything is closed afterwards."""
    from playwright.sync_api import sync_playwright

    server = serve(logs, checkpoints, host="127.0.0.1", port=free_port(), block=False, **serve_args)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
                page.goto(f"http://127.0.0.1:{server.get_port()}")
                deadline = time.monotonic() + 60
                while not server.views and time.monotonic() < deadline:
                    time.sleep(0.1)
                if not server.views:
                    sys.exit("benchmark: error: the browser tab did not connect within 60 s")
                yield server, page, next(iter(server.views.values()))
            finally:
                browser.close()
    finally:
        server.stop()
