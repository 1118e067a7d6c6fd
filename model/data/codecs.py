"""The files of a log, version 1: the format's constants, its one error type, and the codecs of
its images, depth and instance maps and lidar points. Every decoding problem is a
:class:`LogFormatError` whose message is one line naming the file."""

from __future__ import annotations

import functools
import io
import os
import sys
import tempfile
import threading
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from model.errors import UserError
from model.files import MAX_FILE_BYTES, read_regular

if TYPE_CHECKING:
    from model.data.records import Camera

FORMAT_NAME = "priorlens-log"
#: The newest version, and every version this priorlens reads. Version 2 adds each camera's own
#: time and ego pose to a frame (``camera_poses``); a writer writes 1 where a log has none.
FORMAT_VERSION = 2
FORMAT_VERSIONS = (1, 2)
MANIFEST = "manifest.json"
#: uint16 depth PNGs store ``round(z * DEPTH_SCALE)``: 1/256 m steps, up to 255.99 m.
DEPTH_SCALE = 256.0


#: Most points one lidar sweep may hold (a 128-beam sweep has about 2.6 million).
MAX_LIDAR_POINTS = 10_000_000


class LogFormatError(UserError, ValueError):
    """A log that does not follow the format; the message is one line naming file and field."""


def log_file(log_dir: Path, name: str) -> Path:
    """The file ``name`` of the log in ``log_dir``, refused unless it resolves to a regular file
    inside the log folder: a symlink to a FIFO (which would hang a read), a device (which would
    never end) or a file elsewhere is an error."""
    path = log_dir / name
    try:
        real = path.resolve(strict=True)
        root = log_dir.resolve(strict=True)
    except FileNotFoundError:
        raise LogFormatError(f"{path}: file is missing") from None
    except (OSError, RuntimeError, ValueError) as e:
        raise LogFormatError(f"{path}: cannot be resolved ({e})") from None
    if root not in real.parents:
        raise LogFormatError(f"{path}: resolves to {real}, outside the log folder")
    if not real.is_file():
        raise LogFormatError(f"{path}: not a regular file")
    return path


