"""What the inspector, the exporters and the evaluation need of a 3D detector, and the one place
that runs a detector on a frame.

Our decoder (:class:`model.detector.decoder.PriorDETR3D`) is one implementation; predictions or
traces read from files are others. Nothing outside ``model/detector`` needs more of a detector
than this protocol.
"""

from __future__ import annotations

from typing import Protocol

import torch

from model.detector.decoder import DecoderTrace, camera_tensors
from model.errors import UserError
from model.priors.interface import PriorOutputs


class Detector(Protocol):
    """A multi-camera 3D detector of the DETR3D family, seen from outside.

    ``num_layers``: decoder blocks whose outputs it reports; ``needs_lidar``: whether it reads the
    frame's lidar points. ``forward_frame`` returns one dict per block with ``logits`` [Q, C]
    (sigmoid class logits), ``code`` [Q, 8] and ``boxes`` [Q, 7] (ego frame, metres, radians), and
    with ``trace`` a :class:`DecoderTrace` (``trace="full"`` adds sampling locations and weights).
    """

    @property
    def num_layers(self) -> int: ...

    @property
    def needs_lidar(self) -> bool: ...

    def forward_frame(
        self, priors: PriorOutputs, cameras: dict, lidar: torch.Tensor | None = None, trace: bool | str = False
    ) -> tuple[list[dict], DecoderTrace | None]: ...


def run_on_frame(
    detector: Detector, frame, priors: PriorOutputs, trace: bool | str = False, cameras: dict | None = None
) -> tuple[list[dict], DecoderTrace | None]:
    """``detector`` on one frame of a log, without gradients: its cameras (``cameras``, or built
    from the frame's rig) and, when the detector reads lidar, the frame's lidar points. A log
    without lidar under a detector that needs it is a one-line error."""
    cameras = camera_tensors(frame.rig) if cameras is None else cameras
    lidar = None
    if detector.needs_lidar:
        points = frame.lidar()
        if points is None:
            raise UserError(f"{frame.log_dir}: this detector reads lidar points, and the log has none")
        lidar = torch.from_numpy(points)
    with torch.no_grad():
        if getattr(detector, "reads_frame", False):  # predictions read per frame from a file
            return detector.forward_frame(priors, cameras, lidar, trace, frame=frame)
        return detector.forward_frame(priors, cameras, lidar, trace)
