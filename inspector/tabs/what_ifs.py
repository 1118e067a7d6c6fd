"""The What-ifs tab: re-run the decoder on changed priors (blank maps, a camera's boxes dropped,
the ground-truth oracle and its noise knobs, 2D boxes added or deleted by hand)."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from inspector.markup import literal
from inspector.widgets import on_user_change
from model.classes import CLASS_NAMES
from model.detector.what_ifs import ManualBox, source_index
from model.priors.oracle import OracleKnobs

if TYPE_CHECKING:
    from inspector.app import ClientView


class WhatIfs:
    def __init__(self, gui, view: ClientView):
        self.view = view
        if view.shared.inspection is None:
            gui.add_markdown("What-ifs need decoder checkpoints.")
            return
        gui.add_markdown("Change what the decoder sees and re-run it (cached backbone output).")
        self.blank_semantic = gui.add_checkbox("Blank the semantic map", initial_value=False)
        self.blank_depth = gui.add_checkbox("Blank the depth map", initial_value=False)
        self.drop_camera = gui.add_dropdown(
            "Drop 2D boxes of", ["none", *view.log.rig.camera_names], initial_value="none"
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
            self.edit_camera = gui.add_dropdown("Camera", list(view.log.rig.camera_names))
            self.edit_box = gui.add_text("Box x0 y0 x1 y1 (px)", "150 90 200 130")
            self.edit_class = gui.add_dropdown("Class", list(CLASS_NAMES))
            add = gui.add_button("Add box")
            self.delete_index = gui.add_number("Box index", 0, min=0, step=1)
            delete = gui.add_button("Delete box")
            delete_selected = gui.add_button("Delete the selected query's box")
            clear = gui.add_button("Clear edits")
            self.edit_note = gui.add_markdown("")
        for handle in (self.blank_semantic, self.blank_depth, self.drop_camera, self.use_oracle, *self.knobs.values()):
            on_user_change(handle, self.update)
        add.on_click(lambda _: self.add_box())
        delete.on_click(lambda _: self.delete_box())
        delete_selected.on_click(lambda _: self.delete_selected_box())
        clear.on_click(lambda _: view.set_what(dataclasses.replace(view.state.what, added=(), deleted=())))

    def update(self) -> None:
        knobs = OracleKnobs(**{k: float(h.value) for k, h in self.knobs.items()}) if self.use_oracle.value else None
        drop = None if self.drop_camera.value == "none" else self.drop_camera.value
        what = dataclasses.replace(
            self.view.state.what,
            blank_semantic=self.blank_semantic.value,
            blank_depth=self.blank_depth.value,
            drop_camera=drop,
            oracle=knobs,
        )
        self.view.set_what(what)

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
        self.edit_note.content = f"Added a {literal(self.edit_class.value)} box to {literal(box.camera)}."
        what = self.view.state.what
        self.view.set_what(dataclasses.replace(what, added=(*what.added, box)))

    def delete_box(self) -> None:
        pair = (self.edit_camera.value, int(self.delete_index.value))
        self.edit_note.content = f"Deleted box {pair[1]} of {literal(pair[0])} (indices as in the camera view)."
        what = self.view.state.what
        self.view.set_what(dataclasses.replace(what, deleted=(*what.deleted, pair)))

    def delete_selected_box(self) -> None:
        """Delete the 2D box whose ray the selected query came from."""
        view = self.view
        result = view.result()
        q = view.state.query
        if result is None or not 0 <= q < len(result.trace.origins) or int(result.trace.origins.camera[q]) < 0:
            self.edit_note.content = "Select a query that came from a camera ray first (Query tab or a click)."
            return
        if not result.trace.rays_from_priors:
            self.edit_note.content = (
                "This query's ray comes from a trace file, not from the 2D priors the edits change."
            )
            return
        cam = view.log.rig.camera_names[int(result.trace.origins.camera[q])]
        index = source_index(view.state.what.deleted, cam, int(result.trace.origins.detection[q]))
        self.edit_note.content = f"Deleted box {index} of {literal(cam)}."
        view.state.query = -1
        view.set_what(dataclasses.replace(view.state.what, deleted=(*view.state.what.deleted, (cam, index))))
