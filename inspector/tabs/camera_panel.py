"""The panel beside the 3D scene: the six camera views (front row, back row) above the BEV, and
a note on what the BEV shows."""

from __future__ import annotations

import numpy as np
import viser

from inspector.scene_nodes import JPEG_QUALITY


class CameraPanel:
    def __init__(self, gui):
        views = gui.add_panel()
        with views.add_tab("Cameras and BEV", viser.Icon.CAMERA):
            self.mosaic = gui.add_image(np.zeros((2, 3, 3), np.uint8), format="jpeg", jpeg_quality=JPEG_QUALITY)
            self.bev = gui.add_image(np.zeros((2, 2, 3), np.uint8), format="jpeg", jpeg_quality=90)
            self.note = gui.add_markdown("")
        views.dock_right()
        views.set_width(640)
