"""The inspector's 3D scene as viser nodes: one owner for a browser tab's scene and for the
server scene a ``.viser`` recording is made from, so both draw the same way. Arrays come from the
pure builders; this module only moves them into nodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import viser

from inspector import decoder_scene as ds
from inspector.colours import COMPARE_COLOR, FRUSTUM_COLOR, SELECTED_COLOR
from inspector.frame_view import DrawOptions, ResultDrawables
from inspector.scene import camera_frustum_pose, ego_segments, frustum_image, ground_truth_segments, lidar_colors
from model.data.log import Frame, Rig

FRUSTUM_SCALE = 0.8  # viser normalises a frustum's volume to this size (about metres)
JPEG_QUALITY = 80


@dataclass(frozen=True)
class Visible:
    """Which 3D layers are drawn."""

    gt: bool = True
    pred: bool = True
    refs: bool = True
    rays: bool = True
    paths: bool = False
    lidar: bool = True
    images: bool = True


class SceneNodes:
    """Grid, ego, frustums and one node per drawing layer in ``scene`` (a tab's or the server's).

    The viser client rejects empty buffers: every layer starts from a hidden placeholder and is
    hidden rather than emptied.
    """

    def __init__(self, scene: viser.SceneApi, rig: Rig):
        self.scene = scene
        scene.set_up_direction("+z")
        # Lines and points only: shadow maps (three cascades) and the image-based lighting of the
        # default environment map change nothing they show, and cost a software-rendering
        # browser about a third of each frame's time.
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        scene.configure_environment_map(hdri=None)
        scene.add_grid("/ego/grid", width=120.0, height=120.0, cell_size=1.0, section_size=10.0)
        scene.add_frame("/ego/axes", axes_length=1.0, axes_radius=0.03)
        ego, ego_colors = ego_segments()
        scene.add_line_segments("/ego/vehicle", ego, ego_colors, thickness=2.0, thickness_units="screen")
        self.frustums: list[viser.CameraFrustumHandle] = []
        self.set_rig(rig)
        self.nodes = {
            "gt": self._segments("/ego/ground_truth", 2.5),
            "pred": self._segments("/ego/predictions", 2.0),
            "compare": self._segments("/ego/compare", 2.0),
            "rays": self._segments("/ego/rays", 1.0),
            "paths": self._segments("/ego/query_paths", 1.5),
            "refs": self._points("/ego/reference_points", 0.18),
            "selected": self._points("/ego/selected_query", 0.7),
            "lidar": self._points("/ego/lidar", 0.06),
        }

    def _segments(self, name: str, thickness: float) -> viser.LineSegmentsHandle:
        return self.scene.add_line_segments(
            name, np.zeros((1, 2, 3)), np.zeros((1, 2, 3), np.uint8), thickness=thickness,
            thickness_units="screen", visible=False,
        )  # fmt: skip

    def _points(self, name: str, size: float) -> viser.PointCloudHandle:
        return self.scene.add_point_cloud(
            name, np.zeros((1, 3)), np.zeros((1, 3), np.uint8), point_size=size, point_shape="circle", visible=False
        )

    def set_rig(self, rig: Rig) -> None:
        """One frustum per camera of the rig, named like the physical tree: /ego/cameras/NAME."""
        for frustum in self.frustums:
            frustum.remove()
        self.frustums = []
        for camera in rig.cameras:
            wxyz, position, fov_y, aspect = camera_frustum_pose(camera)
            self.frustums.append(
                self.scene.add_camera_frustum(
                    f"/ego/cameras/{camera.name}", fov=fov_y, aspect=aspect, scale=FRUSTUM_SCALE,
                    color=FRUSTUM_COLOR, thickness=1.5, thickness_units="screen", format="jpeg",
                    jpeg_quality=JPEG_QUALITY, wxyz=wxyz, position=position,
                )
            )  # fmt: skip

    def set(self, name: str, data: np.ndarray, colors: np.ndarray, visible: bool) -> None:
        """Give layer ``name`` new points or segments and colours, or hide it when there are none."""
        node = self.nodes[name]
        if len(data):
            node.points, node.colors = data, colors
        node.visible = visible and len(data) > 0

    def show_frame(self, frame: Frame, images: list[np.ndarray], visible: Visible) -> None:
        """What depends on the frame alone and no drawing toggle of the model's: frustum images, lidar."""
        for frustum, image in zip(self.frustums, images):
            frustum.image = frustum_image(image) if visible.images else None
        points = frame.lidar() if visible.lidar else None
        if points is not None and len(points):
            self.set("lidar", points[:, :3], lidar_colors(points), True)
        else:
            self.nodes["lidar"].visible = False

    def show_result(self, frame: Frame, drawn: ResultDrawables | None, options: DrawOptions, visible: Visible) -> None:
        """Ground truth and the decoder's layers: predictions (and the compared variant's in
        green), reference points, rays, query paths (confident queries and the selected one) and
        the selected query."""
        self.set("gt", *ground_truth_segments(frame.boxes, frame.classes), visible.gt)
        if drawn is None:
            for name in ("pred", "compare", "rays", "paths", "refs", "selected"):
                self.nodes[name].visible = False
            return
        pred = drawn.pred
        self.set("pred", *ds.prediction_segments(pred["boxes"], pred["classes"], pred["scores"], 0.0), visible.pred)
        if drawn.compare is not None:
            other = drawn.compare["boxes"]
            self.set("compare", *ds.object_segments(other, np.tile(COMPARE_COLOR, (len(other), 1))), True)
        else:
            self.nodes["compare"].visible = False
        self.set("refs", drawn.refs, drawn.ref_colors, visible.refs)
        self.set("rays", drawn.rays, drawn.ray_colors, visible.rays)
        q = options.query
        selected = [q] if 0 <= q < len(drawn.refs) else []
        shown = pred["queries"] if visible.paths else np.zeros(0, np.int64)
        queries = np.unique(np.concatenate([shown, selected]).astype(np.int64))
        self.set("paths", *ds.query_paths(drawn.result.trace, queries, drawn.layer), True)
        if selected:
            self.set("selected", drawn.refs[q : q + 1], SELECTED_COLOR, True)
        else:
            self.nodes["selected"].visible = False
