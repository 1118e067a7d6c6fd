"""Input text is never HTML in the inspector page: hostile names in every place an input names
something (a log's folder and manifest name, its scene, a broken log's manifest, a camera, a
``--results`` and a ``--traces`` NAME, a trace's ``detector``, a results file's ``meta``), driven
through every panel that shows them in Debian's Chromium. No dialog opens, no element of theirs is
made, the page keeps its style, and each name that a panel shows reads there as the text it is."""

from __future__ import annotations

import json
import re

import pytest
from playwright.sync_api import expect, sync_playwright

from inspector.server import serve
from model.data.log import LogFormatError, read_log
from tests.conftest import (
    CHROMIUM,
    CHROMIUM_ARGS,
    IN_CHROMIUM,
    TIMEOUT_MS,
    free_port,
    open_inspector_page,
    wait_until,
    write_small_zoo,
    write_tiny_log,
)
from tests.support import truth_as_results, write_ray_trace

pytestmark = IN_CHROMIUM

#: Every payload carries this marker (with its number), so an element it made can be found.
MARK = "XSSPL"
#: A folder name holds no "/": these tags stay open.
LOG_FOLDER = f"log<img src=x onerror=alert('{MARK}1')>*{MARK}1*"
BROKEN_FOLDER = f"broken<style>.{MARK}2,body{{display:none}}"
BROKEN_FORMAT = f"<img src=x onerror=alert('{MARK}3')>[{MARK}3](javascript:alert(3))"
LOG_NAME = f"<svg><script>alert('{MARK}4')</script></svg>"  # the manifest's name: frame ids of traces
SCENE = f"<iframe srcdoc=\"<script>parent.alert('{MARK}5')</script>\"></iframe>"
CAMERA = f"CAM<b>{MARK}6</b>|<img src=x onerror=alert('{MARK}6')>|"
#: ``--results NAME=FILE`` and ``--traces NAME=FILE``: a NAME holds no "=".
RESULTS = f"res<svg><script>alert('{MARK}7')</script></svg>|`{MARK}7`|{{alert('{MARK}7')}}"
TRACE = f"tr<style>.{MARK}8,body{{display:none}}</style>~~{MARK}8~~ __{MARK}8__"
DETECTOR = f"<img src=x onerror=alert('{MARK}9')>"
META = f"<script>alert('{MARK}10')</script>"

#: Elements a payload could make: none of those on the page may carry a marker.
MADE = "script, iframe, style, img, svg, a, em, b, code, del"


def _hostile_log(path, name: str) -> None:
    """The tiny log with the front camera renamed :data:`CAMERA` (its files keep their paths:
    the manifest names them), the manifest ``name`` and a nuScenes-style ``source.scene``."""
    write_tiny_log(path)
    manifest = path / "manifest.json"

    def rename(value):
        if isinstance(value, dict):
            return {(CAMERA if k == "CAM_FRONT" else k): rename(v) for k, v in value.items()}
        if isinstance(value, list):
            return [rename(v) for v in value]
        return CAMERA if value == "CAM_FRONT" else value

    raw = rename(json.loads(manifest.read_text()))
    raw["name"], raw["source"] = name, {"kind": "nuscenes", "scene": SCENE}
    manifest.write_text(json.dumps(raw))


@pytest.fixture
def hostile(tmp_path):
    """The inspector on a folder of logs (the hostile one, a copy of it under a plain name, a
    broken one), small decoders, a results file and a trace file under hostile NAMEs; and the
    one line the broken log fails with."""
    logs = tmp_path / "logs"
    _hostile_log(logs / LOG_FOLDER, LOG_NAME)
    _hostile_log(logs / "plain", "plain")
    (logs / BROKEN_FOLDER).mkdir()
    (logs / BROKEN_FOLDER / "manifest.json").write_text(json.dumps({"format": BROKEN_FORMAT}))
    with pytest.raises(LogFormatError) as broken:
        read_log(logs / BROKEN_FOLDER)
    log = read_log(logs / LOG_FOLDER)
    results = truth_as_results(log) | {"meta": {"use_camera": True, META: False}}  # meta holds booleans: a key
    (tmp_path / "results.json").write_text(json.dumps(results))
    write_ray_trace(tmp_path / "trace.safetensors", log, detector=DETECTOR)
    zoo = write_small_zoo(tmp_path / "zoo", ("none", "feat,loc"))
    srv = serve(
        [str(logs)], zoo, host="127.0.0.1", port=free_port(), block=False,
        results={RESULTS: str(tmp_path / "results.json")}, traces={TRACE: str(tmp_path / "trace.safetensors")},
    )  # fmt: skip
    yield srv, str(broken.value)
    srv.stop()


def _shows(page, text: str) -> None:
    """Wait until the page's visible text holds ``text`` as it is."""
    page.wait_for_function("t => document.body.innerText.includes(t)", arg=text, timeout=TIMEOUT_MS)


def _pick(page, dropdown: str, option: str) -> None:
    """Open a dropdown, check that ``option`` reads as its text there, and choose it."""
    page.get_by_label(dropdown, exact=True).click()
    choice = page.get_by_role("option", name=option, exact=True)
    expect(choice).to_have_text(option, timeout=TIMEOUT_MS)
    choice.click()


