"""The records of a log: its rig (cameras), its frames (ground truth, lazily read files) and the
log itself (model/data/reader.py builds them from a manifest, model/data/writer.py writes them)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from model.data.codecs import (
    DEPTH_SCALE,
    MANIFEST,
    LogFormatError,
    check_image_size,
    log_file,
    read_bytes,
    read_jpeg,
    read_lidar,
    read_png16,
)


@dataclass(frozen=True)
class Camera:
    """One camera of the rig. ``K`` [3, 3] in pixels, ``T_ego_cam`` [4, 4] camera to ego."""

    name: str
    K: np.ndarray
    width: int
    height: int
    T_ego_cam: np.ndarray


@dataclass(frozen=True)
class Rig:
    """The sensors of a log. ``T_ego_lidar`` [4, 4] is the lidar mount (None without lidar)."""

    cameras: tuple[Camera, ...]
    T_ego_lidar: np.ndarray | None = None

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def camera(self, name: str) -> Camera:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(name)

    def posed(self, T_world_ego: np.ndarray, poses: dict[str, CameraPose]) -> Rig:
        """The rig of one frame whose cameras fired at their own times: each camera of ``poses``
        gets the mount ``T_frame-ego_cam = inv(T_world_ego) @ pose.T_world_ego @ T_ego_cam``, the
        camera as seen from the frame's ego (the compensation a detector's per-camera
        ``lidar2img`` holds). Cameras without a pose, and a rig without poses, stay as mounted."""
        if not poses:
            return self
        T_ego_world = np.linalg.inv(T_world_ego)
        cameras = tuple(
            c if c.name not in poses else replace(c, T_ego_cam=T_ego_world @ poses[c.name].T_world_ego @ c.T_ego_cam)
            for c in self.cameras
        )
        return Rig(cameras, self.T_ego_lidar)


@dataclass(frozen=True)
class CameraPose:
    """Where the ego was when one camera fired: the camera's own ``timestamp`` (seconds, on the
    log's clock) and the ego pose ``T_world_ego`` [4, 4] at that time (log format version 2)."""

    timestamp: float
    T_world_ego: np.ndarray


@dataclass(frozen=True)
class Boxes2D:
    """2D boxes of the visible part of objects in one camera.

    ``xyxy`` [M, 4] pixels enclosing the visible pixels (pixel centres at integers, so a box over
    columns 3..5 spans 2.5..5.5); ``visible_fraction`` [M] visible pixels over the pixels of the
    unoccluded, untruncated object; ``pixels`` [M] visible pixel count.
    """

    track_ids: np.ndarray
    classes: np.ndarray
    xyxy: np.ndarray
    visible_fraction: np.ndarray
    pixels: np.ndarray

    @staticmethod
    def empty() -> Boxes2D:
        return Boxes2D(
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            np.zeros((0, 4)),
            np.zeros(0),
            np.zeros(0, np.int64),
        )

    def __len__(self) -> int:
        return len(self.track_ids)


@dataclass
class Frame:
    """One time step of a log. Images and dense ground truth are read from disk on first use.

    ``boxes`` [N, 7] ego-frame 3D boxes ``(x, y, z, l, w, h, yaw)``; ``classes`` [N] class ids;
    ``track_ids`` [N]; ``subtypes`` N names; ``visibility`` [N] best visible fraction over the
    cameras (NaN where unknown); ``lidar_points`` [N] lidar returns inside the box (-1 unknown).

    ``rig`` is this frame's rig: the log's mounts, each camera moved by its own pose where the
    frame has ``camera_poses`` (:meth:`Rig.posed`); every projection of the frame uses it.
    ``mount_rig`` is the log's rig as mounted.
    """

    log_dir: Path
    index: int
    timestamp: float
    T_world_ego: np.ndarray
    boxes: np.ndarray
    classes: np.ndarray
    track_ids: np.ndarray
    subtypes: tuple[str, ...]
    visibility: np.ndarray
    lidar_points: np.ndarray
    image_files: dict[str, str]
    lidar_file: str | None = None
    depth_files: dict[str, str] = field(default_factory=dict)
    instance_files: dict[str, str] = field(default_factory=dict)
    boxes_2d: dict[str, Boxes2D] = field(default_factory=dict)
    rig: Rig | None = None
    camera_poses: dict[str, CameraPose] = field(default_factory=dict)
    mount_rig: Rig | None = None

    def image(self, camera: str, reduce: int = 1) -> np.ndarray:
        """RGB image ``[H, W, 3]`` uint8 of one camera; with ``reduce`` 2, 4 or 8 decoded at that
        fraction of its size (``[ceil(H / reduce), ceil(W / reduce), 3]``, in the JPEG's DCT)."""
        path = log_file(self.log_dir, self.image_files[camera])
        img = read_jpeg(path, reduce)
        check_image_size(path, img, self.rig.camera(camera), reduce)
        return img

    def jpeg(self, camera: str) -> bytes:
        """The JPEG file of one camera as it is on disk (a regular file inside the log)."""
        return read_bytes(log_file(self.log_dir, self.image_files[camera]))

    def depth(self, camera: str) -> np.ndarray | None:
        """Camera z-depth ``[H, W]`` float32 metres, 0 where nothing was hit; None if not logged."""
        raw = self._png16(self.depth_files, camera)
        return None if raw is None else raw.astype(np.float32) / DEPTH_SCALE

    def instances(self, camera: str) -> np.ndarray | None:
        """Instance ids ``[H, W]`` int64 (track ids, 0 = no object); None if not logged."""
        raw = self._png16(self.instance_files, camera)
        return None if raw is None else raw.astype(np.int64)

    def _png16(self, files: dict[str, str], camera: str) -> np.ndarray | None:
        """The 16-bit map ``[H, W]`` uint16 of one camera named in ``files``; None if not logged."""
        name = files.get(camera)
        if name is None:
            return None
        path = log_file(self.log_dir, name)
        raw = read_png16(path)
        check_image_size(path, raw, self.rig.camera(camera))
        return raw

    def lidar(self) -> np.ndarray | None:
        """Lidar points ``[P, 4]`` float32 (x, y, z metres in the ego frame, intensity 0..1)."""
        if self.lidar_file is None:
            return None
        return read_lidar(log_file(self.log_dir, self.lidar_file))


@dataclass
class Log:
    """A validated log: its rig, its frames, and the source metadata of the manifest."""

    path: Path
    name: str
    rig: Rig
    frames: list[Frame]
    source: dict[str, Any]

    def __len__(self) -> int:
        return len(self.frames)

    def validate_files(self, progress=None) -> None:
        """Open every file the manifest names and check it decodes with the rig's size.

        ``progress`` optionally wraps the list of frames (e.g. ``tqdm``). An error names the file,
        the problem and the manifest field that names the file.
        """
        frames = progress(self.frames) if progress else self.frames
        for i, fr in enumerate(frames):
            for cam in self.rig.camera_names:
                _named_by(f"frames[{i}].images.{cam}", fr.image, cam)
                _named_by(f"frames[{i}].depth.{cam}", fr.depth, cam)
                _named_by(f"frames[{i}].instances.{cam}", fr.instances, cam)
            _named_by(f"frames[{i}].lidar", fr.lidar)


def _named_by(where: str, read, *args) -> None:
    """Call ``read(*args)``; add the manifest field ``where`` to a :class:`LogFormatError`."""
    try:
        read(*args)
    except LogFormatError as e:
        raise LogFormatError(f"{e} (named by {MANIFEST} {where})") from None
