"""What the inspector, the exporters and the evaluation need of a 3D detector, and the one place
that runs a detector on a frame.

Our decoder (:class:`model.detector.decoder.PriorDETR3D`) is one implementation; the single-camera
baseline and the predictions or traces read from files (:mod:`model.detector.results`) are
others, and :mod:`model.detector.kinds` opens those from their files. What a forward pass returns
besides its outputs, the :class:`~model.detector.trace.DecoderTrace`, is this interface's too
(:mod:`model.detector.trace`). Nothing outside ``model/detector`` needs more of a detector than
this protocol.
"""

from __future__ import annotations

from enum import Enum
from typing import Protocol

import numpy as np
import torch

from model.detector.trace import DecoderTrace
from model.errors import UserError
from model.priors.interface import PriorOutputs


class Need(Enum):
    """What a detector may read of a frame besides its cameras (:attr:`Detector.needs`)."""

    PRIORS = "the 2D priors of its images"
    LIDAR = "its lidar points"
    FRAME = "the frame itself (a detector read from a file looks its predictions up by frame)"


class Detector(Protocol):
    """A multi-camera 3D detector of the DETR3D family, seen from outside.

    ``variant``: the decoder variant it is (model/detector/variants.py: its checkpoint's config
    says, and the inspector checks it against the checkpoint's name), None for a detector that is
    no variant (one read from a file); ``num_layers``: decoder blocks whose outputs it reports;
    ``needs``: what it reads of a frame (:class:`Need`), which :func:`run_on_frame` passes and
    nothing more (an argument it does not need is None).

    ``forward_frame`` returns one dict per block with ``logits`` [Q, C] (sigmoid class logits),
    ``code`` [Q, 8] and ``boxes`` [Q, 7] (ego frame, metres, radians), and with ``trace`` a
    :class:`DecoderTrace` (``trace="full"`` adds sampling locations and weights).
    """

    @property
    def variant(self) -> str | None: ...

    @property
    def num_layers(self) -> int: ...

    @property
    def needs(self) -> frozenset[Need]: ...

    def forward_frame(
        self,
        priors: PriorOutputs | None,
        cameras: dict,
        lidar: torch.Tensor | None = None,
        trace: bool | str = False,
        frame=None,
    ) -> tuple[list[dict], DecoderTrace | None]: ...


def camera_tensors(rig) -> dict[str, torch.Tensor]:
    """``K``, ``T_ego_cam`` and ``T_cam_ego`` of a rig as float32 tensors ``[N_cam, ...]``: the
    ``cameras`` a detector's ``forward_frame`` takes."""
    K = torch.from_numpy(np.stack([c.K for c in rig.cameras])).float()
    T = torch.from_numpy(np.stack([c.T_ego_cam for c in rig.cameras])).float()
    return {"K": K, "T_ego_cam": T, "T_cam_ego": torch.linalg.inv(T)}


def run_on_frame(
    detector: Detector, frame, priors: PriorOutputs, trace: bool | str = False, cameras: dict | None = None
) -> tuple[list[dict], DecoderTrace | None]:
    """``detector`` on one frame of a log, without gradients: its cameras (``cameras``, or built
    from the frame's rig) and what it needs (:attr:`Detector.needs`) of ``priors``, the frame's
    lidar points and the frame. A log without lidar under a detector that needs it is a one-line
    error."""
    cameras = camera_tensors(frame.rig) if cameras is None else cameras
    needs = detector.needs
    lidar = None
    if Need.LIDAR in needs:
        points = frame.lidar()
        if points is None:
            raise UserError(f"{frame.log_dir}: this detector reads lidar points, and the log has none")
        lidar = torch.from_numpy(points)
    with torch.no_grad():
        return detector.forward_frame(
            priors if Need.PRIORS in needs else None, cameras, lidar, trace, frame if Need.FRAME in needs else None
        )
