"""The Failures tab in Chromium: an index of planted failures opens with ``--index``, the list
names them in words, *next failure* jumps to each one's frame and variant and selects its query,
a pick from the list moves the page to its frame and the highlight to its object, a stale index
is refused before the server starts, and without an index the tab's button builds one while the
page shows its progress."""

from __future__ import annotations

import copy
import json
import re
import shutil

import numpy as np
import pytest
from playwright.sync_api import expect, sync_playwright

from inspector.server import serve
from model.data.log import read_log
from model.data.nuscenes.results import read_results
from model.detector.inspection import Inspection
from model.detector.truth import frame_truth
from model.errors import UserError
from model.failure_index import build_index, decoder_detector, results_detector
from tests.conftest import (
    CHROMIUM,
    CHROMIUM_ARGS,
    IN_CHROMIUM,
    TIMEOUT_MS,
    free_port,
    inspector_in_chromium,
    open_inspector_page,
    wait_until,
    write_small_zoo,
)
from tests.support import truth_as_results

pytestmark = IN_CHROMIUM


@pytest.fixture
def runs(tmp_path, tiny_log, monkeypatch):
    """A zoo with vanilla and a results file of the tiny log's boxes moved 10 m (the user's
    cache under tmp_path)."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    zoo = write_small_zoo(tmp_path / "zoo", ("none",))
    moved = copy.deepcopy(truth_as_results(read_log(tiny_log)))
    for boxes in moved["results"].values():
        for b in boxes:
            b["translation"][1] += 10.0
    (tmp_path / "moved.json").write_text(json.dumps(moved))
    return zoo, tmp_path / "moved.json"


@pytest.fixture
def indexed(tmp_path, tiny_log, runs):
    """The runs and their failure index, as ``priorlens mine`` builds it."""
    zoo, moved = runs
    logs = [read_log(tiny_log)]
    detectors = {
        "none": decoder_detector(Inspection(zoo / "backbone", zoo), "none"),
        "moved": results_detector(read_results(str(moved), logs)),
    }
    build_index(logs, detectors, tmp_path / "index")
    return zoo, moved, tmp_path / "index"


def test_next_failure_jumps_to_its_frame_and_selects_its_query(tiny_log, indexed):
    zoo, moved, index = indexed
    srv = serve([str(tiny_log)], zoo, host="127.0.0.1", port=free_port(), block=False,
                results={"moved": str(moved)}, index=index)  # fmt: skip
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            page, view = open_inspector_page(browser, srv)
            page.get_by_text("Failures", exact=True).click()
            tab = view.failures_tab
            expect(page.get_by_text("next failure ▶")).to_be_visible(timeout=TIMEOUT_MS)
            # The results file's misses: every car and person, each 10 m from its box.
            wait_until(lambda: tab.variant.value == "moved" and len(tab.rows) == 6)
            frames_seen = set()
            for k in range(6):
                page.get_by_text("next failure ▶").click()
                row = wait_until(lambda k=k: tab._current() == k and tab.rows[k])
                position = [f.index for f in view.log.frames].index(row["frame"])
                wait_until(lambda position=position: view.state.frame == position and view.state.variant == "moved")
                wait_until(lambda position=position: f"**Frame {position}** / 2" in view.playback.info.content)
                said = re.compile(rf"tiny, frame {row['frame']}: .* missed: the nearest")
                expect(page.get_by_text(said)).to_be_visible(timeout=TIMEOUT_MS)
                expect(page.get_by_text(re.compile(r"^moved, layer 1: circles"))).to_be_visible(timeout=TIMEOUT_MS)
                frames_seen.add(row["frame"])
            assert frames_seen == {0, 1, 2}
            # Vanilla's false positives come from learned queries: the jump selects the query.
            tab.variant.value = "none"
            tab.kind.value = "false positive: background"
            wait_until(lambda: tab.rows and tab.rows[0]["variant"] == "none")
            page.get_by_text("next failure ▶").click()
            query = tab.rows[0]["query"]
            wait_until(lambda: view.state.variant == "none" and view.state.query == query >= 0)
            wait_until(lambda: view.query_tab.number.value == query)  # the Query tab shows it
            note = re.compile(r"^tiny, frame \d+: background false positive: .* from a learned query")
            expect(page.get_by_text(note)).to_be_visible(timeout=TIMEOUT_MS)
            browser.close()
    finally:
        srv.stop()


def _centre(node) -> np.ndarray:
    """The centre [3] of the first box of a highlight node (the failing object; 12 edges a box,
    a miss's nearest box after it), the mean of its edges' points."""
    return node.points[:12].reshape(-1, 3).mean(0)


def _frame_shown(page, position: int) -> None:
    """The View tab's frame label and slider say ``position`` (of the tiny log's three frames)."""
    page.get_by_role("tab", name="View").click()
    expect(page.get_by_text(re.compile(rf"^Frame {position} / 2 · index {position}"))).to_be_visible(timeout=TIMEOUT_MS)
    slider_id = page.locator("label", has_text=re.compile(r"^Frame$")).get_attribute("for")
    thumb = page.locator(f'[id="{slider_id}"] [role="slider"]')
    expect(thumb).to_have_attribute("aria-valuenow", str(position), timeout=TIMEOUT_MS)
    page.get_by_role("tab", name="Failures").click()


def test_a_pick_from_the_list_shows_its_frame_and_highlights_its_object(tiny_log, indexed):
    zoo, moved, index = indexed
    with inspector_in_chromium([str(tiny_log)], zoo, results={"moved": str(moved)}, index=index) as (page, view):
        page.get_by_role("tab", name="Failures").click()
        tab = view.failures_tab
        wait_until(lambda: tab.variant.value == "moved" and len(tab.rows) == 6)
        # Two misses on frames other than the one shown, of different objects: the person, the car.
        first = next(k for k, r in enumerate(tab.rows) if r["frame"] == 2 and r["class"] == "human")
        second = next(k for k, r in enumerate(tab.rows) if r["frame"] == 1 and r["class"] == "vehicle")
        node, centres = view.scene.nodes["highlight"], []
        for k in (first, second):
            label = tab.list.options[k + 1]
            page.get_by_label("Failure", exact=True).click()
            page.get_by_role("option", name=label, exact=True).click()
            row = tab.rows[k]
            wait_until(lambda row=row: view.log.frames[view.state.frame].index == row["frame"])
            truth = frame_truth(view.log.frames[view.state.frame]).boxes[row["row"]]
            # The server's state and the scene node of the highlight hold the object's box ...
            wait_until(lambda truth=truth: view.state.highlight and np.allclose(view.state.highlight.array()[0], truth))
            wait_until(lambda truth=truth: node.visible and np.allclose(_centre(node), truth[:3], atol=0.3))
            centres.append(truth[:2])
            # ... and the page names it, on the frame the View tab now shows.
            where = rf"Highlighted: the {row['class']} at x {truth[0]:.1f} m, y {truth[1]:.1f} m[.;]"  # (; its nearest)
            expect(page.get_by_text(re.compile(rf"^tiny, frame {row['frame']}: .*{where}"))).to_be_visible(
                timeout=TIMEOUT_MS
            )
            _frame_shown(page, row["frame"])
        assert not np.allclose(*centres)  # the highlight moved to the other object
        # A step to the next frame by hand ends the highlight.
        page.get_by_role("tab", name="View").click()
        page.get_by_role("button", name="next ▶").click()
        wait_until(lambda: view.state.frame == 2 and view.state.highlight is None and not node.visible)


def test_without_an_index_the_button_builds_one_and_the_list_follows(tiny_log, runs):
    zoo, moved = runs
    with inspector_in_chromium([str(tiny_log)], zoo, results={"moved": str(moved)}) as (page, view):
        page.get_by_role("tab", name="Failures").click()
        page.get_by_role("button", name="Build failure index").click()
        expect(page.get_by_role("progressbar")).to_have_attribute("aria-valuenow", "100", timeout=60_000)
        expect(page.get_by_text(re.compile(r"^Failure index of 1 logs and 2 variants\."))).to_be_visible(
            timeout=TIMEOUT_MS
        )
        expect(page.get_by_role("button", name="Build failure index")).to_be_hidden(timeout=TIMEOUT_MS)
        assert view.failures_tab.index is view.shared.index is not None
        page.get_by_text("next failure ▶").click()
        wait_until(lambda: view.state.highlight is not None)


def test_a_stale_index_is_refused_before_the_server_starts(tmp_path, tiny_log, indexed):
    zoo, moved, index = indexed
    changed = tmp_path / "changed" / "tiny"
    shutil.copytree(tiny_log, changed)
    manifest = json.loads((changed / "manifest.json").read_text())
    manifest["frames"] = manifest["frames"][:2]
    (changed / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(UserError, match="stale"):
        serve([str(changed)], zoo, host="127.0.0.1", port=free_port(), block=False, index=index)
