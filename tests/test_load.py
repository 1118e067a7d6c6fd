"""Load: eight browser tabs on loopback scrub frames and toggle priors for a fixed number of steps;
the server keeps answering every tab, and its caches stay within their bounds on a long log."""

from __future__ import annotations

import re

import numpy as np
from playwright.sync_api import expect, sync_playwright

import model.detector.inspection as inspection_module
from inspector.server import serve
from tests.conftest import (
    CHROMIUM,
    CHROMIUM_ARGS,
    IN_CHROMIUM,
    free_port,
    open_inspector_page,
    wait_until,
    write_small_zoo,
    write_tiny_log,
)

pytestmark = IN_CHROMIUM
TABS = 8
STEPS = 6
FRAMES = 24


def test_eight_tabs_scrub_and_toggle_and_the_caches_stay_bounded(tmp_path, monkeypatch):
    # Small bounds, so that a 24-frame log under two variants has to evict.
    monkeypatch.setattr(inspection_module, "PRIOR_FRAMES", 4)
    monkeypatch.setattr(inspection_module, "TRACES", 6)
    log = write_tiny_log(tmp_path / "long", frames=FRAMES)
    zoo = write_small_zoo(tmp_path / "zoo", ("feat,loc", "feat,loc,query"))
    server = serve([str(log)], zoo, host="127.0.0.1", port=free_port(), block=False)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            try:
                tabs = [
                    open_inspector_page(browser.new_context(), server, FRAMES - 1, 90_000, (1000, 700))
                    for _ in range(TABS)
                ]
                for step in range(STEPS):
                    for k, (page, _) in enumerate(tabs):
                        if (step + k) % 2:
                            page.get_by_role("button", name="next ▶").click()
                        else:
                            page.get_by_label("Query priors").click()
                # Every tab ends where its own clicks took it.
                for k, (page, view) in enumerate(tabs):
                    frames = sum((step + k) % 2 for step in range(STEPS))
                    toggles = STEPS - frames
                    wait_until(lambda v=view, f=frames: v.state.frame == f, timeout_s=60)
                    variant = "feat,loc,query" if toggles % 2 == 0 else "feat,loc"
                    wait_until(lambda v=view, want=variant: v.state.variant == want, timeout_s=60)
                    expect(page.get_by_text(re.compile(rf"Frame {frames} / {FRAMES - 1}"))).to_be_visible(
                        timeout=60_000
                    )
            finally:
                browser.close()
        inspection = next(iter(server.views.values()), tabs[0][1]).shared.inspection
        assert len(inspection._priors) <= 4 and len(inspection._results) <= 6
        latencies = [t for _, view in tabs for name in ("frame", "prior toggle") for t in view.timings.get(name, [])]
        assert len(latencies) >= TABS * STEPS
        print(f"\n{TABS} tabs x {STEPS} steps: p50 {np.percentile(latencies, 50):.0f} ms, "
              f"p95 {np.percentile(latencies, 95):.0f} ms server side")  # fmt: skip
    finally:
        server.stop()
