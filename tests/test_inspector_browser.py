"""The inspector in Debian's Chromium: prior toggles, the layer slider, frame steps and per-tab
state, checked both on the page and in the server's scene."""

from __future__ import annotations

import json
import os
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest
from playwright.sync_api import expect, sync_playwright

from inspector.markup import literal
from inspector.scene import ground_truth_segments
from inspector.server import serve
from model.data.log import read_log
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
from tests.support import callbacks_handled, truth_as_results, write_ray_trace

pytestmark = IN_CHROMIUM


@pytest.fixture
def server(tiny_log, tmp_path):
    """The inspector in this process on the tiny log, with small untrained decoders of four
    variants (no checkpoint for +feat alone)."""
    zoo = write_small_zoo(tmp_path / "zoo", ("none", "feat,loc", "feat,loc,query", "feat,lidar"))
    srv = serve([str(tiny_log)], zoo, host="127.0.0.1", port=free_port(), block=False)
    yield srv
    srv.stop()


def _screenshots(tmp_path: Path) -> Path:
    out = Path(os.environ.get("PRIORLENS_SCREENSHOTS", tmp_path / "screenshots"))
    out.mkdir(parents=True, exist_ok=True)
    return out


def _slider_thumb(page, label: str):
    slider_id = page.locator("label", has_text=re.compile(rf"^{label}$")).get_attribute("for")
    return page.locator(f'[id="{slider_id}"] [role="slider"]')


def test_toggle_a_prior_move_the_layer_and_step_a_frame(server, tiny_log, tmp_path):
    shots = _screenshots(tmp_path)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page, view = open_inspector_page(browser, server)
            assert view.state.variant == "feat,loc,query"
            expect(page.get_by_text(re.compile(r"\+feat \+loc \+query, layer 3"))).to_be_visible(timeout=TIMEOUT_MS)
            page.screenshot(path=str(shots / "inspector-start.png"))

            # Turning the query priors off switches to the +feat +loc checkpoint.
            page.get_by_label("Query priors").click()
            wait_until(lambda: view.state.variant == "feat,loc")
            expect(page.get_by_text(re.compile(r"\+feat \+loc, layer 3"))).to_be_visible(timeout=TIMEOUT_MS)
            assert "prior toggle" in view.timings

            # Turning location priors off too asks for +feat, which has no checkpoint: said, not done.
            page.get_by_label("Location priors").click()
            expect(page.get_by_text(re.compile(r"No checkpoint for feat; available:"))).to_be_visible(
                timeout=TIMEOUT_MS
            )
            assert view.state.variant == "feat,loc"

            # The layer slider moves the drawn reference points to that block's.
            thumb = _slider_thumb(page, "Decoder layer")
            thumb.focus()
            thumb.press("ArrowLeft")
            wait_until(lambda: view.state.layer == 1)
            expect(page.get_by_text(re.compile(r"\+feat \+loc, layer 2"))).to_be_visible(timeout=TIMEOUT_MS)
            result = view.result()
            if len(result.trace.origins):
                np.testing.assert_allclose(view.scene.shown("refs").points, result.trace.layers[1].reference.numpy())
            else:
                assert not view.scene.shown("refs").visible  # no 2D boxes, no ray queries
            page.screenshot(path=str(shots / "inspector-layer-2.png"))

            # Stepping a frame redraws the frame: images and ground truth are the next frame's.
            mosaic_before = view.cameras.mosaic.image.copy()
            page.get_by_role("button", name="next ▶").click()
            expect(page.get_by_text(re.compile(r"Frame 1 / 2 · index 1"))).to_be_visible(timeout=TIMEOUT_MS)
            wait_until(lambda: view.state.frame == 1)
            frame = read_log(tiny_log).frames[1]
            expected = ground_truth_segments(frame.boxes, frame.classes)[0]
            wait_until(lambda: np.allclose(view.nodes["gt"].points, expected))  # drawn after the text
            wait_until(
                lambda: not np.array_equal(view.cameras.mosaic.image, mosaic_before)
            )  # the tiny log's images differ per frame
            assert view.scene.shown("refs").points.shape[1] == 3
            page.screenshot(path=str(shots / "inspector-frame-1.png"))

            # The cheap trace is drawn until a query is picked; then the full one, with its
            # attention weights in the Query tab (vanilla: its learned queries are always there).
            view.set_variant("none")
            assert not view.result().full and len(view.result().trace.origins)
            view.query_tab.number.value = 0
            wait_until(lambda: "Attention weights" in view.query_tab.info.content)
            assert view.result().full
        finally:
            browser.close()


