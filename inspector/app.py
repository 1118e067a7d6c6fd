"""The live browser inspector: a viser server for looking inside the detector, frame by frame and
query by query.

Every browser tab gets its own :class:`ClientView`: its own GUI, scene and view state, so two
people on one server do not move each other's sliders. The logs and the decoders are shared
(:class:`model.detector.inspection.Inspection` caches priors and traces for all tabs). Geometry
comes from the pure builders (:mod:`inspector.scene`, :mod:`inspector.decoder_scene`,
:mod:`inspector.bev`, :mod:`inspector.camera_views`); this module only moves arrays to the screen.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import viser

from inspector import decoder_scene as ds
from inspector.frame_view import DrawOptions, bev_view, camera_tiles, camera_views, result_drawables
from inspector.panels import ap_table, compare_summary, frame_metrics_text, query_text, variant_label
from inspector.plots import line_plot
from inspector.scene import frame_summary
from inspector.scene_nodes import JPEG_QUALITY, SceneNodes, Visible
from model.classes import CLASS_NAMES
from model.data.log import Log, find_logs, read_log
from model.detector.inspection import FrameResult, Inspection, ManualBox, WhatIf, source_index
from model.detector.variants import ALL_PRIORS, PRIORS, Prior, name_of, prior_names
from model.detector.zoo import SHIPPED, available
from model.errors import UserError
from model.priors.oracle import OracleKnobs

PICK_DISTANCE = 2.0  # metres: a click selects the nearest reference point within this of the click ray


@dataclass
class ViewState:
    """What one browser tab looks at."""

    log: int = 0
    frame: int = 0
    variant: str = ""
    layer: int = -1  # -1: the last block
    min_score: float = 0.3
    what: WhatIf = field(default_factory=WhatIf)
    compare: str = ""  # second variant, "" for none
    compare_mode: str = "overlay"
    query: int = -1  # selected query, -1 for none


@dataclass
class Shared:
    """What every tab shares: the logs (and those that failed to open), the decoders."""

    logs: list[Log]
    names: list[str]
    errors: list[str]
    inspection: Inspection | None
    lock: threading.RLock = field(default_factory=threading.RLock)


def open_logs_tolerantly(paths: list[str]) -> tuple[list[Log], list[str], list[str]]:
    """Logs, their display names, and one line per log that failed to open (it is skipped)."""
    logs, errors = [], []
    for path in find_logs(paths):
        try:
            logs.append(read_log(path))
        except UserError as e:
            errors.append(str(e))
    names = [log.path.name for log in logs]
    if len(set(names)) < len(names):
        names = [str(log.path) for log in logs]
    return logs, names, errors


class ClientView:
    """One tab's GUI, scene and state, and the code that draws a frame for it."""

    def __init__(self, client: viser.ClientHandle, shared: Shared):
        self.client, self.shared = client, shared
        self.state = ViewState()
        variants = shared.inspection.variants if shared.inspection else []
        if variants:
            self.state.variant = ALL_PRIORS if ALL_PRIORS in variants else variants[-1]
        self.timings: dict[str, list[float]] = {}
        self._last_step = 0.0
        self._images: tuple[tuple[int, int], tuple[list, list]] | None = None
        self._build_scene()
        self._build_gui(variants)
        self.draw_frame()

    # --- scene ---------------------------------------------------------------------------------

    def _build_scene(self) -> None:
        self.client.camera.position = (-14.0, 0.0, 9.0)
        self.client.camera.look_at = (8.0, 0.0, 0.0)
        self.scene = SceneNodes(self.client.scene, self.log.rig)
        self.nodes = self.scene.nodes

        @self.client.scene.on_click()
        def _(event: viser.SceneClickEvent) -> None:
            self.pick_query(np.array(event.ray_origin), np.array(event.ray_direction))

    # --- GUI -----------------------------------------------------------------------------------

    def _build_gui(self, variants: list[str]) -> None:
        gui, shared = self.client.gui, self.shared
        gui.configure_theme(control_width="large", show_share_button=False, dark_mode=True)
        gui.main_panel.dock_left()
        gui.main_panel.set_width(360)
        tabs = gui.add_tab_group()
        with tabs.add_tab("View", viser.Icon.EYE):
            self._build_playback(gui)
            self._build_model(gui, variants)
            self._build_layers(gui)
        with tabs.add_tab("What-ifs", viser.Icon.ADJUSTMENTS):
            self._build_what_ifs(gui)
        with tabs.add_tab("Query", viser.Icon.POINTER):
            gui.add_markdown("Click a reference point in the 3D view, or pick a query by number.")
            self.query_number = gui.add_number("Query", -1, min=-1, step=1)
            self.query_number.on_update(lambda _: self._select(int(self.query_number.value)))
            self.query_info = gui.add_markdown("")
        with tabs.add_tab("Metrics", viser.Icon.CHART_BAR):
            self.frame_metrics = gui.add_markdown("")
            self.log_button = gui.add_button("Evaluate this log (all variants)", icon=viser.Icon.PLAYER_PLAY)
            self.log_button.on_click(lambda _: self.evaluate_log())
            self.log_metrics = gui.add_markdown("")
            self.pr_images = [gui.add_image(np.zeros((2, 2, 3), np.uint8), label=c, visible=False) for c in CLASS_NAMES]
        with tabs.add_tab("Export", viser.Icon.DOWNLOAD):
            gui.add_markdown("The current log under the current variant; the browser downloads the file.")
            self.export_format = gui.add_dropdown("Format", ["rrd", "viser", "mp4", "web (zip)"], initial_value="rrd")
            export = gui.add_button("Export", icon=viser.Icon.DOWNLOAD)
            export.on_click(lambda _: self.export())
            self.export_note = gui.add_markdown("")
        if shared.errors:
            gui.add_markdown("**Logs that could not be opened**\n\n" + "\n".join(f"- {e}" for e in shared.errors))

        # The camera views (front row, back row) above the BEV, beside the 3D scene.
        views = gui.add_panel()
        with views.add_tab("Cameras and BEV", viser.Icon.CAMERA):
            self.mosaic = gui.add_image(np.zeros((2, 3, 3), np.uint8), format="jpeg", jpeg_quality=JPEG_QUALITY)
            self.bev = gui.add_image(np.zeros((2, 2, 3), np.uint8), format="jpeg", jpeg_quality=90)
            self.bev_note = gui.add_markdown("")
        views.dock_right()
        views.set_width(640)

    def _build_playback(self, gui) -> None:
        with gui.add_folder("Playback"):
            if len(self.shared.logs) > 1:
                self.log_dropdown = gui.add_dropdown("Log", self.shared.names, initial_value=self.shared.names[0])
                self.log_dropdown.on_update(lambda _: self.set_log_by_name(self.log_dropdown.value))
            self.frame_slider = gui.add_slider("Frame", min=0, max=len(self.log) - 1, step=1, initial_value=0)
            self.frame_slider.on_update(lambda _: self.set_frame(int(self.frame_slider.value)))
            buttons = gui.add_button_group("Step", ("◀ prev", "next ▶"))
            buttons.on_click(lambda e: self.step(-1 if e.target.value == "◀ prev" else 1))
            self.playing = gui.add_checkbox("Play", initial_value=False)
            self.fps = gui.add_slider("FPS", min=1, max=10, step=1, initial_value=2)
            self.info = gui.add_markdown("")

    def _build_model(self, gui, variants: list[str]) -> None:
        with gui.add_folder("Model"):
            if not variants:
                gui.add_markdown("No decoder checkpoints: showing the logs only.")
                self.variant_dropdown = None
                return
            labels = [variant_label(v) for v in variants]
            self._variant_of_label = dict(zip(labels, variants))
            self.variant_dropdown = gui.add_dropdown("Variant", labels, initial_value=variant_label(self.state.variant))
            self.variant_dropdown.on_update(
                lambda _: self.set_variant(self._variant_of_label[self.variant_dropdown.value])
            )
            shown = prior_names(self.state.variant)
            self.prior_boxes = {}
            for prior in PRIORS:
                box = gui.add_checkbox(prior.label, initial_value=prior.name in shown)
                box.on_update(lambda _, prior=prior: self.toggle_prior(prior))
                self.prior_boxes[prior.name] = box
            self.prior_note = gui.add_markdown("")
            layers = self.shared.inspection.model(self.state.variant).num_layers
            self.layer_slider = gui.add_slider("Decoder layer", min=1, max=layers, step=1, initial_value=layers)
            self.layer_slider.on_update(lambda _: self.set_layer(int(self.layer_slider.value) - 1))
            self.score_slider = gui.add_slider("Score threshold", min=0.0, max=1.0, step=0.05, initial_value=0.3)
            self.score_slider.on_update(lambda _: self.set_min_score(float(self.score_slider.value)))
            self.compare_dropdown = gui.add_dropdown("Compare with", ["off", *labels], initial_value="off")
            self.compare_mode = gui.add_dropdown("Compare as", ["overlay", "side by side"], initial_value="overlay")
            self.compare_dropdown.on_update(lambda _: self.set_compare())
            self.compare_mode.on_update(lambda _: self.set_compare())

    def _build_layers(self, gui) -> None:
        with gui.add_folder("Layers", expand_by_default=False):
            names = {
                "gt": "Ground-truth boxes",
                "pred": "Predicted boxes",
                "refs": "Reference points",
                "priors2d": "2D prior boxes (camera views)",
                "rays": "Camera rays",
                "paths": "Query paths (above threshold)",
                "lidar": "Lidar",
                "images": "Images on frustums",
            }
            self.show = {k: gui.add_checkbox(label, initial_value=k != "paths") for k, label in names.items()}
            for key, box in self.show.items():
                # The lidar and the images belong to the frame, which redraws the model after it.
                frame_layer = key in ("lidar", "images")
                box.on_update(lambda _, f=frame_layer: self.draw_frame() if f else self.draw_model())

    def _build_what_ifs(self, gui) -> None:
        if self.shared.inspection is None:
            gui.add_markdown("What-ifs need decoder checkpoints.")
            return
        gui.add_markdown("Change what the decoder sees and re-run it (cached backbone output).")
        self.blank_semantic = gui.add_checkbox("Blank the semantic map", initial_value=False)
        self.blank_depth = gui.add_checkbox("Blank the depth map", initial_value=False)
        self.drop_camera = gui.add_dropdown(
            "Drop 2D boxes of", ["none", *self.log.rig.camera_names], initial_value="none"
        )
        with gui.add_folder("Oracle priors"):
            self.use_oracle = gui.add_checkbox("Use the ground-truth oracle", initial_value=False)
            self.knobs = {
                "box_jitter_px": gui.add_slider("Box jitter (px)", min=0.0, max=20.0, step=0.5, initial_value=0.0),
                "miss_rate": gui.add_slider("Miss rate", min=0.0, max=1.0, step=0.05, initial_value=0.0),
                "false_rate": gui.add_slider("False boxes per camera", min=0.0, max=5.0, step=0.25, initial_value=0.0),
                "depth_noise": gui.add_slider("Depth noise", min=0.0, max=0.5, step=0.01, initial_value=0.0),
                "semantic_blur": gui.add_slider(
                    "Semantic blur (cells)", min=0.0, max=5.0, step=0.25, initial_value=0.0
                ),
            }
        with gui.add_folder("Edit 2D boxes"):
            self.edit_camera = gui.add_dropdown("Camera", list(self.log.rig.camera_names))
            self.edit_box = gui.add_text("Box x0 y0 x1 y1 (px)", "150 90 200 130")
            self.edit_class = gui.add_dropdown("Class", list(CLASS_NAMES))
            add = gui.add_button("Add box")
            self.delete_index = gui.add_number("Box index", 0, min=0, step=1)
            delete = gui.add_button("Delete box")
            delete_selected = gui.add_button("Delete the selected query's box")
            clear = gui.add_button("Clear edits")
            self.edit_note = gui.add_markdown("")
        for handle in (self.blank_semantic, self.blank_depth, self.drop_camera, self.use_oracle, *self.knobs.values()):
            handle.on_update(lambda _: self.update_what_ifs())
        add.on_click(lambda _: self.add_box())
        delete.on_click(lambda _: self.delete_box())
        delete_selected.on_click(lambda _: self.delete_selected_box())
        clear.on_click(lambda _: self.set_what(dataclasses.replace(self.state.what, added=(), deleted=())))

    # --- state changes (each redraws only what it must) ----------------------------------------

    @property
    def log(self) -> Log:
        return self.shared.logs[self.state.log]

    def _timed(self, name: str, fn) -> None:
        start = time.perf_counter()
        fn()
        self.timings.setdefault(name, []).append(1000 * (time.perf_counter() - start))

    def set_log_by_name(self, name: str) -> None:
        """Only the logs the server was started with can be opened: a name from the browser is
        looked up among them, never used as a path."""
        if name in self.shared.names:
            self.set_log(self.shared.names.index(name))

    def set_log(self, index: int) -> None:
        def change() -> None:
            with self.shared.lock:
                self.state.log, self.state.frame, self.state.query = index, 0, -1
                self.state.what = WhatIf()
                self.scene.set_rig(self.log.rig)  # the rig may differ
                self.frame_slider.max = len(self.log) - 1
                self.frame_slider.value = 0
                self.draw_frame()

        self._timed("log", change)

    def set_frame(self, position: int) -> None:
        if position != self.state.frame:
            self.state.frame = min(position, len(self.log) - 1)
            self.state.what = dataclasses.replace(self.state.what, added=(), deleted=())  # edits are per frame
            self._timed("frame", self.draw_frame)

    def step(self, delta: int) -> None:
        self.frame_slider.value = (self.state.frame + delta) % len(self.log)

    def set_variant(self, variant: str) -> None:
        if variant == self.state.variant:
            return
        self.state.variant, self.state.query = variant, -1
        # The widgets follow the state; their callbacks see nothing to change and return.
        shown = prior_names(variant)
        for prior in PRIORS:
            self.prior_boxes[prior.name].value = prior.name in shown
        if self.variant_dropdown.value != variant_label(variant):
            self.variant_dropdown.value = variant_label(variant)
        self.prior_note.content = f"Showing **{variant_label(variant)}**."
        self._timed("variant", self.draw_model)

    def toggle_prior(self, prior: Prior) -> None:
        """One prior's checkbox flips that prior of the shown variant: switch to the variant it
        names, or say there is no checkpoint for it."""
        shown = prior_names(self.state.variant)
        on = self.prior_boxes[prior.name].value
        if on == (prior.name in shown):
            return  # the box already says what is shown
        name = name_of(shown | {prior.name} if on else shown - {prior.name})
        try:
            variant = name_of(prior_names(name))
        except ValueError as e:
            self.prior_note.content = f"{e}".replace("--priors: ", "")
            return
        if variant not in self.shared.inspection.variants:
            have = ", ".join(variant_label(v) for v in self.shared.inspection.variants)
            self.prior_note.content = f"No checkpoint for **{variant}**; available: {have}."
            return
        self._timed("prior toggle", lambda: self.set_variant(variant))

    def set_layer(self, layer: int) -> None:
        self.state.layer = layer
        self._timed("layer", self.draw_model)

    def set_min_score(self, value: float) -> None:
        self.state.min_score = value
        self._timed("threshold", self.draw_model)

    def set_compare(self) -> None:
        label = self.compare_dropdown.value
        self.state.compare = "" if label == "off" else self._variant_of_label[label]
        self.state.compare_mode = self.compare_mode.value
        self._timed("compare", self.draw_model)

    def set_what(self, what: WhatIf) -> None:
        self.state.what = what
        self._timed("what-if", self.draw_model)

    def update_what_ifs(self) -> None:
        knobs = OracleKnobs(**{k: float(h.value) for k, h in self.knobs.items()}) if self.use_oracle.value else None
        drop = None if self.drop_camera.value == "none" else self.drop_camera.value
        self.set_what(
            dataclasses.replace(
                self.state.what,
                blank_semantic=self.blank_semantic.value,
                blank_depth=self.blank_depth.value,
                drop_camera=drop,
                oracle=knobs,
            )
        )

    def add_box(self) -> None:
        try:
            x0, y0, x1, y1 = (float(v) for v in self.edit_box.value.replace(",", " ").split())
        except ValueError:
            self.edit_note.content = "Box: expected four numbers, x0 y0 x1 y1 in pixels."
            return
        if not (x1 > x0 and y1 > y0):
            self.edit_note.content = "Box: expected x1 > x0 and y1 > y0."
            return
        box = ManualBox(self.edit_camera.value, (x0, y0, x1, y1), CLASS_NAMES.index(self.edit_class.value))
        self.edit_note.content = f"Added a {self.edit_class.value} box to {box.camera}."
        self.set_what(dataclasses.replace(self.state.what, added=(*self.state.what.added, box)))

    def delete_box(self) -> None:
        pair = (self.edit_camera.value, int(self.delete_index.value))
        self.edit_note.content = f"Deleted box {pair[1]} of {pair[0]} (indices as in the camera view)."
        self.set_what(dataclasses.replace(self.state.what, deleted=(*self.state.what.deleted, pair)))

    def delete_selected_box(self) -> None:
        """Delete the 2D box whose ray the selected query came from."""
        result = self.result()
        q = self.state.query
        if result is None or not 0 <= q < len(result.trace.origins) or int(result.trace.origins.camera[q]) < 0:
            self.edit_note.content = "Select a query that came from a camera ray first (Query tab or a click)."
            return
        cam = self.log.rig.camera_names[int(result.trace.origins.camera[q])]
        index = source_index(self.state.what.deleted, cam, int(result.trace.origins.detection[q]))
        self.edit_note.content = f"Deleted box {index} of {cam}."
        self.state.query = -1
        self.set_what(dataclasses.replace(self.state.what, deleted=(*self.state.what.deleted, (cam, index))))

    def _select(self, query: int) -> None:
        self.state.query = query
        self._timed("select", self.draw_model)

    def pick_query(self, origin: np.ndarray, direction: np.ndarray) -> None:
        """Select the reference point (of the shown layer) nearest to the click ray."""
        result = self.result()
        if result is None:
            return
        refs, _ = ds.reference_points(result.trace, self.state.layer)
        best = ds.nearest_to_ray(refs, origin, direction, PICK_DISTANCE)
        if best >= 0:
            self.query_number.value = best  # calls _select

    # --- drawing -------------------------------------------------------------------------------

    def result(self, variant: str | None = None) -> FrameResult | None:
        variant = variant or self.state.variant
        if self.shared.inspection is None or not variant:
            return None
        frame = self.log.frames[self.state.frame]
        return self.shared.inspection.run(frame, variant, self.state.what)

    def _camera_images(self) -> list[np.ndarray]:
        """The current frame's camera images (read once per frame)."""
        return self._frame_images()[0]

    def _frame_images(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """The camera images of the current frame and their labelled, scaled view tiles."""
        key = (self.state.log, self.state.frame)
        if self._images is None or self._images[0] != key:
            frame = self.log.frames[self.state.frame]
            images = [frame.image(c.name) for c in self.log.rig.cameras]
            self._images = (key, (images, camera_tiles(frame, images)))
        return self._images[1]

    def visible(self) -> Visible:
        return Visible(**{k: h.value for k, h in self.show.items() if k in Visible.__dataclass_fields__})

    def draw_frame(self) -> None:
        """Everything that depends on the frame alone, then the model's layers."""
        with self.shared.lock:
            frame = self.log.frames[self.state.frame]
            with self.client.atomic():
                self.scene.show_frame(frame, self._camera_images(), self.visible())
                self.info.content = frame_summary(
                    self.state.frame, len(self.log) - 1, frame.index, frame.timestamp, frame.classes
                )
            self.draw_model()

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
            images, bases = self._frame_images()
            bev = bev_view(frame, drawn, options, overlay=overlay)
            if compare is not None and not overlay:  # side by side: the compared variant's own BEV
                right = dataclasses.replace(options, layer=-1, query=-1)
                bev = np.concatenate([bev, bev_view(frame, result_drawables(frame, compare, right), right)], axis=1)
            with self.client.atomic():
                self.scene.show_result(frame, drawn, options, self.visible())
                self.mosaic.image = camera_views(frame, images, bases, drawn, options)
                self.bev.image = bev
                if result is None:
                    return
                outcomes = result.outcomes(frame, self.state.min_score)
                self.frame_metrics.content = frame_metrics_text(frame, outcomes, self.state.min_score)
                if compare is not None:
                    other = compare.outcomes(frame, self.state.min_score)
                    self.bev_note.content = compare_summary(
                        frame, self.state.variant, outcomes, self.state.compare, other
                    )
                else:
                    self.bev_note.content = (
                        f"{variant_label(self.state.variant)}, layer {drawn.layer + 1}: circles are every query's "
                        f"predicted centre, coloured by score (dark low, yellow high); lines are the camera "
                        f"rays through the 2D box centroids. {result.decoder_ms:.0f} ms decoder"
                        f"{' (cached)' if result.cached else ''}."
                    )
                q = self.state.query
                self.query_info.content = query_text(result, frame, q, drawn.layer) if q >= 0 else ""

    def options(self) -> DrawOptions:
        show = self.show
        return DrawOptions(
            self.state.layer, self.state.min_score, self.state.query,
            show["gt"].value, show["pred"].value, show["refs"].value, show["priors2d"].value,
        )  # fmt: skip

    def evaluate_log(self) -> None:
        """AP per variant over the whole log under the current what-ifs, with PR curves (paper
        Tables 1-2, Fig. 4)."""
        inspection = self.shared.inspection
        if inspection is None:
            return
        self.log_button.disabled = True
        bar = self.client.gui.add_progress_bar(0.0, animated=True)
        try:

            def progress(done: int, total: int) -> None:
                bar.value = 100.0 * done / total

            results = inspection.evaluate(self.log, inspection.variants, self.state.what, progress)
            self.log_metrics.content = ap_table(results, self.shared.names[self.state.log])
            for c, (handle, name) in enumerate(zip(self.pr_images, CLASS_NAMES)):
                series = {
                    variant_label(v): (r["ap_bev_iou_0.1"]["recall"][c], r["ap_bev_iou_0.1"]["precision"][c])
                    for v, r in results.items()
                    if len(r["ap_bev_iou_0.1"]["recall"][c])
                }
                if series:
                    handle.image = line_plot(series, f"PR at BEV IoU 0.1, {name} (x recall)", log_y=False)
                    handle.visible = True
        finally:
            bar.remove()
            self.log_button.disabled = False

    def export(self) -> None:
        """Export the current log (current variant) and send it to this tab as a download."""
        import shutil
        import tempfile

        from inspector.export.rrd import export_rrd
        from inspector.export.site import export_web
        from inspector.export.video import export_mp4
        from inspector.export.viser_recording import export_viser

        fmt = self.export_format.value.split()[0]
        variants = [self.state.variant] if self.state.variant else []
        exporter = {"rrd": export_rrd, "viser": export_viser, "mp4": export_mp4, "web": export_web}[fmt]
        bar = self.client.gui.add_progress_bar(0.0, animated=True)
        done = [0]

        def progress() -> None:
            done[0] += 1
            bar.value = 100.0 * done[0] / len(self.log)

        try:
            with tempfile.TemporaryDirectory() as tmp:
                written = exporter([self.log], self.shared.inspection, variants, Path(tmp) / "export", progress)
                if fmt == "web":
                    archive = shutil.make_archive(str(Path(tmp) / f"{self.log.name}-site"), "zip", written[0].parent)
                    path = Path(archive)
                else:
                    path = written[0]
                self.client.send_file_download(path.name, path.read_bytes(), save_immediately=True)
                self.export_note.content = f"Sent {path.name} ({path.stat().st_size / 1e6:.1f} MB)."
        finally:
            bar.remove()

    def tick(self, now: float) -> None:
        """Playback: step when playing and a frame period has passed."""
        if self.playing.value and now - self._last_step >= 1.0 / self.fps.value:
            self._last_step = now
            self.step(1)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def serve(
    logs: list[str],
    checkpoints: str | Path | None = SHIPPED,
    backbone: str | Path | None = None,
    host: str = "127.0.0.1",
    port: int = 8080,
    block: bool = True,
) -> viser.ViserServer | None:
    """Serve the inspector on the logs named by ``logs`` (see :func:`find_logs`) with the decoders
    in ``checkpoints`` (``None``: logs only).

    With ``block`` it plays frames until interrupted (Ctrl-C) and stops the server; without, it
    returns the server (with ``server.views``, the live :class:`ClientView` of each tab) for the
    caller to stop.
    """
    opened, names, errors = open_logs_tolerantly(logs)
    for e in errors:
        print(f"priorlens: warning: skipped a log: {e}", file=sys.stderr)
    if not opened:
        raise UserError(f"logs: none of {', '.join(logs)} could be opened")
    inspection = None
    if checkpoints is not None and available(checkpoints):
        inspection = Inspection(backbone or Path(checkpoints) / "backbone", checkpoints)
    shared = Shared(opened, names, errors, inspection)
    if not is_loopback(host):
        print(
            f"priorlens: warning: serving on {host}: anyone who can reach this address can use the inspector",
            file=sys.stderr,
        )
    server = viser.ViserServer(host=host, port=port, label="priorlens", verbose=False)
    views: dict[int, ClientView] = {}
    server.views = views  # type: ignore[attr-defined]

    @server.on_client_connect
    def _(client: viser.ClientHandle) -> None:
        views[client.client_id] = ClientView(client, shared)

    @server.on_client_disconnect
    def _(client: viser.ClientHandle) -> None:
        views.pop(client.client_id, None)

    def play_forever() -> None:
        while True:
            for view in list(views.values()):
                try:
                    view.tick(time.monotonic())
                except Exception as e:  # a closing tab must not stop playback for the others
                    print(f"priorlens: warning: playback: {e}", file=sys.stderr)
            time.sleep(0.05)

    variants = ", ".join(inspection.variants) if inspection else "none"
    print(
        f"priorlens inspector: http://{host}:{server.get_port()}  ({len(opened)} logs, decoders: {variants})",
        flush=True,
    )
    if not block:
        threading.Thread(target=play_forever, daemon=True).start()
        return server
    try:
        play_forever()
    finally:
        server.stop()