def read_bytes(path: Path, max_bytes: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of a regular file, at most ``max_bytes`` of them (more is an error):
    :func:`model.files.read_regular` with this format's error."""
    return read_regular(path, max_bytes, LogFormatError)


#: What libjpeg and libpng print when they decode damaged data anyway (C code writes these to
#: file descriptor 2, past Python).
_DAMAGE_PREFIXES = ("Corrupt JPEG", "Premature end", "Bogus", "Invalid", "Unsupported marker", "libpng")
_DECODE_LOCK = threading.Lock()


@functools.cache
def _capture_file():
    """The scratch file that file descriptor 2 points at during a decode (one, kept open)."""
    return tempfile.TemporaryFile()  # noqa: SIM115


def _imdecode(path: Path, data: bytes, flags: int, what: str) -> np.ndarray:
    """``cv2.imdecode`` with the C libraries' messages caught instead of printed: a decoder that
    reports damage is an error, so a corrupt image is refused rather than shown half grey."""
    with _DECODE_LOCK:
        capture = _capture_file()
        capture.seek(0)
        capture.truncate()
        sys.stderr.flush()
        saved = os.dup(2)
        try:
            os.dup2(capture.fileno(), 2)
            img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        capture.seek(0)
        said = capture.read().decode("utf-8", "replace")
    lines = [line.strip() for line in said.splitlines() if line.strip()]
    damage = [line for line in lines if line.startswith(_DAMAGE_PREFIXES)]
    # OpenCV's own log lines ("[ WARN:0@...] global grfmt_png.cpp ...") are the decode's too.
    others = [line for line in lines if line not in damage and not line.startswith(("[ WARN", "[ERROR", "[ INFO"))]
    if others:  # another thread's output that fell into the window: pass it on
        os.write(2, ("\n".join(others) + "\n").encode())
    if damage:
        shown = "".join(c if c.isprintable() else "?" for c in damage[0])[:100]
        raise LogFormatError(f"{path}: {what} is damaged (the decoder says: {shown})")
    if img is None:
        raise LogFormatError(f"{path}: {what} does not decode")
    return img


#: JPEG decoding at 1/2, 1/4 and 1/8 of the size, in the DCT (several times faster than decoding
#: whole and scaling down): a 1600x900 camera decodes at 400x225 in a third of the time.
REDUCED = {
    1: cv2.IMREAD_COLOR,
    2: cv2.IMREAD_REDUCED_COLOR_2,
    4: cv2.IMREAD_REDUCED_COLOR_4,
    8: cv2.IMREAD_REDUCED_COLOR_8,
}


def read_jpeg(path: Path, reduce: int = 1) -> np.ndarray:
    """Decode a JPEG to RGB ``[H, W, 3]`` uint8 (``reduce`` 2, 4 or 8: ``[ceil(H / reduce),
    ceil(W / reduce), 3]``); a truncated or corrupt file is an error."""
    return decode_jpeg(path, read_bytes(path), reduce)


def decode_jpeg(path: Path, data: bytes, reduce: int = 1) -> np.ndarray:
    """:func:`read_jpeg` of the bytes ``data`` already read from ``path``."""
    if len(data) < 4 or data[:2] != b"\xff\xd8":
        raise LogFormatError(f"{path}: not a JPEG (no start-of-image marker)")
    if data.rstrip(b"\x00")[-2:] != b"\xff\xd9":
        raise LogFormatError(f"{path}: truncated JPEG (no end-of-image marker)")
    img = _imdecode(path, data, REDUCED[reduce], "JPEG")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def reduction(width: int, height: int, at_least: tuple[int, int]) -> int:
    """The largest JPEG reduction (2, 4 or 8) that keeps an image of ``width x height`` at least
    ``at_least`` (width, height) big, else 1."""
    return max((r for r in REDUCED if -(-width // r) >= at_least[0] and -(-height // r) >= at_least[1]), default=1)


def read_png16(path: Path) -> np.ndarray:
    """Decode a single-channel 16-bit PNG to ``[H, W]`` uint16."""
    data = read_bytes(path)
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise LogFormatError(f"{path}: not a PNG")
    if b"IEND" not in data[-12:]:
        raise LogFormatError(f"{path}: truncated PNG (no IEND chunk)")
    img = _imdecode(path, data, cv2.IMREAD_UNCHANGED, "PNG")
    if img.ndim != 2 or img.dtype != np.uint16:
        raise LogFormatError(f"{path}: expected a single-channel 16-bit PNG, got {img.dtype} {img.shape}")
    return img


def read_lidar(path: Path) -> np.ndarray:
    """Load lidar points ``[P, 4]`` float32 from a ``.npy`` (float16 or float32, no pickles)."""
    data = read_bytes(path)
    _check_npy_header(path, data)
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, EOFError) as e:
        raise LogFormatError(f"{path}: not a numeric .npy array ({e})") from None
    if not isinstance(arr, np.ndarray):  # an .npz archive
        raise LogFormatError(f"{path}: expected a .npy array, got an .npz archive")
    if arr.ndim != 2 or arr.shape[1] not in (3, 4) or arr.dtype not in (np.float16, np.float32):
        raise LogFormatError(f"{path}: expected float16/float32 points [P, 3 or 4], got {arr.dtype} {arr.shape}")
    arr = arr.astype(np.float32)
    if arr.shape[1] == 3:
        arr = np.concatenate([arr, np.ones((len(arr), 1), np.float32)], axis=1)
    if not np.all(np.isfinite(arr)):
        raise LogFormatError(f"{path}: lidar points contain NaN or infinite values")
    return arr


def _check_npy_header(path: Path, data: bytes) -> None:
    """Refuse a ``.npy`` whose header is broken or declares other than float16/float32 points
    ``[P, 3 or 4]`` with at most :data:`MAX_LIDAR_POINTS` of them that the file's bytes hold, before
    anything is allocated for it."""
    buf = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(buf)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = read(buf)
    except Exception as e:  # numpy raises ValueError, SyntaxError or tokenize errors for a bad header
        reason = f"its header does not parse: {type(e).__name__}"
        raise LogFormatError(f"{path}: not a numeric .npy array ({reason})") from None
    if dtype.hasobject:
        raise LogFormatError(f"{path}: not a numeric .npy array (it holds Python objects, a pickle)")
    if len(shape) != 2 or shape[1] not in (3, 4) or dtype not in (np.float16, np.float32):
        raise LogFormatError(f"{path}: expected float16/float32 points [P, 3 or 4], got {dtype} {shape}")
    if shape[0] > MAX_LIDAR_POINTS:
        raise LogFormatError(f"{path}: {shape[0]} points declared, more than {MAX_LIDAR_POINTS}")
    if shape[0] * shape[1] * dtype.itemsize != len(data) - buf.tell():
        raise LogFormatError(f"{path}: not a numeric .npy array (its header declares {shape} {dtype}, its data differ)")


def check_image_size(path: Path, img: np.ndarray, cam: Camera, reduce: int = 1) -> None:
    """A one-line error unless ``img`` (decoded at 1 / ``reduce``) is of the rig camera's size."""
    h, w = -(-cam.height // reduce), -(-cam.width // reduce)
    if img.shape[0] != h or img.shape[1] != w:
        said = f"{img.shape[1] * reduce}x{img.shape[0] * reduce}" if reduce > 1 else f"{img.shape[1]}x{img.shape[0]}"
        raise LogFormatError(f"{path}: image is {said} but rig camera {cam.name} is {cam.width}x{cam.height}")


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.tobytes()


#: zlib level of the 16-bit maps: 3 encodes a frame's twelve maps in 25 ms where 6 took 46, for
#: files 29 % larger (97 KB a frame instead of 75; bench/synth_fps.py's encode step).
PNG_LEVEL = 3


def encode_png16(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img.astype(np.uint16), [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL])
    assert ok
    return buf.tobytes()


def encode_npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()
