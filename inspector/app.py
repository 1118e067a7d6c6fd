"""The live browser inspector's tab: what one browser tab shows and how it changes, frame by
frame and query by query (the server that makes a tab per browser is :mod:`inspector.server`).

Every browser tab gets its own :class:`ClientView`: its own GUI, scene and view state, so two
people on one server do not move each other's sliders. The logs and the decoders are shared
(:class:`Shared`; :class:`model.detector.inspection.Inspection` caches priors and traces for all
tabs). The tabs' GUI blocks live in ``inspector/tabs/``, the drawing ahead while the user looks in
:mod:`inspector.staging`. Geometry comes from the pure builders (:mod:`inspector.scene`,
:mod:`inspector.decoder_scene`, :mod:`inspector.bev`, :mod:`inspector.camera_views`); this module
only moves arrays to the screen.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import viser

from inspector import decoder_scene as ds
from inspector.camera_views import highlight_tiles
from inspector.frame_view import (
    TILE_WIDTH,
    DrawOptions,
    block_drawables,
    camera_tiles,
    focus_view,
    highlighted,
    result_drawables,
    view_images,
)
from inspector.markup import literal
from inspector.panels import compare_summary, variant_label
from inspector.prefetch import Prefetcher
from inspector.scene import Highlight, frame_summary, frustum_image
from inspector.scene_nodes import SceneNodes
from inspector.scene_slots import SlotImages, SlotKey, SlotTable, slot_key
from inspector.staging import IdleStaging
from inspector.tabs.camera_panel import CameraPanel
from inspector.tabs.export_tab import ExportTab
from inspector.tabs.failures import FailuresTab, IndexBuild, failure_highlight
from inspector.tabs.metrics import MetricsTab
from inspector.tabs.query import QueryTab
from inspector.tabs.view_tab import Layers, ModelPanel, Playback
from inspector.tabs.what_ifs import WhatIfs
from inspector.widgets import set_quietly
from model.data.codecs import reduction
from model.data.log import Log
from model.detector.inspection import FrameResult, Inspection
from model.detector.variants import ALL_PRIORS, one_toggle_away
from model.detector.what_ifs import WhatIf
from model.failure_index import FailureIndex

PICK_DISTANCE = 2.0  # metres: a click selects the nearest reference point within this of the click ray
#: Decoder results a tab keeps drawn in its scene: the shown one and, staged hidden while the user
#: looks, those one prior's checkbox away (at most three for the shipped variants), so that a
#: prior toggle is a switch of visibility (docs/performance.md).
SCENE_SLOTS = 4
#: How long a redraw waits after sending the view images before it queues the scene's messages.
IMAGES_FIRST_S = 0.002
#: The page without its decorative transitions (a checkbox's tick, a panel's slide): in a
#: software-rendered browser every frame of one repaints and composites the whole page, and the
#: 3D view's next frame waits behind them (docs/performance.md). State changes still show at once.
STILL_PAGE = "<style>*, *::before, *::after { transition: none !important; animation: none !important; }</style>"
#: Text breaks inside a word too long for its panel (a log's path, a name from an input) rather
#: than running out of sight under the panel's edge; in a table only the first column, the names
#: (the numbers beside them keep their width).
WRAP_LONG_WORDS = "<style>p, li, td:first-child { overflow-wrap: anywhere; }</style>"


@dataclass
class ViewState:
    """What one browser tab looks at."""

    log: int = 0
    frame: int = 0
    variant: str = ""
    layer: int = -1  # -1: the last block
    min_score: float = 0.3
    nms: bool = True  # post-processed predictions; off: the decoder's raw best pairs
    what: WhatIf = field(default_factory=WhatIf)
    compare: str = ""  # second variant, "" for none
    compare_mode: str = "overlay"
    query: int = -1  # selected query, -1 for none
    highlight: Highlight | None = None  # a Failures-tab pick's boxes, until the next pick or a frame change
    focus: str = ""  # the camera shown alone at full resolution, "" for all


@dataclass
class Shared:
    """What every tab shares: the logs (and those that failed to open), the decoders."""

    logs: list[Log]
    names: list[str]
    errors: list[str]
    inspection: Inspection | None
    lock: threading.RLock = field(default_factory=threading.RLock)
    prefetch: Prefetcher | None = None  # prepares the frames a playing tab shows next
    index: FailureIndex | None = None  # the failure index of --index, or the one the Failures tab built
    index_build: IndexBuild | None = None  # without --index: the Failures tab's build of one


class ClientView:
    """One tab's GUI, scene and view state, and the redraws. The tabs (``inspector/tabs/``) hold
    their GUI blocks and change the state through this class's ``set_*`` methods; each change
    redraws once."""

    def __init__(self, client: viser.ClientHandle, shared: Shared):
        self.client, self.shared = client, shared
        self.state = ViewState()
        variants = shared.inspection.variants if shared.inspection else []
        if variants:
            self.state.variant = ALL_PRIORS if ALL_PRIORS in variants else variants[-1]
        self.timings: dict[str, list[float]] = {}
        self._images: tuple[tuple[int, int], tuple[list, list]] | None = None

        # The 3D scene: a click picks the nearest reference point.
        client.camera.position = (-14.0, 0.0, 9.0)
        client.camera.look_at = (8.0, 0.0, 0.0)
        self.scene = SceneNodes(client.scene, self.log.rig, slots=SCENE_SLOTS)
        self.slots = SlotTable(SCENE_SLOTS)  # what each of the scene's slots holds
        self.slot_images = SlotImages()  # the view images of what each slot holds
        self.last_action = time.monotonic()  # the end of the last user action this tab handled
        self.staging = IdleStaging(self)
        self.nodes = self.scene.nodes
        client.scene.on_click()(lambda e: self.pick_query(np.array(e.ray_origin), np.array(e.ray_direction)))

        # The GUI: the tabs on the left, the camera views and the BEV on the right.
        gui = client.gui
        gui.configure_theme(control_width="large", show_share_button=False, dark_mode=True)
        gui.main_panel.dock_left()
        gui.main_panel.set_width(360)
        gui.add_html(STILL_PAGE + WRAP_LONG_WORDS)
        tabs = gui.add_tab_group()
        with tabs.add_tab("View", viser.Icon.EYE):
            self.playback = Playback(gui, self)
            self.model_panel = ModelPanel(gui, self, variants)
            self.layers = Layers(gui, self)
        with tabs.add_tab("What-ifs", viser.Icon.ADJUSTMENTS):
            self.what_ifs = WhatIfs(gui, self)
        with tabs.add_tab("Query", viser.Icon.POINTER):
            self.query_tab = QueryTab(gui, self)
        with tabs.add_tab("Metrics", viser.Icon.CHART_BAR):
            self.metrics_tab = MetricsTab(gui, self)
        with tabs.add_tab("Failures", viser.Icon.BUG):
            self.failures_tab = FailuresTab(gui, self)
        with tabs.add_tab("Export", viser.Icon.DOWNLOAD):
            self.export_tab = ExportTab(gui, self)
        if shared.errors:
            listed = "\n".join(f"- {literal(e)}" for e in shared.errors)  # each line quotes its file
            gui.add_markdown("**Logs that could not be opened**\n\n" + listed)
        self.cameras = CameraPanel(gui, self)
        self.draw_frame()
        self.prefetch_likely()

    # --- state changes (each redraws once) -----------------------------------------------------

    @property
    def log(self) -> Log:
        return self.shared.logs[self.state.log]

    def timed(self, name: str, fn) -> None:
        """Handle a user's action (prefetching waits meanwhile) and record how long it took."""
        start = time.perf_counter()
        if self.shared.prefetch is None:
            fn()
        else:
            with self.shared.prefetch.user_action():
                fn()
        self.timings.setdefault(name, []).append(1000 * (time.perf_counter() - start))
        self.last_action = time.monotonic()
        if not self.playback.playing.value:  # playback asks for the frames it will show itself
            self.prefetch_likely()

    def prefetch_likely(self) -> None:
        """While the user looks, prepare what the next click most likely shows: this frame under
        each variant one prior's checkbox away (a decoder run each), then the next frame under
        the shown and the compared variant (the backbone and a decoder run)."""
        if self.shared.prefetch is None or not self.state.variant:
            return
        frame = self.log.frames[self.state.frame]
        ahead = self.log.frames[(self.state.frame + 1) % len(self.log)]
        variants = [v for v in (self.state.variant, self.state.compare) if v]
        near = one_toggle_away(self.state.variant, self.shared.inspection.variants)
        jobs = [(frame, v) for v in near] + [(ahead, v) for v in variants]
        self.shared.prefetch.request(self.client.client_id, jobs, self.state.what)

    def prefetch(self, frames: list[int]) -> None:
        """Ask for the frames at ``frames`` (positions in the log) to be prepared in the
        background under the current variant (and the compared one) and what-ifs."""
        if self.shared.prefetch is None or not self.state.variant:
            return
        variants = [v for v in (self.state.variant, self.state.compare) if v]
        jobs = [(self.log.frames[i], v) for i in frames for v in variants]
        self.shared.prefetch.request(self.client.client_id, jobs, self.state.what)

    def ready(self, position: int) -> bool:
        """Whether the frame at ``position`` (in the log) can be shown without computing: its
        results under the shown and the compared variant and the what-ifs are cached."""
        if self.shared.inspection is None or not self.state.variant:
            return True
        frame = self.log.frames[position]
        variants = [v for v in (self.state.variant, self.state.compare) if v]
        return all(self.shared.inspection.peek(frame, v, self.state.what) is not None for v in variants)

    def set_log_by_name(self, name: str) -> None:
        """Only the logs the server was started with can be opened: a name from the browser is
        looked up among them, never used as a path."""
        if name in self.shared.names:
            self.set_log(self.shared.names.index(name))

    def set_log(self, index: int) -> None:
        if index == self.state.log:
            return  # the widgets following a jump (or the same log picked again)

        def change() -> None:
            with self.shared.lock:
                self.state.log, self.state.frame, self.state.query = index, 0, -1
                self.state.what, self.state.highlight = WhatIf(), None
                self.scene.set_rig(self.log.rig)  # the rig may differ
                self.cameras.new_log(self.log.rig.camera_names)
                self.playback.new_log()
                self.draw_frame()

        self.timed("log", change)

    def set_frame(self, position: int) -> None:
        if position != self.state.frame:
            self.state.frame = min(position, len(self.log) - 1)
            self.state.what = dataclasses.replace(self.state.what, added=(), deleted=())  # edits are per frame
            self.state.highlight = None  # a pick's highlight lasts until the user moves on
            self.timed("frame", self.draw_frame)

    def set_variant(self, variant: str) -> None:
        if variant == self.state.variant:
            return
        self.state.variant, self.state.query = variant, -1
        self.model_panel.show_variant(variant)
        self.timed("variant", self.draw_model)

    def set_layer(self, layer: int) -> None:
        """Show decoder block ``layer`` (-1: the last). The slider set to follow the state (a
        variant of another depth, :meth:`ModelPanel.show_variant`) names the block shown: nothing
        to change, no second draw."""
        inspection = self.shared.inspection
        if inspection is not None and self.state.variant:
            blocks = inspection.model(self.state.variant).num_layers
            if layer % blocks == self.state.layer % blocks:
                return
        self.state.layer = layer
        self.timed("layer", self.draw_model)

    def set_min_score(self, value: float) -> None:
        self.state.min_score = value
        self.timed("threshold", self.draw_model)
        failures = getattr(self, "failures_tab", None)
        if failures is not None:
            failures.threshold_changed()  # its comparison is at this threshold

    def set_nms(self, on: bool) -> None:
        self.state.nms = on
        self.timed("nms", self.draw_model)

    def set_compare(self, variant: str, mode: str) -> None:
        self.state.compare, self.state.compare_mode = variant, mode
        self.timed("compare", self.draw_model)

    def set_focus(self, camera: str) -> None:
        """Show ``camera`` alone at full resolution ("" for all cameras)."""
        if camera == self.state.focus or (camera and camera not in self.log.rig.camera_names):
            return
        self.state.focus = camera
        self.cameras.show_focus(camera)
        self.timed("focus", self.draw_focus)

    def set_what(self, what: WhatIf) -> None:
        self.state.what = what
        self.timed("what-if", self.draw_model)

    def select(self, query: int) -> None:
        if query == self.state.query:
            return
        self.state.query = query
        self.timed("select", self.draw_model)

    def jump(self, log_name: str, frame_index: int, variant: str, query: int, failure: dict | None = None) -> None:
        """Show one place at once (the Failures tab's pick): the log named ``log_name`` (one this
        inspector opened), its frame of index ``frame_index``, ``variant`` where it is served, the
        query ``query`` selected, and the failure index's row ``failure`` highlighted
        (:func:`failure_highlight`) until the next pick or a change of frame; the state changes
        once, the widgets follow, one redraw."""
        if log_name not in self.shared.names:
            return
        index = self.shared.names.index(log_name)
        positions = {f.index: k for k, f in enumerate(self.shared.logs[index].frames)}
        if frame_index not in positions:
            return

        def change() -> None:
            with self.shared.lock:
                new_log = index != self.state.log
                self.state.log, self.state.frame, self.state.query = index, positions[frame_index], query
                self.state.what = WhatIf()
                if new_log:
                    self.scene.set_rig(self.log.rig)
                    self.cameras.new_log(self.log.rig.camera_names)
                    self.playback.frame_slider.max = len(self.log) - 1
                    if hasattr(self.playback, "log_dropdown"):
                        set_quietly(self.playback.log_dropdown, log_name)
                set_quietly(self.playback.frame_slider, self.state.frame)
                if self.shared.inspection is not None and variant in self.shared.inspection.variants:
                    self.state.variant = variant
                    self.model_panel.show_variant(variant)
                set_quietly(self.query_tab.number, query)
                shown = self.result() if failure is not None and self.state.variant == variant else None
                frame = self.log.frames[self.state.frame]
                predictions = shown.predictions if shown is not None else None
                self.state.highlight = failure_highlight(failure, frame, predictions) if failure else None
                self.draw_frame()

        self.timed("jump", change)

    def pick_query(self, origin: np.ndarray, direction: np.ndarray) -> None:
        """Select the reference point (of the shown layer) nearest to the click ray."""
        result = self.result()
        if result is None:
            return
        refs, _ = ds.reference_points(result.trace, self.state.layer)
        best = ds.nearest_to_ray(refs, origin, direction, PICK_DISTANCE)
        if best >= 0:
            set_quietly(self.query_tab.number, best)
            self.select(best)

    def tick(self, now: float) -> None:
        self.playback.tick(now)
        self.staging.draw_near_block_images()
        self.staging.stage_neighbours()

    def key_here(self, result: FrameResult, compare, overlay: bool, options: DrawOptions) -> SlotKey:
        """:func:`slot_key` of ``result`` in this tab's current place (log, frame, what-ifs, highlight)."""
        place = (self.state.log, self.state.frame, self.state.what, self.state.highlight)
        return slot_key(result, compare, overlay, options, place)

    def near_variants(self) -> set[str]:
        """The variants one prior's checkbox away from the tab's."""
        return set(one_toggle_away(self.state.variant, self.shared.inspection.variants))

    def result(self, variant: str | None = None) -> FrameResult | None:
        variant = variant or self.state.variant
        if self.shared.inspection is None or not variant:
            return None
        frame = self.log.frames[self.state.frame]
        # The sampling locations and attention weights are drawn only for a selected query.
        full = self.state.query >= 0 and variant == self.state.variant
        return self.shared.inspection.run(frame, variant, self.state.what, full=full)

    def _camera_images(self) -> dict:
        """The current frame's camera images (``images``, decoded no larger than the view tiles
        need: a 1600x900 camera at 400x225, in the JPEG's DCT) and their frustum pictures
        (``frustum``: :func:`frustum_image`), read and scaled once per frame; the view tiles drawn
        from them are kept beside them (:meth:`_frame_images`), and a focused camera's image at
        full size (``full``, :meth:`_focus_image`)."""
        key = (self.state.log, self.state.frame)
        if self._images is None or self._images[0] != key:
            frame = self.log.frames[self.state.frame]
            images = [frame.image(c.name, reduction(c.width, c.height, (TILE_WIDTH, 1))) for c in frame.rig.cameras]
            self._images = (key, {"images": images, "frustum": [frustum_image(img) for img in images], "full": {}})
        return self._images[1]

    def frame_images(self, gt: bool = False) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """The camera images of the current frame and their labelled, scaled view tiles, with
        ``gt`` the ground truth drawn on them and over it the highlight of a Failures-tab pick
        (each read or drawn once per frame and highlight)."""
        cached = self._camera_images()
        name = "gt tiles" if gt else "tiles"
        frame = self.log.frames[self.state.frame]
        if name not in cached:
            cached[name] = camera_tiles(frame, cached["images"], gt=gt, scaled=cached["frustum"])
        highlight = self.state.highlight
        if highlight is None:
            return cached["images"], cached[name]
        if (name, highlight) not in cached:
            cached[name, highlight] = highlight_tiles(frame.rig.cameras, cached[name], highlight)
        return cached["images"], cached[name, highlight]

    def options(self) -> DrawOptions:
        """What the tab draws: its state and the Layers folder's checkboxes."""
        return DrawOptions(
            layer=self.state.layer, min_score=self.state.min_score, query=self.state.query, nms=self.state.nms,
            prior_min_score=float(self.layers.prior_min_score.value),
            **{k: bool(h.value) for k, h in self.layers.show.items()},
        )  # fmt: skip

    def draw_frame(self) -> None:
        """Everything that depends on the frame alone, then the model's layers."""
        with self.shared.lock:
            frame = self.log.frames[self.state.frame]
            with self.client.atomic():
                self.scene.show_frame(frame, self._camera_images()["frustum"], self.options())
                self.scene.show_highlight(self.state.highlight)
                self.playback.info.content = frame_summary(
                    self.state.frame, len(self.log) - 1, frame.index, frame.timestamp, frame.classes
                )
                domain = self.domain_line()
                if self.playback.domain.content != domain:
                    self.playback.domain.content = domain
            self.draw_model()

    def domain_line(self) -> str:
        """The models' one-line domain warning for the shown log and variant (markdown), or ""."""
        inspection = self.shared.inspection
        line = inspection.out_of_domain(self.log, self.state.variant) if inspection else None
        return f"⚠ {literal(line)}" if line else ""

    def draw_model(self) -> None:
        """The decoder's view of the current frame under the current state: what it shows is built
        once (:func:`result_drawables`) and handed to the 3D scene, the camera views and the BEV."""
        with self.shared.lock:
            frame = self.log.frames[self.state.frame]
            result = self.result()
            compare = self.result(self.state.compare) if self.state.compare and result else None
            overlay = self.state.compare_mode == "overlay"
            options = self.options()
            drawn = result_drawables(frame, result, options, compare if overlay else None)
            # Every block's layers are in the scene, and the results one checkbox away are staged
            # beside them (stage_neighbours): a change of block or of such a prior alone is a
            # switch of visibility, which the browser shows a frame sooner than new geometry.
            key = self.key_here(result, compare, overlay, options) if drawn is not None else None
            held = self.slots.holding(key)
            slot = held if held is not None else self.slots.choose(key, self.near_variants())
            blocks = None
            if drawn is not None and held is None:  # the shown block now, the others once it is sent
                blocks = [drawn if k == drawn.layer else None for k in range(len(result.trace.layers))]
            known = self.slot_images.get(held, key, drawn.layer) if held is not None else None
            if known is not None:
                mosaic, bev = known  # drawn when the slot's result was staged or shown before
            else:
                mosaic, bev = self.drawn_view_images(frame, drawn, options, compare, overlay)
                if key is not None:
                    self.slot_images.put(slot, key, drawn.layer, (mosaic, bev))
            if self.state.focus:
                mosaic = self._focus_image(frame, drawn, options)
            # The view images first, in a batch of their own: the client applies a batch of GUI
            # messages alone as it arrives, where one with scene messages waits for a frame.
            with self.client.atomic():
                self.cameras.mosaic.image = mosaic
                self.cameras.bev.image = bev
            self.client.flush()
            # The server sends a window of messages only outside atomic blocks: let the images go
            # in their own window before the scene's block starts (else both wait for a frame).
            time.sleep(IMAGES_FIRST_S)
            with self.client.atomic():
                if held is not None and drawn.layer in self.scene.missing_blocks(held, drawn.layer + 1):
                    self.scene.fill_blocks(held, {drawn.layer: drawn}, options)  # staged without it
                if held is not None:  # drawn before: the block, the threshold or the slot shown change
                    self.scene.show_staged(frame, drawn, options, held)
                else:
                    self.scene.show_result(frame, drawn, options, blocks, slot)
                    self.slots.keys[slot] = key
                self.slots.shown = slot
                if drawn is not None:
                    self._refresh_panels(frame, result, compare, drawn)
            self.client.flush()  # the scene's batch too goes out now, not at the next send window
            # The hidden blocks, for a change of block to switch to; while playing, not before the
            # tab is left alone (stage_neighbours): each frame's would cost the page more than it shows.
            playing = self.playback.playing.value
            missing = (
                self.scene.missing_blocks(slot, len(result.trace.layers)) if drawn is not None and not playing else []
            )
            if missing:
                rest = {k: block_drawables(drawn, k, options) for k in missing}
                with self.client.atomic():
                    self.scene.fill_blocks(slot, rest, options)
                self.client.flush()

    def draw_focus(self) -> None:
        """The camera view alone, after a change of focus, zoom or pan (the scene stays)."""
        with self.shared.lock:
            frame = self.log.frames[self.state.frame]
            result, options = self.result(), self.options()
            compare = self.result(self.state.compare) if self.state.compare and result else None
            overlay = self.state.compare_mode == "overlay"
            drawn = result_drawables(frame, result, options, compare if overlay else None)
            if self.state.focus:
                image = self._focus_image(frame, drawn, options)
            else:
                image, _ = self.drawn_view_images(frame, drawn, options, compare, overlay)
            self.cameras.mosaic.image = image
            self.client.flush()

    def _focus_image(self, frame, drawn, options: DrawOptions) -> np.ndarray:
        """The focused camera at full resolution with every overlay (:func:`focus_view`)."""
        k = frame.rig.camera_names.index(self.state.focus)
        full = self._camera_images()["full"]
        if k not in full:
            full[k] = frame.image(self.state.focus)
        image = full[k]
        centre = self.cameras.centre(image.shape[1], image.shape[0])
        zoom = float(self.cameras.zoom.value)
        return focus_view(frame, image, k, drawn, options, zoom, centre, self.state.highlight)

    def drawn_view_images(self, frame, drawn, options: DrawOptions, compare: FrameResult | None, overlay: bool):
        """:func:`view_images` of ``drawn`` on this tab's current frame, with its highlight."""
        images = view_images(frame, *self.frame_images(gt=options.gt), drawn, options, compare, overlay)
        return highlighted(images, self.state.highlight)

    def _refresh_panels(self, frame, result: FrameResult, compare: FrameResult | None, drawn) -> None:
        """The Metrics tab, the note under the views and the Query tab, for the shown result."""
        outcomes = result.outcomes(frame, self.state.min_score, self.state.nms)
        self.metrics_tab.refresh(frame, outcomes, self.state.min_score)
        if compare is not None:
            other = compare.outcomes(frame, self.state.min_score, self.state.nms)
            self.cameras.note.content = compare_summary(frame, self.state.variant, outcomes, self.state.compare, other)
        else:
            self.cameras.note.content = (
                f"{literal(variant_label(self.state.variant))}, layer {drawn.layer + 1}: circles are every query's "
                f"predicted centre, coloured by score (dark low, yellow high); lines are the camera "
                f"rays through the 2D box centroids. {result.decoder_ms:.0f} ms decoder"
                f"{' (cached)' if result.cached else ''}."
            )
        self.query_tab.refresh(frame, drawn, self.state.query)
