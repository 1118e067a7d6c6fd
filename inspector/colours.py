"""Every colour the inspector, its figures and its exports draw with (RGB, uint8), in one place.

viser hands per-vertex colours to three.js as linear RGB, so they render lighter than given:
these are chosen for how they look on screen.
"""

from __future__ import annotations

import numpy as np

from model.classes import CLASS_NAMES

#: Box colour per class id: vehicle orange, human blue.
CLASS_COLORS = np.array([[255, 60, 0], [0, 50, 255]], dtype=np.uint8)
assert len(CLASS_COLORS) == len(CLASS_NAMES)
#: Colour of ids outside :data:`CLASS_COLORS`.
UNKNOWN_COLOR = np.array([160, 160, 160], dtype=np.uint8)
EGO_COLOR = np.array([90, 90, 90], dtype=np.uint8)

#: Qualitative colours for the source rays of the location priors (cycled).
RAY_PALETTE = np.array(
    [
        [230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48], [145, 30, 180],
        [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212], [0, 128, 128], [220, 190, 255],
        [170, 110, 40], [255, 250, 200], [128, 0, 0], [170, 255, 195], [128, 128, 0], [255, 215, 180],
    ],
    dtype=np.uint8,
)  # fmt: skip
#: Reference points of learned (vanilla) queries and of lidar queries.
LEARNED_COLOR = np.array([150, 150, 150], dtype=np.uint8)
LIDAR_QUERY_COLOR = np.array([140, 230, 255], dtype=np.uint8)
#: Colour a prediction fades to as its score goes to zero.
FADED = np.array([90, 90, 90], dtype=np.float64)
#: The second variant's predictions in compare mode.
COMPARE_COLOR = np.array([40, 230, 120], np.uint8)
#: The selected query's reference point.
SELECTED_COLOR = np.array([[255, 255, 255]], np.uint8)
#: The failure a Failures-tab pick marks (3D, camera views, BEV): magenta, a hue no class, score or
#: compare colour uses; the object a false positive is near in a paler magenta.
HIGHLIGHT_COLOR = np.array([255, 0, 255], np.uint8)
HIGHLIGHT_NEAR_COLOR = np.array([255, 150, 255], np.uint8)
#: Camera frustums in the 3D scene; the selected query's sampling location in the camera views.
FRUSTUM_COLOR = (60, 60, 60)
SAMPLE_COLOR = (255, 255, 255)
#: The bird's-eye view: background, distance rings, the evaluation range's ring and the ego.
BEV_BACKGROUND = (24, 24, 28)
RING_COLOR = (70, 70, 80)
RANGE_RING_COLOR = (120, 120, 130)
BEV_EGO_COLOR = (200, 200, 200)
#: Text drawn on images (camera labels, video captions).
LABEL_COLOR = (255, 255, 255)
CAPTION_COLOR = (235, 235, 235)
#: Series of line plots (cycled).
PLOT_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (90, 90, 90)]
