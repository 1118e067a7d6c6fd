"""The inspector's 3D scene as viser nodes: one owner for a browser tab's scene and for the
server scene a ``.viser`` recording is made from, so both draw the same way. Arrays come from the
pure builders; this module only moves them into nodes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import viser

from inspector import decoder_scene as ds
from inspector.colours import COMPARE_COLOR, FRUSTUM_COLOR, SELECTED_COLOR
from inspector.frame_view import SCORE_BANDS, DrawOptions, ResultDrawables, band_edge, band_offset, shown_predictions
from inspector.scene import (
    Highlight,
    camera_frustum_pose,
    ego_segments,
    frustum_image,
    ground_truth_segments,
    lidar_colors,
    object_segments,
)
from model.data.log import Frame, Rig
from model.naming import safe_name

FRUSTUM_SCALE = 0.8  # viser normalises a frustum's volume to this size (about metres)
JPEG_QUALITY = 80
#: The layers drawn once per decoder block in a live tab (``SceneNodes(..., slots=N)``): a
#: change of the shown block then only switches which block's nodes are visible, which the viser
#: client applies in the frame the message arrives in; new geometry goes through a React commit
#: and shows one frame later, a frame that costs about 100 ms in a software-rendered browser
#: (docs/performance.md).
PER_BLOCK = ("pred", "refs", "paths", "selected")
#: A slot's block splits its predictions into score bands (``frame_view.SCORE_STEP`` wide, from
#: ``SCORE_BANDS`` steps below the threshold the slot was drawn at to as many above; "pred" holds
#: those above every band): a change of threshold within them is a switch of visibility.
BANDS = tuple(range(-SCORE_BANDS, SCORE_BANDS))
BAND_LAYERS = tuple(f"pred{band:+d}" for band in BANDS)
#: The layers a slot (one decoder result) holds once for all its blocks.
PER_SLOT = ("rays",)
#: Line thickness or point size of each layer (the single and the slots' nodes).
_SIZES = {"pred": 2.0, "refs": 0.18, "paths": 1.5, "selected": 0.7, "rays": 1.0}
_SIZES |= dict.fromkeys(BAND_LAYERS, _SIZES["pred"])


@dataclass
class _Slot:
    """One decoder result's nodes in a live tab's scene: ``nodes`` (the layers of
    :data:`PER_SLOT`) and per block the layers of :data:`PER_BLOCK` (``blocks``), which of them
    have something to show when shown (``slot_wanted``, ``wanted``), which blocks hold the
    slot's result (``drawn``; the others wait for :meth:`SceneNodes.fill_blocks`), and the score
    threshold its predictions' bands are drawn around (``drawn_at``, :data:`BAND_LAYERS`)."""

    root: str
    nodes: dict
    blocks: list = field(default_factory=list)
    slot_wanted: dict = field(default_factory=lambda: dict.fromkeys(PER_SLOT, False))
    wanted: list = field(default_factory=list)
    drawn: list = field(default_factory=list)
    drawn_at: float = 0.0


