"""The Failures tab in Chromium: an index of planted failures opens with ``--index``, the list
names them in words, *next failure* jumps to each one's frame and variant and selects its query,
and a stale index is refused before the server starts."""

from __future__ import annotations

import contextlib
import copy
import io
import json
import re
import shutil

import pytest
from playwright.sync_api import expect, sync_playwright

from inspector.app import serve
from inspector.cli import main
from model.data.log import read_log
from model.errors import UserError
from tests.conftest import (
    CHROMIUM,
    CHROMIUM_ARGS,
    TIMEOUT_MS,
    free_port,
    open_inspector_page,
    wait_until,
    write_small_zoo,
)
from tests.test_nuscenes_results import _results

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's /usr/bin/chromium is not installed"),
]


@pytest.fixture
def indexed(tmp_path, tiny_log):
    """The tiny log, a zoo with vanilla, a results file of its boxes moved 10 m, and their index."""
    zoo = write_small_zoo(tmp_path / "zoo", ("none",))
    moved = copy.deepcopy(_results(read_log(tiny_log)))
    for boxes in moved["results"].values():
        for b in boxes:
            b["translation"][1] += 10.0
    (tmp_path / "moved.json").write_text(json.dumps(moved))
    argv = ["mine", "--logs", str(tiny_log), "--checkpoints", str(zoo), "--results", f"moved={tmp_path / 'moved.json'}"]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert main([*argv, "--out", str(tmp_path / "index")]) == 0
    return zoo, tmp_path / "moved.json", tmp_path / "index"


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


def test_a_stale_index_is_refused_before_the_server_starts(tmp_path, tiny_log, indexed):
    zoo, moved, index = indexed
    changed = tmp_path / "changed" / "tiny"
    shutil.copytree(tiny_log, changed)
    manifest = json.loads((changed / "manifest.json").read_text())
    manifest["frames"] = manifest["frames"][:2]
    (changed / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(UserError, match="stale"):
        serve([str(changed)], zoo, host="127.0.0.1", port=free_port(), block=False, index=index)