def test_one_checkbox_toggle_draws_the_model_once(server, monkeypatch):
    import inspector.decoder_scene as ds
    import inspector.frame_view as frame_view

    built = {"shown_predictions": 0, "reference_points": 0, "source_rays": 0}

    def counted(module, name):
        original = getattr(module, name)

        def wrapper(*args, **kwargs):
            built[name] += 1
            return original(*args, **kwargs)

        monkeypatch.setattr(module, name, wrapper)

    counted(frame_view, "shown_predictions")
    counted(ds, "reference_points")
    counted(ds, "source_rays")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page, view = open_inspector_page(browser, server)
            expect(page.get_by_text(re.compile(r"\+feat \+loc \+query, layer 3"))).to_be_visible(timeout=TIMEOUT_MS)
            # Counted here: the drawing of one redraw alone (not what the tab draws once left alone).
            view.staging.stage_neighbours = view.staging.draw_near_block_images = lambda: False
            with view.shared.lock:  # (a staging in flight holds the lock until it is done)
                pass
            draws = []
            original = view.draw_model
            view.draw_model = lambda: (original(), draws.append(1))  # counted once drawn
            page.get_by_text("Layers", exact=True).click()
            for label, key in (("Lidar", "lidar"), ("Images on frustums", "images"), ("Camera rays", "rays")):
                handled = callbacks_handled(view.layers.show[key])
                before, counts = len(draws), dict(built)
                page.get_by_label(label, exact=True).click()
                wait_until(lambda handled=handled: handled() == 1)  # the click's callback has returned
                assert len(draws) - before == 1, label  # what a second draw would have done within it
                # One redraw builds each drawable once for the 3D scene, the cameras and the BEV:
                # the rays once, the predictions and reference points once per decoder block (the
                # scene keeps every block's, so that a change of block only switches visibility).
                blocks = len(view.result().trace.layers)
                once = {"shown_predictions": blocks, "reference_points": blocks, "source_rays": 1}
                assert {k: built[k] - counts[k] for k in built} == once, label
            # A prior toggle changes the variant once and draws once: the checkboxes and the
            # dropdown that follow the new variant do not draw again.
            before, handled = len(draws), callbacks_handled(view.model_panel.prior_boxes["query"])
            page.get_by_label("Query priors").click()
            wait_until(lambda: handled() == 1)
            assert view.state.variant == "feat,loc" and len(draws) - before == 1
            boxes = view.model_panel.prior_boxes
            assert [boxes[n].value for n in ("feat", "loc", "query", "lidar")] == [True, True, False, False]
        finally:
            browser.close()


