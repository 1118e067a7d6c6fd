"""The priorlens log format, versions 1 and 2: its public names in one place. The format is split by
concept: the file codecs and constants (``codecs``), the records (``records``), the validating
reader (``reader``) and the atomic writer (``writer``).

A log is a directory::

    LOG/manifest.json                  rig, frames, ground truth (docs/log-format.md)
    LOG/images/<camera>/<index>.jpg    one JPEG per camera and frame
    LOG/lidar/<index>.npy              optional lidar points, ego frame
    LOG/depth/<camera>/<index>.png     optional camera z-depth, uint16, metres * depth_scale
    LOG/instances/<camera>/<index>.png optional instance ids (track ids), uint16, 0 = no object

The manifest names every file by its path relative to the log, so importers may lay files out
differently. Every problem found is raised as :class:`LogFormatError` whose message is one line
naming the file and the field.
"""

from __future__ import annotations

from model.data.codecs import (
    DEPTH_SCALE,
    FORMAT_NAME,
    FORMAT_VERSION,
    MANIFEST,
    LogFormatError,
    encode_jpeg,
    encode_png16,
    read_jpeg,
    read_lidar,
    read_png16,
)
from model.data.reader import find_logs, open_logs, read_log
from model.data.records import Boxes2D, Camera, CameraPose, Frame, Log, Rig
from model.data.writer import LogWriter

__all__ = [
    "DEPTH_SCALE",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MANIFEST",
    "Boxes2D",
    "Camera",
    "CameraPose",
    "Frame",
    "Log",
    "LogFormatError",
    "LogWriter",
    "Rig",
    "encode_jpeg",
    "encode_png16",
    "find_logs",
    "open_logs",
    "read_jpeg",
    "read_lidar",
    "read_png16",
    "read_log",
]
