"""Where a prior toggle's time goes, press by press: Debian's Chromium on a sample log, each toggle
after a frame step and two seconds alone (the tab has staged the result by then, so the scene
change is a switch of visibility). For each press, in milliseconds after it (the page's clock;
the server's times are moved onto it by one clock reading taken just before):

- the server: when the tab's handler started, and when it sent its batches (the view images,
  the scene, then the hidden blocks of the result);
- the page: when the scene messages reached its queue, when both view images had loaded, and
  when the 3D view's first frames after the press ended;
- the latency ``bench/browser_latency.py`` reports for it.

usage: python bench/toggle_timeline.py [--log LOG] [--checkpoints DIR] [--presses N]
"""

from __future__ import annotations

import argparse
import time

from browser_latency import IDLE_S, PROBE, _press, _settle
from common import inspector_tab

from model.detector.zoo import SHIPPED

#: The page's own record of one press at index ``n``: scene message arrivals, image loads and
#: frame ends after it, in ms after the press.
AFTER_PRESS = """(n) => {
  const t0 = window.__presses[n];
  const after = (times) => [...new Set(times.filter((t) => t > t0).map((t) => Math.round(t - t0)))];
  return {
    scene: after(window.__sceneMessages),
    images: after(window.__changes.map(([, t]) => t)),
    frames: after(window.__frames.map(([t]) => t)),
  };
}"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", default="sample_logs/test-000000")
    ap.add_argument("--checkpoints", default=str(SHIPPED))
    ap.add_argument("--presses", type=int, default=6)
    a = ap.parse_args()
    with inspector_tab([a.log], a.checkpoints) as (_, page, view):
        marks: list[tuple[str, float]] = []
        handle, send = view.timed, view.client.flush
        view.timed = lambda name, fn: (marks.append(("handler", time.monotonic())), handle(name, fn))[1]
        view.client.flush = lambda: (marks.append(("sent", time.monotonic())), send())[1]
        page.evaluate(PROBE)
        page.get_by_text("next ▶").wait_for(timeout=60_000)
        _settle(page, 1.0)
        print(f"a prior toggle after {IDLE_S:.0f} s alone, ms after the press ({a.log})")
        print(f"{'latency':>7}  {'handler':>7}  {'server sent':<16} {'scene in page':<14} {'images':<7} first frames")
        for _ in range(min(a.presses, len(view.log) - 1)):
            _press(page, lambda: page.get_by_text("next ▶").click())
            _settle(page)
            time.sleep(IDLE_S)
            before = time.monotonic()
            page_now = page.evaluate("() => performance.now()")
            offset = 500 * (before + time.monotonic()) - page_now  # server ms = page ms + offset
            n = page.evaluate("() => window.__presses.length")
            del marks[:]
            latency = _press(page, lambda: page.get_by_label("Query priors").click())
            time.sleep(0.8)
            t0 = page.evaluate(f"() => window.__presses[{n}]")
            seen = page.evaluate(AFTER_PRESS, n)
            server = {k: [round(1000 * t - offset - t0) for name, t in marks if name == k] for k in ("handler", "sent")}
            shown = f"{latency:.0f}" if latency is not None else "-"
            print(
                f"{shown:>7}  {str(server['handler'][:1]):>7}  {str(server['sent'][:3]):<16} "
                f"{str(seen['scene'][:2]):<14} {str(seen['images'][:1]):<7} {seen['frames'][:3]}"
            )


if __name__ == "__main__":
    main()
