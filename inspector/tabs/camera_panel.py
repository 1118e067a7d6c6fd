"""The panel beside the 3D scene: the six camera views (front row, back row) above the BEV, and
a note on what the BEV shows; or one camera focused, at full resolution, with its zoom and pan."""

from __future__ import annotations

import numpy as np
import viser

from inspector.scene_nodes import JPEG_QUALITY
from inspector.widgets import on_user_change, set_quietly

#: The panel's width with all cameras, and with one focused (wide enough to show a 1600 px
#: camera at 1200 px or more beside the controls).
PANEL_WIDTH = 640
FOCUS_PANEL_WIDTH = 1280
ALL_CAMERAS = "all cameras"


class CameraPanel:
    def __init__(self, gui, view):
        self.view = view
        self.panel = gui.add_panel()
        with self.panel.add_tab("Cameras and BEV", viser.Icon.CAMERA):
            self.focus = gui.add_dropdown(
                "Focus", [ALL_CAMERAS, *view.log.rig.camera_names], initial_value=ALL_CAMERAS,
                hint="one camera at full resolution, with every overlay; zoom and pan it below",
            )  # fmt: skip
            focused = lambda: view.set_focus("" if self.focus.value == ALL_CAMERAS else self.focus.value)  # noqa: E731
            on_user_change(self.focus, focused)
            self.zoom = gui.add_slider("Zoom", min=1.0, max=8.0, step=0.5, initial_value=1.0, visible=False)
            self.follow = gui.add_checkbox(
                "Centre on the query", initial_value=True, visible=False,
                hint="a zoomed view centres on where the selected query samples this camera",
            )  # fmt: skip
            self.pan_x = gui.add_slider("Pan across", min=0.0, max=1.0, step=0.01, initial_value=0.5, visible=False)
            self.pan_y = gui.add_slider("Pan down", min=0.0, max=1.0, step=0.01, initial_value=0.5, visible=False)
            for handle in (self.zoom, self.follow, self.pan_x, self.pan_y):
                on_user_change(handle, view.draw_focus)
            self.mosaic = gui.add_image(np.zeros((2, 3, 3), np.uint8), format="jpeg", jpeg_quality=JPEG_QUALITY)
            self.bev = gui.add_image(np.zeros((2, 2, 3), np.uint8), format="jpeg", jpeg_quality=90)
            self.note = gui.add_markdown("")
        self.panel.dock_right()
        self.panel.set_width(PANEL_WIDTH)

    def new_log(self, cameras: tuple[str, ...]) -> None:
        """Another log's cameras to focus on; a focused camera the log lacks falls back to all."""
        self.focus.options = [ALL_CAMERAS, *cameras]
        if self.focus.value not in cameras:
            set_quietly(self.focus, ALL_CAMERAS)
            self.view.set_focus("")

    def show_focus(self, camera: str) -> None:
        """The widgets and the panel's width for ``camera`` focused ("" for all cameras)."""
        for handle in (self.zoom, self.follow, self.pan_x, self.pan_y):
            handle.visible = bool(camera)
        self.panel.set_width(FOCUS_PANEL_WIDTH if camera else PANEL_WIDTH)

    def centre(self, width: int, height: int) -> tuple[float, float] | None:
        """The zoomed view's centre in camera pixels, or None: on the selected query."""
        if self.follow.value:
            return None
        return float(self.pan_x.value) * (width - 1), float(self.pan_y.value) * (height - 1)
