"""Writing a log atomically: :class:`LogWriter` stages the files and the manifest and moves the
finished log into place in one rename."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from model.atomic import atomic_write_text, replace_directory, scratch_folder
from model.data.codecs import DEPTH_SCALE, FORMAT_NAME, FORMAT_VERSION, MANIFEST, encode_jpeg, encode_npy, encode_png16
from model.data.records import CameraPose, Rig
from model.naming import unique_names


def _num(x: float, digits: int = 6) -> float:
    return round(float(x), digits)


def _mat(m: np.ndarray) -> list:
    return [[_num(v, 9) for v in row] for row in np.asarray(m)]


class LogWriter:
    """Write a log into a staging folder; :meth:`close` moves it into place in one rename.

    Until ``close`` succeeds, nothing at ``path`` changes: an interrupted write leaves the old log
    (if any) untouched.
    """

    def __init__(self, path: str | Path, rig: Rig, name: str, source: dict | None = None, jpeg_quality: int = 90):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rig = rig
        self.name = name
        self.source = source or {}
        self.jpeg_quality = jpeg_quality
        # Each camera's folder: its name (data) made safe, one folder a camera.
        self.folders = dict(zip(rig.camera_names, unique_names(list(rig.camera_names), "rig camera names", "camera")))
        self.staging = scratch_folder(self.path)
        self.frames: list[dict] = []

    def _write(self, rel: str, data: bytes) -> str:
        out = self.staging / rel
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(data)
        return rel

    def add_frame(
        self,
        index: int,
        timestamp: float,
        T_world_ego: np.ndarray,
        boxes: list[dict],
        images: dict[str, np.ndarray] | None,
        lidar: np.ndarray | None = None,
        depth: dict[str, np.ndarray] | None = None,
        instances: dict[str, np.ndarray] | None = None,
        boxes_2d: dict[str, list[dict]] | None = None,
        jpegs: dict[str, bytes] | None = None,
        camera_poses: dict[str, CameraPose] | None = None,
    ) -> None:
        """Add one frame. ``boxes`` are dicts as in the manifest (track_id, class, center, size,
        yaw, ...); ``images`` RGB uint8 per camera, encoded here, or ``jpegs`` the JPEG files
        themselves (copied as they are); ``lidar`` [P, 3|4] ego frame; ``depth`` z-depth metres per
        camera; ``instances`` track ids per camera; ``boxes_2d`` manifest dicts; ``camera_poses`` each
        camera's own time and ego pose (real rigs; the log is then written as version 2)."""
        stem = f"{index:06d}"
        folder = self.folders

        def jpeg(cam: str) -> bytes:
            return jpegs[cam] if jpegs is not None else encode_jpeg(images[cam], self.jpeg_quality)

        rec: dict[str, Any] = {
            "index": int(index),
            "timestamp": _num(timestamp),
            "T_world_ego": _mat(T_world_ego),
            "images": {c: self._write(f"images/{folder[c]}/{stem}.jpg", jpeg(c)) for c in self.rig.camera_names},
        }
        if lidar is not None:
            buf = encode_npy(np.asarray(lidar))
            rec["lidar"] = self._write(f"lidar/{stem}.npy", buf)
        if depth:
            rec["depth"] = {
                cam: self._write(
                    f"depth/{folder[cam]}/{stem}.png",
                    encode_png16(np.clip(np.round(d * DEPTH_SCALE), 0, 65535)),
                )
                for cam, d in depth.items()
            }
        if instances:
            rec["instances"] = {
                c: self._write(f"instances/{folder[c]}/{stem}.png", encode_png16(ids)) for c, ids in instances.items()
            }
        if camera_poses:
            rec["camera_poses"] = {
                c: {"timestamp": _num(p.timestamp), "T_world_ego": _mat(p.T_world_ego)} for c, p in camera_poses.items()
            }
        rec["boxes"] = boxes
        if boxes_2d is not None:
            rec["boxes_2d"] = boxes_2d
        self.frames.append(rec)

    def manifest(self) -> dict:
        cams = [
            {
                "name": c.name,
                "width": int(c.width),
                "height": int(c.height),
                "K": _mat(c.K),
                "T_ego_cam": _mat(c.T_ego_cam),
            }
            for c in self.rig.cameras
        ]
        rig: dict[str, Any] = {"cameras": cams}
        if self.rig.T_ego_lidar is not None:
            rig["T_ego_lidar"] = _mat(self.rig.T_ego_lidar)
        return {
            "format": FORMAT_NAME,
            # Version 1 where no frame needs version 2's camera poses: older readers keep reading it.
            "version": FORMAT_VERSION if any("camera_poses" in fr for fr in self.frames) else 1,
            "name": self.name,
            "source": self.source,
            "depth_scale": DEPTH_SCALE,
            "rig": rig,
            "frames": self.frames,
        }

    def close(self) -> Path:
        """Write the manifest, check it as :func:`read_log` does (a writer fed bad values, such as
        an import of a broken dataset, fails here in the reader's one line and leaves the old log
        in place) and move the finished log to ``path`` (replacing an old one)."""
        from model.data.reader import read_log

        try:
            atomic_write_text(self.staging / MANIFEST, json.dumps(self.manifest(), separators=(",", ":")) + "\n")
            read_log(self.staging)
            replace_directory(self.staging, self.path)
        except BaseException:
            self.abort()
            raise
        return self.path

    def abort(self) -> None:
        shutil.rmtree(self.staging, ignore_errors=True)

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
