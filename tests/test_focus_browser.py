"""Focusing one camera, in Debian's Chromium, on the real 1600x900 keyframe with the shipped
models: the camera is shown at its full resolution (at least 1200 px wide on the page), with
the ground truth, the predictions, the 2D prior boxes, the reference points and the selected
query's sampling location on it; it zooms around that query; and the inspector says that the
models were trained on another rig."""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from playwright.sync_api import expect, sync_playwright

from inspector.frame_view import camera_overlays, focus_view, result_drawables
from inspector.server import serve
from model.detector.zoo import SAMPLE_LOGS, SHIPPED
from tests.conftest import CHROMIUM, CHROMIUM_ARGS, IN_CHROMIUM, TIMEOUT_MS, free_port, open_inspector_page, wait_until

pytestmark = IN_CHROMIUM

REAL = next(p for p in SAMPLE_LOGS if p.endswith("nuscenes-demo"))


@pytest.fixture
def server():
    srv = serve([REAL], str(SHIPPED), host="127.0.0.1", port=free_port(), block=False)
    yield srv
    srv.stop()


def _screenshots() -> Path:
    out = Path(os.environ.get("PRIORLENS_SCREENSHOTS", tempfile.gettempdir()))
    out.mkdir(parents=True, exist_ok=True)
    return out


def shown_image_width(page) -> float:
    """The on-screen width (CSS pixels) of the widest image of the right-hand panel."""
    return page.evaluate(
        "Math.max(...Array.from(document.querySelectorAll('img')).map(i => i.getBoundingClientRect().width))"
    )


def test_a_focused_real_camera_is_full_size_with_every_overlay(server):
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page, view = open_inspector_page(browser, server, last=0, size=(1920, 1080))
            expect(page.get_by_text(re.compile(r"Out of domain: the backbone was trained on synthetic"))).to_be_visible(
                timeout=TIMEOUT_MS
            )
            assert shown_image_width(page) < 700  # the mosaic of six tiles

            # The query whose sampling location in CAM_FRONT is the most central, selected.
            result = view.result()
            k = view.log.rig.camera_names.index("CAM_FRONT")
            lt = result.trace.layers[-1]
            if lt.uv is None:
                view.select(0)  # the full trace, with the sampling locations
                wait_until(lambda: view.result().trace.layers[-1].uv is not None)
                lt = view.result().trace.layers[-1]
            inside = np.flatnonzero(lt.valid[k].numpy())
            query = int(inside[np.argmin(np.abs(lt.uv[k, inside].numpy() - [800, 450]).sum(1))])
            view.select(query)

            page.get_by_label("Focus", exact=True).click()
            page.get_by_role("option", name="CAM_FRONT", exact=True).click()
            wait_until(lambda: view.state.focus == "CAM_FRONT")
            wait_until(lambda: view.cameras.mosaic.image.shape[:2] == (900, 1600))
            wait_until(lambda: shown_image_width(page) >= 1200)

            # Every overlay is on it: the focused view differs from the bare image where each layer
            # lies (within a few pixels: sampling locations are rings), and each layer has marks.
            frame = view.log.frames[0]
            layers = camera_overlays(frame, k, _drawables(view), view.options(), gt=True)
            shown = view.cameras.mosaic.image
            bare = frame.image("CAM_FRONT")
            changed = cv2.dilate(
                (np.abs(shown.astype(int) - bare.astype(int)).max(2) > 30).astype(np.uint8), np.ones((9, 9))
            )
            marks = {
                "ground truth": layers.gt_edges.reshape(-1, 2), "predictions": layers.pred_edges.reshape(-1, 2),
                "2D prior boxes": layers.prior_boxes.reshape(-1, 2) + 0.5, "reference points": layers.points,
                "sampling location": layers.samples,
            }  # fmt: skip
            assert len(layers.samples) == 1
            for name, points in marks.items():
                inside = (points[:, 0] >= 0) & (points[:, 0] < 1599) & (points[:, 1] >= 0) & (points[:, 1] < 899)
                px = np.round(points[inside]).astype(int)
                assert len(px) and changed[px[:, 1], px[:, 0]].mean() > 0.5, name

            # Zoomed 4x, the view centres on the query's sampling location and still carries it.
            slider_id = page.locator("label", has_text=re.compile(r"^Zoom$")).get_attribute("for")
            thumb = page.locator(f'[id="{slider_id}"] [role="slider"]')
            thumb.focus()
            for _ in range(6):  # steps of 0.5 from 1
                thumb.press("ArrowRight")
            wait_until(lambda: float(view.cameras.zoom.value) == 4.0)
            expected = focus_view(frame, bare, k, _drawables(view), view.options(), 4.0)
            wait_until(lambda: np.array_equal(view.cameras.mosaic.image, expected))
            page.screenshot(path=str(_screenshots() / "focus-zoom.png"))

            # Back to all cameras: the mosaic and the panel's usual width.
            page.get_by_label("Focus", exact=True).click()
            page.get_by_role("option", name="all cameras", exact=True).click()
            wait_until(lambda: view.state.focus == "" and view.cameras.mosaic.image.shape[1] < 1600)
            wait_until(lambda: shown_image_width(page) < 700)
        finally:
            browser.close()


def _drawables(view):
    return result_drawables(view.log.frames[view.state.frame], view.result(), view.options())
