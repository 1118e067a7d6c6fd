"""The Failures tab without a browser: a pick highlights the failing object in the 3D scene, the
camera views and the BEV until the next pick or a change of frame; the camera filter; the list
of what one variant fixed and broke against another; and the index built in the background when
none is given. The tab runs in a :class:`ClientView` drawn into the server's own scene and GUI."""

from __future__ import annotations

import copy
import html
import json
from pathlib import Path

import numpy as np
import pytest

from inspector.app import ClientView
from inspector.bev import BEV_SIZE, draw_highlight
from inspector.camera_views import highlight_tiles
from inspector.colours import HIGHLIGHT_COLOR, HIGHLIGHT_NEAR_COLOR
from inspector.scene import highlight_of
from inspector.server import serve
from inspector.tabs.failures import FRAMES, NONE, near_object
from model.data.log import read_log
from model.data.nuscenes.results import read_results
from model.detector.failures import MISSED
from model.detector.inspection import Inspection
from model.detector.truth import frame_truth
from model.failure_index import build_index, decoder_detector, results_detector
from tests.conftest import free_port, write_small_zoo
from tests.support import server_client, truth_as_results


def _shifted(log, metres: float, path) -> str:
    """A results file of the log's ground truth moved ``metres`` to the left (score 1)."""
    doc = copy.deepcopy(truth_as_results(log))
    for boxes in doc["results"].values():
        for b in boxes:
            b["translation"][1] += metres
    path.write_text(json.dumps(doc))
    return str(path)


@pytest.fixture
def runs(tmp_path, tiny_log, monkeypatch):
    """A zoo with vanilla, two results files (the truth moved 2 m: a localisation error and a miss
    each object; the truth itself) and the user's cache under tmp_path."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    log = read_log(tiny_log)
    zoo = write_small_zoo(tmp_path / "zoo", ("none",))
    results = {"near": _shifted(log, 2.0, tmp_path / "near.json"), "exact": _shifted(log, 0.0, tmp_path / "exact.json")}
    return zoo, results


@pytest.fixture
def index(tmp_path, tiny_log, runs):
    """The failure index of the runs, as ``priorlens mine`` builds it."""
    zoo, results = runs
    logs = [read_log(tiny_log)]
    detectors = {"none": decoder_detector(Inspection(zoo / "backbone", zoo), "none")}
    detectors |= {name: results_detector(read_results(path, logs)) for name, path in results.items()}
    build_index(logs, detectors, tmp_path / "index")
    return tmp_path / "index"


@pytest.fixture
def serving(tiny_log, runs, request):
    """``serve`` on the tiny log and the runs (with ``index`` when the test asks for it) and a
    tab's view of it."""
    zoo, results = runs
    index = request.getfixturevalue("index") if "index" in request.fixturenames else None
    srv = serve([str(tiny_log)], zoo, host="127.0.0.1", port=free_port(), block=False, results=results, index=index)
    try:
        yield srv, ClientView(server_client(srv), srv.shared)
    finally:
        srv.stop()


def _said(markdown) -> str:
    """A markdown element's text as the page shows it (input text comes as character references)."""
    return html.unescape(markdown.content)


def _pick(tab, k: int) -> dict:
    tab.list.value = tab.list.options[k + 1]  # calls jump
    return tab.rows[k]


# --- the highlight, pure ----------------------------------------------------------------------------


def test_a_false_positive_is_near_the_object_its_kind_names(tiny_log):
    truth = frame_truth(read_log(tiny_log).frames[0])
    car, person = truth.boxes  # the car ahead, the person behind
    beside = car + np.array([0, 2.0, 0, 0, 0, 0, 0])
    assert near_object(truth, beside, 0, "localisation") == 0
    assert near_object(truth, car, 1, "class") == 0  # a person's box on the car
    assert near_object(truth, car + np.array([0.3, 0, 0, 0, 0, 0, 0]), 0, "duplicate") == 0
    assert near_object(truth, person + np.array([0, 2.0, 0, 0, 0, 0, 0]), 1, "localisation") == 1
    assert near_object(truth, car + np.array([0, 10.0, 0, 0, 0, 0, 0]), 0, "localisation") == -1
    assert near_object(truth, beside, 0, "background") == -1


def test_the_highlight_is_drawn_on_the_cameras_that_see_it_and_in_the_bev(tiny_log):
    log = read_log(tiny_log)
    frame = log.frames[0]
    car = frame_truth(frame).boxes[0]  # ahead: the front camera sees it, the back one does not
    mark = highlight_of([car, car + np.array([0, 3.0, 0, 0, 0, 0, 0])], ["the car", "beside it"])
    images = [frame.image(c.name) for c in log.rig.cameras]
    tiles = [np.zeros((48, 64, 3), np.uint8) for _ in images]
    front, back = highlight_tiles(log.rig.cameras, tiles, mark)
    has = lambda img, colour: bool((img.reshape(-1, 3) == colour).all(1).any())  # noqa: E731
    assert has(front, HIGHLIGHT_COLOR) and has(front, HIGHLIGHT_NEAR_COLOR)
    assert not back.any()
    blank = np.zeros((BEV_SIZE, 2 * BEV_SIZE, 3), np.uint8)  # side by side: both halves
    marked = draw_highlight(blank, mark)
    assert has(marked[:, :BEV_SIZE], HIGHLIGHT_COLOR) and has(marked[:, BEV_SIZE:], HIGHLIGHT_COLOR)
    assert not blank.any()  # a copy


