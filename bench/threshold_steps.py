"""A drag of the score threshold, step by step: Debian's Chromium on a sample log clicks the
*Score threshold* slider's track one step (0.05) up at a time, from 0.10 and again from 0.50
(eight steps each), each click once the page has settled after the last. For each step it prints
the latency ``bench/browser_latency.py`` reports (from the click to both view images changed and
the 3D view drawn with the change) and how many scene messages the server sent for it: one or two
for a switch of the score bands' visibility, dozens for a redraw. A step whose view images do not
change (no prediction crosses it) cannot be timed and shows as ``-``. Ends with the p50 of the
steps timed and the server's own p50 (``ClientView.timings``).

usage: python bench/threshold_steps.py [--log LOG] [--checkpoints DIR] [--json OUT]
"""

from __future__ import annotations

import argparse
import functools
import json
from pathlib import Path

import numpy as np
from browser_latency import PROBE, _click_slider, _settle, _wait_shown
from common import inspector_tab

from model.detector.zoo import SHIPPED

STARTS = (0.1, 0.5)
STEPS = 8
#: How long to wait for a step to show: one whose view images do not change never does.
TIMEOUT_S = 3.0


def _step(page, click) -> float | None:
    """Do ``click`` and return its latency (ms) as ``bench/browser_latency.py`` measures it."""
    before = page.evaluate("() => window.__presses.length")
    click()
    since = None
    for _ in range(200):
        since = page.evaluate(f"() => window.__presses[{before}] ?? null")
        if since is not None:
            break
    return _wait_shown(page, since, TIMEOUT_S) if since is not None else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", default="sample_logs/test-000000")
    ap.add_argument("--checkpoints", default=str(SHIPPED))
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    steps = []
    with inspector_tab([a.log], a.checkpoints) as (_, page, view):
        page.evaluate(PROBE)
        page.get_by_text("next ▶").wait_for(timeout=60_000)
        _settle(page, 1.0)
        score = view.model_panel.score_slider
        print(f"score-threshold steps in Chromium, {a.log}")
        print(f"{'to':>5} {'ms':>7} {'scene messages':>15}")
        for start in STARTS:
            score.value = start  # as a drag there
            _settle(page, 0.6)
            for _ in range(STEPS):
                to = round(score.value + score.step, 2)
                before = page.evaluate("() => window.__sceneMessages.length")
                ms = _step(page, functools.partial(_click_slider, page, "Score threshold", to, score.min, score.max))
                messages = page.evaluate("() => window.__sceneMessages.length") - before
                steps.append({"to": to, "ms": ms, "scene_messages": messages})
                print(f"{to:>5.2f} {'-' if ms is None else f'{ms:.1f}':>7} {messages:>15}", flush=True)
                _settle(page)
        timed = [s["ms"] for s in steps if s["ms"] is not None]
        server = view.timings.get("threshold", [])
    p50 = float(np.percentile(timed, 50)) if timed else float("nan")
    server_p50 = float(np.percentile(server, 50)) if server else float("nan")
    print(f"p50 {p50:.1f} ms over {len(timed)} steps timed; server p50 {server_p50:.1f} ms")
    if a.json:
        out = {"steps": steps, "p50_ms": p50, "server_p50_ms": server_p50}
        Path(a.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