def test_a_toggle_to_a_result_staged_while_the_user_looked_only_switches_visibility(tiny_log, tmp_path):
    # +feat and vanilla: both have learned queries, so every block draws reference points.
    zoo = write_small_zoo(tmp_path / "zoo", ("none", "feat"))
    with inspector_in_chromium([str(tiny_log)], zoo) as (page, view):
        expect(page.get_by_text(re.compile(r"\+feat, layer 3"))).to_be_visible(timeout=TIMEOUT_MS)
        # The page has no decorative transitions (each frame of one would hold the 3D view's back).
        moving = page.evaluate(
            """() => [...document.querySelectorAll('*')].filter((el) => {
                const s = getComputedStyle(el);
                return s.transitionDuration.split(',').some((d) => parseFloat(d) > 0)
                    || s.animationDuration.split(',').some((d) => parseFloat(d) > 0);
            }).length"""
        )
        assert moving == 0
        # Vanilla is one checkbox away: the worker computes it and the tab stages it hidden.
        wait_until(lambda: any(key is not None and key.variant == "none" for key in view.slots.keys))
        with view.shared.lock:
            slot = next(s for s, key in enumerate(view.slots.keys) if key is not None and key.variant == "none")
            staged = view.scene._slots[slot]
            assert slot != view.slots.shown
            # The shown block (the last) is staged hidden, with its view images; the others wait.
            assert staged.wanted[-1]["refs"] and not staged.blocks[-1]["refs"].visible
            assert view.scene.missing_blocks(slot, len(staged.blocks)) == list(range(len(staged.blocks) - 1))
            mosaic, bev = view.slot_images.get(slot, view.slots.keys[slot], len(staged.blocks) - 1)
            points = staged.blocks[-1]["refs"].points
        page.get_by_label("Feature-map priors").click()
        expect(page.get_by_text(re.compile(r"vanilla, layer 3"))).to_be_visible(timeout=TIMEOUT_MS)
        wait_until(lambda: not view.scene.missing_blocks(slot, len(staged.blocks)))
        with view.shared.lock:
            assert view.slots.shown == slot and view.scene.shown("refs") is staged.blocks[-1]["refs"]
            assert staged.blocks[-1]["refs"].visible
            assert staged.blocks[-1]["refs"].points is points  # not sent again
            assert view.cameras.bev.image is bev and view.cameras.mosaic.image is mosaic  # not drawn again
            assert all(staged.wanted[k]["refs"] and not b["refs"].visible for k, b in enumerate(staged.blocks[:-1]))
            np.testing.assert_allclose(
                view.scene.shown("refs").points, view.result().trace.layers[-1].reference.numpy(), atol=1e-2
            )
        # And back: the result shown before is staged still (or again), and it is +feat's.
        page.get_by_label("Feature-map priors").click()
        expect(page.get_by_text(re.compile(r"\+feat, layer 3"))).to_be_visible(timeout=TIMEOUT_MS)
        with view.shared.lock:
            assert view.scene.shown("refs").visible
            np.testing.assert_allclose(
                view.scene.shown("refs").points, view.result().trace.layers[-1].reference.numpy(), atol=1e-2
            )


def test_playback_sends_the_shown_block_alone_and_the_others_follow_once_stopped(tiny_log, tmp_path):
    zoo = write_small_zoo(tmp_path / "zoo", ("none", "feat"))
    with inspector_in_chromium([str(tiny_log)], zoo) as (page, view):
        expect(page.get_by_text(re.compile(r"\+feat, layer 3"))).to_be_visible(timeout=TIMEOUT_MS)
        blocks = len(view.result().trace.layers)
        wait_until(lambda: not view.scene.missing_blocks(view.slots.shown, blocks))  # all drawn, once shown
        view.playback.fps.value = 10
        page.get_by_label("Play").click()
        # A frame drawn while playing (one not drawn before it): the other blocks wait.
        wait_until(lambda: view.scene.missing_blocks(view.slots.shown, blocks) == [0, 1])
        page.get_by_label("Play").click()
        wait_until(lambda: not view.playback.playing.value)
        # Left alone, the tab draws them; a change of block is then a switch of visibility.
        wait_until(lambda: not view.scene.missing_blocks(view.slots.shown, blocks))

        # ... and the view images of the blocks next to the shown one are drawn, not sent.
        def drawn_ahead():  # read under the tab's lock at once: the staging may re-key the slot between two reads
            with view.shared.lock:
                images = view.slot_images.get(view.slots.shown, view.slots.keys[view.slots.shown], 1)
                second = view.scene._slots[view.slots.shown].blocks[1]["refs"]
                return images and (second, second.points, *images)

        second, points, mosaic, bev = wait_until(drawn_ahead)
        _slider_thumb(page, "Decoder layer").focus()
        _slider_thumb(page, "Decoder layer").press("ArrowLeft")
        expect(page.get_by_text(re.compile(r"\+feat, layer 2"))).to_be_visible(timeout=TIMEOUT_MS)
        with view.shared.lock:
            assert view.scene.shown("refs") is second and second.visible and second.points is points
            assert view.cameras.mosaic.image is mosaic and view.cameras.bev.image is bev