# --- the highlight in a tab --------------------------------------------------------------------------


def test_a_pick_highlights_its_object_in_every_view_until_the_frame_changes(serving, index):
    srv, view = serving
    tab = view.failures_tab
    tab.variant.value = "near"
    misses = list(tab.rows)
    assert len(misses) == 6  # every car and person, each 2 m from its box, on three frames
    row = _pick(tab, 0)
    frame = view.log.frames[view.state.frame]
    assert frame.index == row["frame"] and view.state.variant == "near"
    truth = frame_truth(frame).boxes[row["row"]]
    marked = view.state.highlight.array()
    assert np.allclose(marked[0], truth)  # the object, and beside it its nearest box of its class, 2 m off
    assert len(marked) == 2 and np.hypot(*(marked[1, :2] - truth[:2])) == pytest.approx(2.0, abs=1e-3)
    assert "the nearest" in view.state.highlight.names[1]
    node = view.scene.nodes["highlight"]
    edges = len(node.points) // 2  # the object's box first, then its nearest box's
    assert node.visible and np.allclose(node.points[:edges].reshape(-1, 3).mean(0), truth[:3], atol=0.3)
    assert "Highlighted: the " in _said(tab.note)
    has = lambda img: bool((img.reshape(-1, 3) == HIGHLIGHT_COLOR).all(1).any())  # noqa: E731
    assert has(view.cameras.bev.image)
    assert has(view.cameras.mosaic.image)  # on the camera that sees it (front: the car, back: the person)
    # Another pick moves the highlight; a change of frame by hand ends it.
    other = next(k for k, r in enumerate(misses) if r["class"] != row["class"])
    _pick(tab, other)
    assert not np.allclose(view.state.highlight.array()[0], truth)
    view.playback.step(1)
    assert view.state.highlight is None and not view.scene.nodes["highlight"].visible
    assert not has(view.cameras.bev.image) and not has(view.cameras.mosaic.image)


def test_a_localisation_error_highlights_its_box_and_the_object_it_is_near(serving, index):
    srv, view = serving
    tab = view.failures_tab
    tab.variant.value = "near"
    tab.kind.value = "false positive: localisation"
    assert len(tab.rows) == 6
    row = _pick(tab, 0)
    box, near = view.state.highlight.array()
    truth = frame_truth(view.log.frames[view.state.frame]).boxes
    assert np.allclose(near, truth[np.argmin(np.abs(truth[:, 0] - box[0]))])
    assert np.allclose(box[:2], near[:2] + [0, 2.0], atol=1e-3)  # the prediction, 2 m to the left
    assert "it is near" in _said(tab.note) and row["fp_kind"] == "localisation"


def test_the_camera_filter_keeps_the_failures_that_camera_sees(serving, index):
    srv, view = serving
    tab = view.failures_tab
    tab.variant.value = "near"
    assert {r["cameras"] for r in tab.rows} == {"CAM_FRONT", ""}
    tab.camera.value = "CAM_FRONT"
    assert len(tab.rows) == 3 and all(r["cameras"] == "CAM_FRONT" for r in tab.rows)
    tab.camera.value = "CAM_BACK"  # the person behind has no 2D box in the tiny log
    assert tab.rows == [] and _said(tab.summary).startswith("0 failures")


def test_against_a_second_variant_the_list_is_what_it_fixed_and_broke(serving, index):
    srv, view = serving
    tab = view.failures_tab
    tab.variant.value = "exact"
    tab.against.value = "near"
    assert "**exact** fixed 6 objects and broke 0 against **near**" in _said(tab.summary)
    assert [r["change"] for r in tab.rows] == ["fixed"] * 6 and tab.kind.disabled
    assert all(label.split(". ", 1)[1].startswith("fixed: ") for label in tab.list.options[1:])
    row = _pick(tab, 0)  # to the variant that missed it, the object highlighted
    assert view.state.variant == "near" and view.log.frames[view.state.frame].index == row["frame"]
    assert np.allclose(
        view.state.highlight.array()[0], frame_truth(view.log.frames[view.state.frame]).boxes[row["row"]]
    )
    assert "exact fixed it against near; under near:" in _said(tab.note)
    tab.variant.value, tab.against.value = "near", "exact"
    assert "**near** fixed 0 objects and broke 6 against **exact**" in _said(tab.summary)
    tab.cls.value = "human"
    assert [r["class"] for r in tab.rows] == ["human"] * 3
    view.set_min_score(1.01)  # the View tab's threshold: nothing is found above it, so nothing changes
    assert "**near** fixed 0 objects and broke 0 against **exact**" in _said(tab.summary)
    view.set_min_score(0.3)
    assert "broke 3 against **exact**" in _said(tab.summary)  # (the class filter holds)
    tab.against.value = NONE  # back to the failures
    assert not tab.kind.disabled and len(tab.rows) == 3


