"""Server-side latency of the inspector on a sample log, against the budgets of DESIGN.md: a
prior toggle re-renders the frame in at most 100 ms (p50, cached backbone output, decoder run);
a layer change likewise (no decoder run); a frame step, backbone included, in at most 300 ms.

A headless Chromium tab is connected so the server draws for a real client; each change is made
through the tab's GUI handles (their callbacks run as a click would) and timed from the change to
the last message queued for the tab. Each step goes to a frame not seen before, then toggles the
query priors (a decoder run on the cached priors), then moves the layer slider.

usage: python bench/inspector_latency.py [--log LOG] [--checkpoints DIR] [--steps N] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from common import inspector_tab

from model.detector.zoo import SHIPPED

BUDGETS_MS = {"prior toggle": 100.0, "layer": 100.0, "frame": 300.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", default="sample_logs/test-000000")
    ap.add_argument("--checkpoints", default=str(SHIPPED))
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    with inspector_tab([a.log], a.checkpoints, viewport=(1280, 720)) as (_, _page, view):
        if view.shared.inspection is None or "feat,loc" not in view.shared.inspection.variants:
            sys.exit(f"inspector_latency: error: {a.checkpoints}: expected the feat,loc and feat,loc,query decoders")
        view.timings.clear()
        layers = int(view.model_panel.layer_slider.max)
        for i in range(min(a.steps, len(view.log) - 1)):
            view.playback.step(1)
            query = view.model_panel.prior_boxes["query"]
            query.value = not query.value
            view.model_panel.layer_slider.value = layers - 1 - i % 2 if layers > 1 else 1
    rows = {}
    print(f"inspector latency, server side, {a.log} ({len(view.timings.get('frame', []))} steps)")
    print(f"{'change':<14} {'p50 ms':>8} {'p95 ms':>8} {'budget':>8}")
    for name, budget in BUDGETS_MS.items():
        t = np.array(view.timings.get(name, [np.nan]))
        rows[name] = {"p50_ms": float(np.percentile(t, 50)), "p95_ms": float(np.percentile(t, 95)), "budget_ms": budget}
        print(f"{name:<14} {rows[name]['p50_ms']:>8.1f} {rows[name]['p95_ms']:>8.1f} {budget:>8.0f}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