def test_a_threshold_step_only_switches_visibility_and_resends_pictures_drawn_ahead(tiny_log, tmp_path):
    import dataclasses

    from inspector.frame_view import SCORE_STEP, DrawOptions
    from inspector.scene_nodes import BAND_LAYERS

    zoo = write_small_zoo(tmp_path / "zoo", ("none", "feat"))
    with inspector_in_chromium([str(tiny_log)], zoo) as (page, view):
        expect(page.get_by_text(re.compile(r"\+feat, layer 3"))).to_be_visible(timeout=TIMEOUT_MS)
        # An untrained decoder scores every box below one step: at threshold 0 all of them show,
        # in the lowest band at or above it; one step up, none.
        view.model_panel.score_slider.value = 0.0  # as dragging the slider there
        blocks = len(view.result().trace.layers)
        wait_until(lambda: getattr(view.slots.keys[view.slots.shown], "options", DrawOptions()).min_score == 0.0)
        wait_until(lambda: not view.scene.missing_blocks(view.slots.shown, blocks))
        with view.shared.lock:
            shown, key = view.slots.shown, view.slots.keys[view.slots.shown]
            up = dataclasses.replace(key, options=dataclasses.replace(key.options, min_score=SCORE_STEP))
        wait_until(lambda: view.slot_images.get(shown, up, blocks - 1) is not None)  # drawn ahead, not sent
        with view.shared.lock:
            band = view.scene._slots[shown].blocks[-1]["pred+0"]
            assert band.visible and len(view.result().layer_predictions(-1)["scores"]) > 0
            points = band.points
            mosaic, bev = view.slot_images.get(shown, up, blocks - 1)
        # The page shows the band too (no predictions above the bands: their node is hidden).
        shown_in_page = f"() => window.__viserSceneTree.getState()['{band.name}']?.effectiveVisibility ?? null"
        wait_until(lambda: page.evaluate(shown_in_page) is True)
        _slider_thumb(page, "Score threshold").focus()
        _slider_thumb(page, "Score threshold").press("ArrowRight")
        wait_until(lambda: view.state.min_score == SCORE_STEP and view.cameras.bev.image is bev)
        with view.shared.lock:
            assert view.slots.shown == shown and view.slots.keys[shown] is key  # not drawn again
            assert not band.visible and band.points is points
            assert view.cameras.mosaic.image is mosaic
        wait_until(lambda: page.evaluate(shown_in_page) is False)
        # Left alone, the tab draws the bands again around the threshold shown, and shows the same.
        wait_until(lambda: view.slots.keys[shown].options.min_score == SCORE_STEP)
        with view.shared.lock:
            assert view.slots.shown == shown
            assert not any(view.scene._slots[shown].blocks[-1][name].visible for name in BAND_LAYERS)
        assert not page.evaluate(shown_in_page)


def test_each_tab_has_its_own_view_state(server):
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            first, second = browser.new_context(), browser.new_context()
            page_a, view_a = open_inspector_page(first, server)
            page_b, view_b = open_inspector_page(second, server)
            assert view_a is not view_b
            page_a.get_by_role("button", name="next ▶").click()
            expect(page_a.get_by_text(re.compile(r"Frame 1 / 2 · index 1"))).to_be_visible(timeout=TIMEOUT_MS)
            page_b.get_by_label("Query priors").click()
            wait_until(lambda: view_b.state.variant == "feat,loc")
            # Each tab moved only itself.
            assert view_a.state.frame == 1 and view_b.state.frame == 0
            assert view_a.state.variant == "feat,loc,query" and view_b.state.variant == "feat,loc"
            expect(page_b.get_by_text(re.compile(r"Frame 0 / 2 · index 0"))).to_be_visible(timeout=TIMEOUT_MS)
            expect(page_a.get_by_label("Query priors")).to_be_checked()
        finally:
            browser.close()


def test_the_export_button_downloads_a_recording_of_the_log(server, tmp_path):
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            context = browser.new_context(accept_downloads=True)
            page, view = open_inspector_page(context, server)
            page.get_by_role("tab", name="Export").click()
            with page.expect_download(timeout=60_000) as download:
                page.get_by_role("button", name="Export").click()
            assert download.value.suggested_filename == "tiny.rrd"
            saved = tmp_path / "tiny.rrd"
            download.value.save_as(saved)
            from rerun.chunk import RrdReader

            entities = {str(c.entity_path) for c in RrdReader(saved).stream()}
            assert "/world/ego/feat-loc-query/predictions" in entities  # the tab's variant
            view.export_tab.format.value = "mcap (zip)"  # a file and its layout beside it: zipped
            with page.expect_download(timeout=60_000) as download:
                page.get_by_role("button", name="Export").click()
            assert download.value.suggested_filename == "tiny-mcap.zip"
            download.value.save_as(tmp_path / "tiny-mcap.zip")
            with zipfile.ZipFile(tmp_path / "tiny-mcap.zip") as archive:
                assert sorted(archive.namelist()) == ["tiny.layout.json", "tiny.mcap"]
        finally:
            browser.close()