def _assert_clean(page, dialogs: list[str]) -> None:
    made = page.evaluate(
        """([selector, mark]) => [...document.querySelectorAll(selector)]
            .filter(e => e.outerHTML.includes(mark) || (e.tagName === "IMG" && e.getAttribute("src") === "x"))
            .map(e => e.outerHTML)""",
        [MADE, MARK],
    )
    assert made == [] and dialogs == []
    assert page.evaluate("getComputedStyle(document.body).display") != "none"


def test_hostile_names_read_as_text_in_every_panel(hostile):
    srv, broken = hostile
    dialogs: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            context = browser.new_context()
            context.on("page", lambda page: page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss())))
            page, view = open_inspector_page(context, srv)
            assert view.shared.inspection.variants == ["none", "feat,loc", RESULTS, TRACE]
            assert view.state.variant == TRACE and view.log.rig.camera_names[0] == CAMERA

            # The broken log's line, its manifest's text in it; the note under the views.
            _shows(page, "Logs that could not be opened")
            _shows(page, broken)
            assert BROKEN_FOLDER in broken and BROKEN_FORMAT in broken
            _shows(page, f"{TRACE}, layer 2: circles")
            _assert_clean(page, dialogs)

            # The log and variant dropdowns list the names as text; "Showing ..." names the variant.
            page.get_by_label("Log", exact=True).click()
            expect(page.get_by_role("option", name=LOG_FOLDER, exact=True)).to_have_text(LOG_FOLDER)
            page.keyboard.press("Escape")
            _pick(page, "Variant", RESULTS)
            wait_until(lambda: view.state.variant == RESULTS)
            _shows(page, f"Showing {RESULTS}.")
            _shows(page, f"{RESULTS}, layer 1: circles")
            _assert_clean(page, dialogs)

            # Compared with the trace: the summary names both.
            _pick(page, "Compare with", TRACE)
            wait_until(lambda: view.state.compare == TRACE)
            _shows(page, f"{RESULTS} (score-shaded) vs {TRACE} (green)")
            _shows(page, f"Only {TRACE}: ")
            _assert_clean(page, dialogs)
            _pick(page, "Compare with", "off")
            wait_until(lambda: view.state.compare == "")

            # The Query tab: a trace query's ray names its camera; a decoder's attention weights
            # have one table row per camera, the name one cell.
            page.get_by_role("tab", name="Query").click()
            view.set_variant(TRACE)
            view.query_tab.number.value = 2
            _shows(page, f"ray of {CAMERA} 2D source 0 (as the trace file numbers them), step 2")
            _assert_clean(page, dialogs)
            view.set_variant("none")
            view.query_tab.number.value = 0
            _shows(page, "Attention weights at layer")
            cell = page.locator("td", has_text=f"{MARK}6")
            expect(cell).to_have_text(CAMERA, timeout=TIMEOUT_MS)
            levels = view.result().trace.layers[-1].weights.shape[2]
            expect(cell.locator("xpath=following-sibling::td")).to_have_count(levels)  # a "|" splits no cell
            _assert_clean(page, dialogs)

            # The What-ifs tab: the camera dropdowns and the note of an added box.
            page.get_by_role("tab", name="What-ifs").click()
            _pick(page, "Drop 2D boxes of", CAMERA)
            wait_until(lambda: view.state.what.drop_camera == CAMERA)
            page.get_by_role("button", name="Add box").click()
            _shows(page, f"box to {CAMERA}.")
            _assert_clean(page, dialogs)

            # The Metrics tab: the AP table names the log and every variant, the PR charts' legends too.
            page.get_by_role("tab", name="Metrics").click()
            page.get_by_role("button", name="Evaluate this log (all variants)").click()
            wait_until(lambda: not view.metrics_tab.log_button.disabled and view.metrics_tab.log_metrics.content)
            _shows(page, f"{LOG_FOLDER}: AP within 50 m")
            table = page.locator("table", has_text="IoU 0.1 V")
            rows = table.locator("tr", has=page.locator("td", has_text=re.compile(MARK)))
            expect(rows).to_have_count(2, timeout=TIMEOUT_MS)
            expect(rows.nth(0).locator("td").first).to_have_text(RESULTS)
            expect(rows.nth(1).locator("td").first).to_have_text(TRACE)
            assert all(rows.nth(i).locator("td").count() == 7 for i in range(2))  # a "|" splits no cell
            legend = page.locator(".uplot", has_text="PR at BEV IoU 0.1, vehicle").locator(".u-legend")
            expect(legend.locator(".u-series", has_text=f"{MARK}7")).to_have_text(re.compile(re.escape(RESULTS)))
            expect(legend.locator(".u-series", has_text=f"{MARK}8")).to_have_text(re.compile(re.escape(TRACE)))
            _assert_clean(page, dialogs)

            # What no panel shows (the manifest's name, the scene, the trace's detector, the
            # results' meta) made nothing either.
            text = page.inner_text("body")
            assert not any(s in text for s in (LOG_NAME, SCENE, DETECTOR, META))
        finally:
            browser.close()
