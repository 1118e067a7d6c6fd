"""Logs (format, reader, writer) and the synthetic world that generates them."""

from model.data.log import Boxes2D, Camera, Frame, Log, LogFormatError, LogWriter, Rig, read_log

__all__ = ["Boxes2D", "Camera", "Frame", "Log", "LogFormatError", "LogWriter", "Rig", "read_log"]