def test_worst_frames_lists_frames_by_the_ap_they_lose_and_jumps_to_one(serving, index):
    srv, view = serving
    tab = view.failures_tab
    tab.variant.value = "near"
    tab.kind.value = FRAMES
    assert tab.band.disabled and tab.camera.disabled
    assert len(tab.rows) == 3 and _said(tab.summary).startswith("3 frames")
    shares = [r["ap_lost_share"] for r in tab.rows]
    assert shares == sorted(shares, reverse=True) and shares[0] > 0
    assert all(r["missed"] == 2 and r["fp_localisation"] == 2 for r in tab.rows)  # a car and a person a frame
    assert (
        "2 of 2 objects missed, 2 false positives (2 localisation); its errors fixed: vehicle AP +"
        in tab.list.options[1]
    )
    row = _pick(tab, 2)
    assert view.log.frames[view.state.frame].index == row["frame"] and view.state.highlight is None
    assert _said(tab.note).startswith(f"tiny frame {row['frame']}:")
    tab.kind.value = MISSED
    assert not tab.band.disabled and len(tab.rows) == 6


# --- no index: built in the background -----------------------------------------------------------


def test_without_an_index_the_tab_builds_one_in_the_background_and_opens_it(serving, tmp_path):
    srv, view = serving
    tab, build = view.failures_tab, srv.shared.index_build
    assert tab.index is None and tab.build_button.visible and not tab.list.visible
    assert build.out.is_relative_to(tmp_path / "cache" / "priorlens")
    seen = []
    build.watch(lambda b: seen.append(b.done))
    assert build.start() and not build.start()  # one build at a time
    assert build.finished.wait(120) and build.error is None, build.error
    assert build.total == 3 * 3 and seen[-1] == build.total  # three frames, three variants
    assert tab.index is build.index is srv.shared.index and tab.progress.value == 100.0
    assert tab.list.visible and not tab.build_button.visible and "Built in" in _said(tab.status)
    tab.variant.value = "near"
    assert len(tab.rows) == 6
    # A tab opened later has the index at once.
    later = ClientView(server_client(srv), srv.shared).failures_tab
    assert later.index is build.index and not later.build_button.visible


def test_the_next_inspector_on_the_same_files_opens_the_index_built_before(serving, tiny_log, runs):
    srv, view = serving
    build = srv.shared.index_build
    assert build.start() and build.finished.wait(120) and build.error is None, build.error
    zoo, results = runs
    again = serve([str(tiny_log)], zoo, host="127.0.0.1", port=free_port(), block=False, results=results)
    try:
        assert again.shared.index is not None and again.shared.index.path == build.out
        assert again.shared.index_build is None
    finally:
        again.stop()
    inodes = {p.relative_to(build.out): p.stat().st_ino for p in build.out.glob("*/*/*.parquet")}
    near = Path(results["near"])  # a results file changed since: built again, what else it held kept
    doc = json.loads(near.read_text())
    doc["results"][next(iter(doc["results"]))][0]["detection_score"] = 0.5
    near.write_text(json.dumps(doc))
    again = serve([str(tiny_log)], zoo, host="127.0.0.1", port=free_port(), block=False, results=results)
    try:
        assert again.shared.index is None and again.shared.index_build is not None
        rebuild = again.shared.index_build
        assert rebuild.start() and rebuild.finished.wait(120) and rebuild.error is None, rebuild.error
        now = {p.relative_to(rebuild.out): p.stat().st_ino for p in rebuild.out.glob("*/*/*.parquet")}
        assert rebuild.out == build.out and now.keys() == inodes.keys()
        changed = {p.parts[1] for p in now if now[p] != inodes[p]}
        assert changed == {"near"}, changed
    finally:
        again.stop()


def test_a_build_that_fails_says_why_in_one_line(serving):
    srv, view = serving
    tab, build = view.failures_tab, srv.shared.index_build
    build.out.mkdir(parents=True)
    (build.out / "notes.txt").write_text("mine")  # not an index: never replaced
    assert build.start() and build.finished.wait(60)
    assert tab.index is None and (build.out / "notes.txt").exists()
    assert _said(tab.status).startswith("Building the failure index failed: ") and "\n" not in _said(tab.status)
    assert tab.build_button.visible and not tab.build_button.disabled  # it can be tried again