def test_pr_curves_are_charts_that_hover_and_turn_variants_off(server):
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page, view = open_inspector_page(browser, server)
            page.get_by_text("Metrics", exact=True).first.click()
            page.get_by_role("button", name="Evaluate this log (all variants)").click()
            wait_until(lambda: not view.metrics_tab.log_button.disabled)  # both charts have their data
            expect(page.get_by_text(re.compile(r"AP within 50 m"))).to_be_visible(timeout=TIMEOUT_MS)
            chart = page.locator(".uplot", has_text="PR at BEV IoU 0.1, vehicle")
            expect(chart).to_be_visible(timeout=TIMEOUT_MS)
            entries = chart.locator(".u-legend .u-series")
            expect(entries).to_have_count(1 + len(view.shared.inspection.variants))  # x, then each variant
            vanilla = entries.filter(has_text="vanilla")
            assert vanilla.locator(".u-value").inner_text().strip() == "--"
            over = chart.locator(".u-over")
            expect(over).to_be_visible(timeout=TIMEOUT_MS)
            over.scroll_into_view_if_needed(timeout=TIMEOUT_MS)
            box = over.bounding_box()
            page.mouse.move(box["x"] + 0.1 * box["width"], box["y"] + 0.5 * box["height"])
            # Hovering shows the recall under the cursor and each variant's precision there.
            expect(entries.first.locator(".u-value")).to_have_text(re.compile(r"^0\.\d+$"), timeout=TIMEOUT_MS)
            expect(vanilla.locator(".u-value")).to_have_text(re.compile(r"^\d(\.\d+)?$"), timeout=TIMEOUT_MS)
            vanilla.click()
            expect(vanilla).to_have_class(re.compile(r"\bu-off\b"), timeout=TIMEOUT_MS)
            vanilla.click()
            expect(vanilla).not_to_have_class(re.compile(r"\bu-off\b"), timeout=TIMEOUT_MS)
        finally:
            browser.close()


def test_after_a_click_the_likely_next_views_are_prepared_in_the_background(server):
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page, view = open_inspector_page(browser, server)
            expect(page.get_by_text(re.compile(r"\+feat \+loc \+query, layer 3"))).to_be_visible(timeout=TIMEOUT_MS)
            prefetch = view.shared.prefetch
            done = prefetch.done
            thumb = _slider_thumb(page, "Decoder layer")
            thumb.focus()
            thumb.press("ArrowLeft")  # a click: the worker then prepares what the next one may show
            wait_until(lambda: view.state.layer == 1 and prefetch.done >= done + 2 and not prefetch.pending())
            inspection, frames = view.shared.inspection, view.log.frames
            # The one variant the checkboxes reach from all priors (query off), and the next frame.
            assert inspection.run(frames[0], "feat,loc").cached
            assert inspection.run(frames[1], "feat,loc,query").cached
            assert not inspection.run(frames[1], "none").cached  # nothing it was not asked for
            page.get_by_label("Query priors").click()
            # Served from what the worker prepared: the note of the toggled variant says so.
            expect(page.get_by_text(re.compile(r"\+feat \+loc, layer \d.* ms decoder \(cached\)"))).to_be_visible(
                timeout=TIMEOUT_MS
            )
        finally:
            browser.close()


def test_a_results_file_is_a_variant_whose_one_block_the_layer_slider_follows(tiny_log, tmp_path):
    path = tmp_path / "gt.json"
    path.write_text(json.dumps(truth_as_results(read_log(tiny_log))))
    zoo = write_small_zoo(tmp_path / "zoo", ("none", "feat,loc"))
    with inspector_in_chromium([str(tiny_log)], zoo, results={"gt": str(path)}) as (page, view):
        assert view.shared.inspection.variants == ["none", "feat,loc", "gt"]
        view.set_variant("gt")
        expect(page.get_by_text(re.compile(r"^gt, layer 1:"))).to_be_visible(timeout=TIMEOUT_MS)
        slider = view.model_panel.layer_slider
        assert (slider.max, slider.value) == (1, 1)
        assert not any(b.value for b in view.model_panel.prior_boxes.values())
        view.set_variant("feat,loc")  # back to the last of three blocks
        wait_until(lambda: view.model_panel.layer_slider.max == 3)
        assert slider.value == 3 and view.state.layer in (-1, 2)  # the last block either way


