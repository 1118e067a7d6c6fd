"""Record a decoder trace from any torch DETR3D-family module through forward hooks alone, for the
trace file the inspector opens (model/detector/trace_file.py, docs/trace-format.md).

A DETR3D-family decoder keeps what the inspector shows in a few places: each decoder layer reads
its reference points (an input of its cross-attention), the cross-attention predicts attention
weights (the output of a linear layer), and the head returns every layer's class scores and boxes.
A :class:`HookSet` names those modules and says how to read them; :class:`TraceCapture` hooks them
for one forward pass and turns what it saw into :class:`FrameTrace`s, one per batch element. The
sampling locations are recomputed from the references and the cameras' projection matrices, as
DETR3D's own ``feature_sampling`` computes them.

Nothing here knows our decoder: docs/trace-format.md gives the hook sets of DETR3D's mmdet3d code
and of ours, and the tests record our decoder with them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from model.detector.trace_file import FrameTrace

#: Points closer than this to a camera's image plane (metres) are not in its view.
MIN_DEPTH = 0.1


@dataclass
class HookSet:
    """Where a decoder keeps its per-layer state, and how to read it.

    - ``layers``: per decoder layer, the name of the module whose forward *input* holds the
      reference points it samples at (e.g. its cross-attention);
    - ``reference(args, kwargs)``: those points from that module's inputs, ``[B, Q, 3]`` metres
      in the trace's frame (undo any normalisation to ``pc_range`` here);
    - ``head``: the module whose forward *output* holds every layer's predictions (``""``: the
      hooked module itself);
    - ``outputs(output)``: ``(scores [L, B, Q, C] in [0, 1], boxes [L, B, Q, 7])``, boxes in the
      box order the trace file states, or a third item ``valid [B, Q]`` for padded query slots;
    - ``weights``: optionally, per layer, the module whose forward output holds the attention
      weights, and ``weights_of(output)`` turning that output into ``[B, Q, N_cam, K]``;
    - ``mask_weights``: zero the weights where the reference point is outside a camera's view
      (DETR3D's mask; leave it on when the hooked output is taken before that mask).
    """

    layers: list[str]
    reference: Callable[[tuple, dict], torch.Tensor]
    head: str
    outputs: Callable[[Any], tuple]
    weights: list[str] | None = None
    weights_of: Callable[[Any], torch.Tensor] | None = None
    mask_weights: bool = True


@dataclass
class Cameras:
    """One frame's cameras, in the order of the trace file's ``cameras``: ``projection``
    [N_cam, 3 or 4, 4] from the trace's frame to original-image pixels (DETR3D's ``lidar2img``
    before any resize or crop of the network's input: ``K @ T_cam_trace``), and ``sizes``
    [N_cam, 2] (width, height) in pixels."""

    projection: np.ndarray
    sizes: np.ndarray


class TraceCapture:
    """Hooks ``module`` as ``hooks`` says for the forward passes inside a ``with`` block; then
    :meth:`frames` gives the last pass's traces. A name that is not a submodule is a ValueError."""

    def __init__(self, module: nn.Module, hooks: HookSet):
        self.module, self.hooks = module, hooks
        if hooks.weights is not None and (len(hooks.weights) != len(hooks.layers) or hooks.weights_of is None):
            raise ValueError("HookSet.weights: expected one module per layer, and weights_of")
        self._modules = {name: self._find(name) for name in [*hooks.layers, hooks.head, *(hooks.weights or [])]}
        self._handles: list = []
        self._references: dict[int, torch.Tensor] = {}
        self._weights: dict[int, torch.Tensor] = {}
        self._head: Any = None

    def _find(self, name: str) -> nn.Module:
        try:
            return self.module.get_submodule(name)
        except AttributeError:
            raise ValueError(f"HookSet: {name!r} is not a submodule of {type(self.module).__name__}") from None

    def __enter__(self) -> TraceCapture:
        h = self.hooks
        for i, name in enumerate(h.layers):
            self._handles.append(self._modules[name].register_forward_pre_hook(self._on_layer(i), with_kwargs=True))
        for i, name in enumerate(h.weights or []):
            self._handles.append(self._modules[name].register_forward_hook(self._on_weights(i)))
        self._handles.append(self._modules[h.head].register_forward_hook(self._on_head))
        return self

    def __exit__(self, *exc) -> None:
        for handle in self._handles:
            handle.remove()
        self._handles.clear()

    def _on_layer(self, i: int):
        def hook(_module, args, kwargs):
            if i == 0:  # a new pass starts at the first layer
                self._references.clear()
                self._weights.clear()
                self._head = None
            self._references[i] = self.hooks.reference(args, kwargs).detach().float().cpu().clone()

        return hook

    def _on_weights(self, i: int):
        def hook(_module, _args, output):
            self._weights[i] = self.hooks.weights_of(output).detach().float().cpu()

        return hook

    def _on_head(self, _module, _args, output) -> None:
        self._head = output

    def frames(self, cameras: list[Cameras]) -> list[FrameTrace]:
        """The traces of the last forward pass, one per batch element (``cameras``: that
        element's cameras)."""
        if self._head is None or not self._references:
            raise RuntimeError("TraceCapture: no complete forward pass was seen inside the with block")
        got = self.hooks.outputs(self._head)
        scores, boxes = (t.detach().float().cpu() for t in got[:2])  # (l, b, q, c), (l, b, q, 7)
        valid_q = got[2].detach().cpu().bool() if len(got) > 2 else torch.ones(scores.shape[1:3], dtype=torch.bool)
        n_layers = len(self.hooks.layers)
        if len(self._references) != n_layers or scores.shape[0] != n_layers:
            raise RuntimeError(
                f"TraceCapture: {len(self._references)} layers' references and {scores.shape[0]} layers' outputs "
                f"for {n_layers} hooked layers"
            )
        if len(cameras) != scores.shape[1]:
            raise ValueError(f"TraceCapture.frames: {len(cameras)} camera sets for a batch of {scores.shape[1]}")
        references = torch.stack([self._references[i] for i in range(n_layers)])  # (l, b, q, 3)
        out = []
        for b, cams in enumerate(cameras):
            keep = valid_q[b]
            ref = references[:, b, keep].numpy()  # (l, q, 3)
            uv, valid = project(ref, cams)  # (l, n, q, 2), (l, n, q)
            trace = FrameTrace(
                reference=ref, boxes=boxes[:, b, keep].numpy(), scores=scores[:, b, keep].numpy(), uv=uv, valid=valid
            )
            if self.hooks.weights is not None:
                if len(self._weights) != n_layers:
                    raise RuntimeError(f"TraceCapture: weights of {len(self._weights)} of {n_layers} layers seen")
                w = torch.stack([self._weights[i][b, keep] for i in range(n_layers)]).numpy()  # (l, q, n, k)
                if w.shape[2] < uv.shape[1]:
                    raise ValueError(f"TraceCapture: weights of {w.shape[2]} cameras for {uv.shape[1]} cameras")
                w = w[:, :, : uv.shape[1]]  # a decoder built for more cameras than the frame has
                if self.hooks.mask_weights:
                    w = w * valid.transpose(0, 2, 1)[..., None]
                trace.weights = w
            out.append(trace)
        return out


def project(points: np.ndarray, cameras: Cameras) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``[..., N_cam, Q, 2]`` of points ``[..., Q, 3]`` in every camera, and whether each
    is in front of it and inside its image ``[..., N_cam, Q]``."""
    P = np.asarray(cameras.projection, np.float64)[:, :3, :]  # (n, 3, 4)
    homo = np.concatenate([points, np.ones((*points.shape[:-1], 1))], axis=-1)  # (..., q, 4)
    uvw = np.einsum("nij,...qj->...nqi", P, homo)  # (..., n, q, 3)
    depth = uvw[..., 2]
    uv = uvw[..., :2] / np.maximum(depth, MIN_DEPTH)[..., None]
    w, h = np.asarray(cameras.sizes, np.float64).T[:, :, None]  # (n, 1) each
    u, v = uv[..., 0], uv[..., 1]
    valid = (depth > MIN_DEPTH) & (u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5)
    return uv.astype(np.float32), valid