class SceneNodes:
    """Grid, ego, frustums and one node per drawing layer in ``scene`` (a tab's or the server's).

    With ``slots``, the scene keeps that many decoder results drawn at once (a live tab: the shown
    one and those one prior's checkbox away), each in a *slot* with the layers of :data:`PER_BLOCK`
    once per decoder block and those of :data:`PER_SLOT` once (:meth:`show_result` and
    :meth:`stage` with ``blocks``). Showing another block or another slot's result is then only a
    switch of visibility (:meth:`show_block`). Without (a recording), one node per layer.

    The viser client rejects empty buffers: every layer starts from a hidden placeholder and is
    hidden rather than emptied.
    """

    def __init__(self, scene: viser.SceneApi, rig: Rig, slots: int = 0):
        self.scene = scene
        self.slots = slots
        self._slots: list[_Slot] = []
        self._shown = (-1, -1)  # (slot, block) shown, -1: none
        self._min_score = 0.0  # the threshold the shown slot's score bands show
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
            "pred": self._segments("/ego/predictions", _SIZES["pred"]),
            "compare": self._segments("/ego/compare", 2.0),
            "rays": self._segments("/ego/rays", _SIZES["rays"]),
            "paths": self._segments("/ego/query_paths", _SIZES["paths"]),
            "refs": self._points("/ego/reference_points", _SIZES["refs"]),
            "selected": self._points("/ego/selected_query", _SIZES["selected"]),
            "lidar": self._points("/ego/lidar", 0.06),
            "highlight": self._segments("/ego/highlight", 5.0),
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
        """One frustum per camera of the rig, named like the physical tree: /ego/cameras/NAME (the
        camera's name made safe as one node name: a ``/`` in it never nests nodes)."""
        for frustum in self.frustums:
            frustum.remove()
        self.frustums = []
        names = [safe_name(n, "camera") for n in rig.camera_names]
        if len(set(names)) < len(names):  # two names alike once made safe: numbered
            names = [f"{k}-{n}" for k, n in enumerate(names)]
        for camera, name in zip(rig.cameras, names):
            wxyz, position, fov_y, aspect = camera_frustum_pose(camera)
            self.frustums.append(
                self.scene.add_camera_frustum(
                    f"/ego/cameras/{name}", fov=fov_y, aspect=aspect, scale=FRUSTUM_SCALE,
                    color=FRUSTUM_COLOR, thickness=1.5, thickness_units="screen", format="jpeg",
                    jpeg_quality=JPEG_QUALITY, wxyz=wxyz, position=position,
                )
            )  # fmt: skip

    def set(self, name: str, data: np.ndarray, colors: np.ndarray, visible: bool) -> None:
        """Give layer ``name`` new points or segments and colours, or hide it when there are none."""
        self._assign(self.nodes[name], data, colors, visible)

    @staticmethod
    def _assign(node, data: np.ndarray, colors: np.ndarray, visible: bool, shown: bool = True) -> bool:
        """New data into ``node``, visible if ``visible``, there is data and its block is
        ``shown``; returns whether it would be visible when shown."""
        if len(data):
            node.points, node.colors = data, colors
        wanted = visible and len(data) > 0
        node.visible = wanted and shown
        return wanted

    def shown(self, name: str):
        """The node that shows layer ``name`` now: the shown slot's node (of the shown block, for
        the layers of :data:`PER_BLOCK`) while slots are in use, else the layer's node."""
        slot, block = self._shown
        if 0 <= slot < len(self._slots):
            if name in PER_SLOT:
                return self._slots[slot].nodes[name]
            if name in PER_BLOCK and 0 <= block < len(self._slots[slot].blocks):
                return self._slots[slot].blocks[block][name]
        return self.nodes[name]

    def _slot(self, s: int, blocks: int) -> _Slot:
        """Slot ``s``, with nodes for at least ``blocks`` blocks (made on first use)."""
        if not 0 <= s < self.slots:
            raise ValueError(f"slot: expected 0 to {self.slots - 1}, got {s}")
        while len(self._slots) <= s:
            root = f"/ego/results/{len(self._slots) + 1}"
            self._slots.append(_Slot(root, {"rays": self._segments(f"{root}/rays", _SIZES["rays"])}))
        slot = self._slots[s]
        while len(slot.blocks) < blocks:
            b = f"{slot.root}/blocks/{len(slot.blocks) + 1}"
            slot.blocks.append(
                {
                    "pred": self._segments(f"{b}/predictions", _SIZES["pred"]),
                    "refs": self._points(f"{b}/reference_points", _SIZES["refs"]),
                    "paths": self._segments(f"{b}/query_paths", _SIZES["paths"]),
                    "selected": self._points(f"{b}/selected_query", _SIZES["selected"]),
                }
                # Beside the predictions' node, not under it: a hidden parent hides its children.
                | {name: self._segments(f"{b}/{name}", _SIZES[name]) for name in BAND_LAYERS}
            )
            slot.wanted.append(dict.fromkeys(PER_BLOCK + BAND_LAYERS, False))
            slot.drawn.append(False)
        return slot

    def missing_blocks(self, s: int, blocks: int) -> list[int]:
        """The blocks of the first ``blocks`` that slot ``s`` does not hold its result's layers for
        (left out by :meth:`stage` or :meth:`show_result`, not yet filled)."""
        held = self._slots[s].drawn if 0 <= s < len(self._slots) else []
        return [k for k in range(blocks) if k >= len(held) or not held[k]]

    def show_block(self, layer: int, slot: int | None = None, min_score: float | None = None) -> None:
        """Show block ``layer`` of ``slot`` (default: the shown slot), drawn before by
        :meth:`show_result` or :meth:`stage`, with its predictions at or above ``min_score``
        (default: the threshold shown before), which :meth:`shows_threshold` must allow: only
        visibilities change. ``layer`` -1: no block."""
        slot = self._shown[0] if slot is None else slot
        self._min_score = self._min_score if min_score is None else min_score
        for s, held in enumerate(self._slots):
            offset = band_offset(held.drawn_at, self._min_score)
            below = {name for name, band in zip(BAND_LAYERS, BANDS) if offset is None or band < offset}
            for name, node in held.nodes.items():
                node.visible = s == slot and held.slot_wanted[name]
            for k, nodes in enumerate(held.blocks):
                for name, node in nodes.items():
                    node.visible = s == slot and k == layer and held.wanted[k][name] and name not in below
        self._shown = (slot, layer)

    def shows_threshold(self, slot: int, min_score: float) -> bool:
        """Whether the score bands of ``slot`` show its predictions at or above ``min_score``
        exactly (:func:`frame_view.band_offset`)."""
        return 0 <= slot < len(self._slots) and band_offset(self._slots[slot].drawn_at, min_score) is not None

    def show_frame(self, frame: Frame, images: list[np.ndarray], options: DrawOptions) -> None:
        """What depends on the frame alone and no drawing toggle of the model's: frustum images
        (``images``: the camera images, or their :func:`frustum_image` pictures), the frustums'
        poses where the frame's cameras fire at their own times, lidar."""
        for frustum, image in zip(self.frustums, images):
            frustum.image = frustum_image(image) if options.images else None
        if frame.camera_poses:
            for frustum, camera in zip(self.frustums, frame.rig.cameras):
                wxyz, position, _, _ = camera_frustum_pose(camera)
                frustum.wxyz, frustum.position = wxyz, position
        points = frame.lidar() if options.lidar else None
        if points is not None and len(points):
            self.set("lidar", points[:, :3], lidar_colors(points), True)
        else:
            self.nodes["lidar"].visible = False

    def show_highlight(self, highlight: Highlight | None) -> None:
        """The boxes of a Failures-tab pick, thick, in the highlight colours; hidden for None."""
        if highlight is None:
            self.nodes["highlight"].visible = False
        else:
            self.set("highlight", *object_segments(highlight.array(), highlight.colors()), True)

    def show_result(
        self,
        frame: Frame,
        drawn: ResultDrawables | None,
        options: DrawOptions,
        blocks: list[ResultDrawables] | None = None,
        slot: int = 0,
    ) -> None:
        """Ground truth and the decoder's layers: predictions (and the compared variant's in
        green), reference points, rays, query paths (confident queries and the selected one) and
        the selected query. ``blocks``: the drawables of every block (``blocks[drawn.layer]`` is
        shown; a None one is left for :meth:`fill_blocks`), drawn into ``slot`` and shown; None
        draws the shown block alone, in the single nodes."""
        self._show_shared(frame, drawn, options)
        if drawn is None:
            for name in ("pred", "compare", "rays", "paths", "refs", "selected"):
                self.nodes[name].visible = False
            self.show_block(-1, slot=-1)
            return
        if blocks is None:
            self.set("rays", drawn.rays, drawn.ray_colors, options.rays)
            self._show_block_layers(self.nodes, drawn, options, True)
            self.show_block(-1, slot=-1)
            return
        for name in PER_BLOCK + PER_SLOT:
            self.nodes[name].visible = False
        self._draw_slot(slot, drawn, options, blocks, shown=True)
        self.show_block(drawn.layer, slot, drawn.min_score)

    def show_staged(self, frame: Frame, drawn: ResultDrawables, options: DrawOptions, slot: int) -> None:
        """Show ``slot``, which holds ``drawn``'s result already (:meth:`stage`, or an earlier
        :meth:`show_result`), at block ``drawn.layer`` and threshold ``drawn.min_score`` (within
        its score bands), with the ground truth and the compared predictions of ``frame``: what
        changes is visibility, and any of those two that differ."""
        if not self.shows_threshold(slot, drawn.min_score):
            raise ValueError(f"min_score: {drawn.min_score} is outside the score bands of slot {slot}")
        self._show_shared(frame, drawn, options)
        self.show_block(drawn.layer, slot, drawn.min_score)

    def _show_shared(self, frame: Frame, drawn: ResultDrawables | None, options: DrawOptions) -> None:
        """The layers every slot shares: the ground truth, and the compared variant's predictions."""
        self.set("gt", *ground_truth_segments(frame.boxes, frame.classes), options.gt)
        if drawn is not None and drawn.compare is not None:
            other = drawn.compare["boxes"]
            self.set("compare", *ds.object_segments(other, np.tile(COMPARE_COLOR, (len(other), 1))), True)
        else:
            self.nodes["compare"].visible = False

    def stage(self, slot: int, drawn: ResultDrawables, options: DrawOptions, blocks: list[ResultDrawables]) -> None:
        """Draw a result into ``slot`` hidden, the blocks of it that ``blocks`` holds (None: left
        for :meth:`fill_blocks`), for a later :meth:`show_block` to show by a switch of
        visibility; the shown slot cannot be staged."""
        if slot == self._shown[0]:
            raise ValueError(f"slot: {slot} is shown; stage into another")
        self._draw_slot(slot, drawn, options, blocks, shown=False)

    def _draw_slot(
        self,
        s: int,
        drawn: ResultDrawables,
        options: DrawOptions,
        blocks: list[ResultDrawables],
        shown: bool,
    ) -> None:
        """``drawn``'s rays and every block's layers into slot ``s``, visible if ``shown`` (the
        block ``drawn.layer`` of it). A block that is None is left out, hidden, for
        :meth:`fill_blocks` to draw."""
        slot = self._slot(s, len(blocks))
        slot.drawn_at = options.min_score
        rays = slot.nodes["rays"]
        slot.slot_wanted["rays"] = self._assign(rays, drawn.rays, drawn.ray_colors, options.rays, shown)
        for k in range(len(slot.blocks)):
            block = blocks[k] if k < len(blocks) else None
            slot.drawn[k] = block is not None
            if block is None:
                slot.wanted[k] = dict.fromkeys(PER_BLOCK, False)
                for node in slot.blocks[k].values():
                    node.visible = False
            else:
                on = shown and k == drawn.layer
                slot.wanted[k] = self._show_block_layers(slot.blocks[k], block, options, on, slot.drawn_at)

    def fill_blocks(self, s: int, blocks: dict[int, ResultDrawables], options: DrawOptions) -> None:
        """Draw the blocks ``blocks`` (block -> drawables) that :meth:`show_result` left out of slot
        ``s``, hidden: a redraw sends the shown block first and the others after it."""
        slot = self._slot(s, max(blocks, default=-1) + 1)
        for k, block in blocks.items():
            slot.wanted[k] = self._show_block_layers(slot.blocks[k], block, options, False, slot.drawn_at)
            slot.drawn[k] = True

    def reband(self, s: int, blocks: dict[int, ResultDrawables], options: DrawOptions) -> None:
        """Draw the score bands of slot ``s`` again around ``options.min_score``, for the blocks
        ``blocks`` (block -> drawables; the slot's other blocks are left for :meth:`fill_blocks`);
        the other layers stay as they are. What the slot shows does not change, if it is shown:
        the predictions at or above the threshold shown. Its nodes' contents move between bands."""
        slot = self._slots[s]
        slot.drawn_at = options.min_score
        shown = s == self._shown[0]
        for k, nodes in enumerate(slot.blocks):
            if k in blocks:
                on = shown and k == self._shown[1] and self._min_score == options.min_score
                slot.wanted[k] |= self._pred_bands(nodes, blocks[k], options, slot.drawn_at, on)
            else:
                slot.drawn[k], slot.wanted[k] = False, dict.fromkeys(slot.wanted[k], False)
                for node in nodes.values():
                    node.visible = False
        if shown:
            self.show_block(self._shown[1], s)

    def _pred_bands(
        self, nodes: dict, drawn: ResultDrawables, options: DrawOptions, drawn_at: float, shown: bool
    ) -> dict[str, bool]:
        """A block's predictions into its score bands around ``drawn_at`` and the node above them
        (visible when ``shown``: those at or above ``drawn_at``); which of them have any."""
        near = dataclasses.replace(options, layer=drawn.layer, min_score=band_edge(drawn_at, BANDS[0]))
        banded = shown_predictions(drawn.result, near)
        scores = banded["scores"]
        wanted = {}
        for name, low, high in zip(
            ("pred",) + BAND_LAYERS, (SCORE_BANDS,) + BANDS, (None,) + tuple(b + 1 for b in BANDS)
        ):
            keep = scores >= band_edge(drawn_at, low)
            if high is not None:
                keep &= scores < band_edge(drawn_at, high)
            segments = ds.prediction_segments(banded["boxes"][keep], banded["classes"][keep], scores[keep], 0.0)
            wanted[name] = self._assign(nodes[name], *segments, options.pred, shown and low >= 0)
        return wanted

    def _show_block_layers(
        self,
        nodes: dict,
        drawn: ResultDrawables,
        options: DrawOptions,
        shown: bool,
        drawn_at: float | None = None,
    ) -> dict[str, bool]:
        """One block's predictions, reference points, query paths and selected query into
        ``nodes`` (visible when ``shown``); returns which of them have something to show. With
        ``drawn_at`` (a slot's block), the predictions go into score bands around that threshold
        (:data:`BAND_LAYERS`; when ``shown``, those at or above it: ``drawn_at`` is the shown threshold
        then)."""
        pred = drawn.pred
        if drawn_at is None:
            segments = ds.prediction_segments(pred["boxes"], pred["classes"], pred["scores"], 0.0)
            wanted = {"pred": self._assign(nodes["pred"], *segments, options.pred, shown)}
        else:
            wanted = self._pred_bands(nodes, drawn, options, drawn_at, shown)
        wanted["refs"] = self._assign(nodes["refs"], drawn.refs, drawn.ref_colors, options.refs, shown)
        q = options.query
        selected = [q] if 0 <= q < len(drawn.refs) else []
        chosen = pred["queries"] if options.paths else np.zeros(0, np.int64)
        queries = np.unique(np.concatenate([chosen, selected]).astype(np.int64))
        paths = ds.query_paths(drawn.result.trace, queries, drawn.layer)
        wanted["paths"] = self._assign(nodes["paths"], *paths, True, shown)
        if selected:
            wanted["selected"] = self._assign(nodes["selected"], drawn.refs[q : q + 1], SELECTED_COLOR, True, shown)
        else:
            nodes["selected"].visible = wanted["selected"] = False
        return wanted