def test_a_trace_file_is_a_variant_with_its_layers_rays_and_clickable_queries(tiny_log, tmp_path):
    """A two-layer trace file with one ray of four queries in CAM_FRONT: the slider runs over its
    two layers, its ray is drawn, a click on a reference point selects that query and the Query
    tab says where it came from."""
    log = read_log(tiny_log)
    centre = log.rig.cameras[0].T_ego_cam[:3, 3]
    path, traces = write_ray_trace(tmp_path / "t.safetensors", log, moved=(0.5, 0.0, 0.0))
    zoo = write_small_zoo(tmp_path / "zoo", ("none", "feat,loc"))
    with inspector_in_chromium([str(tiny_log)], zoo, traces={"mine": str(path)}) as (page, view):
        assert view.shared.inspection.variants == ["none", "feat,loc", "mine"]
        view.set_variant("mine")
        expect(page.get_by_text(re.compile(r"^mine, layer 2:"))).to_be_visible(timeout=TIMEOUT_MS)
        assert (view.model_panel.layer_slider.max, view.model_panel.layer_slider.value) == (2, 2)
        wait_until(lambda: view.scene.shown("rays").visible and len(view.scene.shown("rays").points) == 1)
        np.testing.assert_allclose(view.scene.shown("rays").points[0], [centre, traces[0].reference[0, 3]], atol=1e-5)
        np.testing.assert_allclose(view.scene.shown("refs").points, traces[0].reference[1], atol=1e-6)
        # A click whose ray passes through the third reference point of the shown layer.
        eye = traces[0].reference[1, 2] + [0.0, 0.0, 30.0]
        view.pick_query(eye, np.array([0.0, 0.0, -1.0]))
        wait_until(lambda: view.state.query == 2)
        wait_until(lambda: "2D source 0 (as the trace file numbers them), step 2" in view.query_tab.info.content)
        page.get_by_role("tab", name="Query").click()  # and the page shows it
        expect(page.get_by_text(re.compile("as the trace file numbers them"))).to_be_visible(timeout=TIMEOUT_MS)


def test_the_single_camera_baseline_is_a_variant_whose_boxes_name_their_camera_and_pixel(tiny_log, tmp_path):
    """The paper's Table 3 baseline beside a decoder: chosen as a variant, its boxes are drawn,
    and a click on one names the camera and pixel it came from, on the page."""
    import torch

    from inspector import decoder_scene as ds
    from model.checkpoint import save_checkpoint
    from model.detector.single_camera import SINGLE_CAMERA_KIND, SingleCameraConfig, SingleCameraDetector
    from model.detector.zoo import detector_path

    zoo = write_small_zoo(tmp_path / "zoo", ("none",))
    torch.manual_seed(0)
    config = SingleCameraConfig(feature_channels=16, head_channels=16, per_camera=10)
    save_checkpoint(
        detector_path(zoo, "single-camera"), SINGLE_CAMERA_KIND, config, SingleCameraDetector(config).state_dict()
    )
    with inspector_in_chromium([str(tiny_log)], zoo) as (page, view):
        assert view.shared.inspection.variants == ["none", "single-camera"]
        view.set_variant("single-camera")
        expect(page.get_by_text(re.compile(r"^single-camera baseline, layer 1:"))).to_be_visible(timeout=TIMEOUT_MS)
        result = view.result()
        refs, _ = ds.reference_points(result.trace, view.state.layer)
        assert len(refs) == len(result.trace.origins) > 0
        target = len(refs) // 2
        view.pick_query(refs[target] + [0.0, 0.0, 30.0], np.array([0.0, 0.0, -1.0]))
        wait_until(lambda: view.state.query >= 0)
        q = view.state.query
        u, v = result.trace.origins.pixel[q].tolist()
        camera = read_log(tiny_log).rig.camera_names[int(result.trace.origins.camera[q])]
        wait_until(lambda: f"pixel ({u:.0f}, {v:.0f}) of {literal(camera)}" in view.query_tab.info.content)
        page.get_by_role("tab", name="Query").click()
        expect(page.get_by_text(re.compile(rf"pixel \({u:.0f}, {v:.0f}\) of {camera}"))).to_be_visible(
            timeout=TIMEOUT_MS
        )
