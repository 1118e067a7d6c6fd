"""Reading files that came from someone else: a dataroot's tables and samples, a results file, a
trace file, a log's files.

Every reader of an input goes through here, so each has the same three promises:

- **regular files only.** A FIFO would block a read forever, a device (``/dev/zero``) would never
  end: the file is refused unless ``stat`` says it is a regular file, before it is opened, and
  checked again with ``fstat`` on the descriptor (opened without blocking), before one byte is read;
- **bounded.** At most ``max_bytes`` and never more than the size ``fstat`` gave (a file that grows
  while it is read is refused);
- **inside its root.** A name from an input (a ``filename`` of a table, a path in a manifest) is
  relative, has no ``..``, no NUL or control characters, and resolves, symlinks included, to a
  file under the root it was given against (:func:`inside`).

Each problem is one :class:`UserError` line that names the file.
"""

from __future__ import annotations

import os
import stat
from contextlib import contextmanager
from pathlib import Path, PurePosixPath
from typing import Any

from model.errors import UserError
from model.jsonio import parse_json

#: Most bytes one input file may hold unless its reader says otherwise (an 8K RGB image
#: uncompressed is 100 MB).
MAX_FILE_BYTES = 256 * 2**20


@contextmanager
def _as_one_line(path: Path, error: type[UserError]):
    """What ``os.stat`` and ``os.open`` raise for ``path``, as one line naming it."""
    try:
        yield
    except FileNotFoundError:
        raise error(f"{path}: file is missing") from None
    except IsADirectoryError:
        raise error(f"{path}: not a regular file (a folder)") from None
    except OSError as e:
        raise error(f"{path}: cannot be read ({e.strerror})") from None
    except ValueError as e:  # a NUL byte in the path
        raise error(f"{path!r}: cannot be read ({e})") from None


def read_regular(path: str | os.PathLike, max_bytes: int = MAX_FILE_BYTES, error: type[UserError] = UserError) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes``; ``error`` (one line naming
    the file) for a missing file, a FIFO, a device, a folder or a larger file."""
    path = Path(path)
    with _as_one_line(path, error):  # refused before it is opened: opening some devices acts on them
        mode = os.stat(path).st_mode
    if not stat.S_ISREG(mode):
        raise error(f"{path}: not a regular file ({_kind(mode)})")
    with _as_one_line(path, error):  # and checked again on the descriptor, should the path change
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise error(f"{path}: not a regular file ({_kind(info.st_mode)})")
        if info.st_size > max_bytes:
            raise error(f"{path}: {info.st_size} bytes, more than the {max_bytes} a file may hold here")
        os.set_blocking(fd, True)
        chunks, left = [], info.st_size + 1  # one byte more shows a file that grew
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 24))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
    except OSError as e:
        raise error(f"{path}: cannot be read ({e.strerror})") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > info.st_size:
        raise error(f"{path}: grew while it was read")
    return data


def read_json(path: str | os.PathLike, max_bytes: int = MAX_FILE_BYTES, error: type[UserError] = UserError) -> Any:
    """The JSON document in the regular file ``path`` (:func:`read_regular`, then
    :func:`model.jsonio.parse_json`: depth, number and text limits)."""
    return parse_json(read_regular(path, max_bytes, error), path, error)


def _kind(mode: int) -> str:
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISDIR(mode):
        return "a folder"
    return "not a file"


def check_relative(name: Any, where: str, error: type[UserError] = UserError) -> PurePosixPath:
    """``name`` (a path from an input, ``/``-separated) as a relative path without ``..``, empty
    parts, NUL or control characters; ``error`` naming ``where`` otherwise."""
    if not isinstance(name, str) or not name:
        raise error(f"{where}: expected a relative file name, got {name!r}")
    if any(ord(c) < 32 or ord(c) == 127 for c in name) or "\\" in name:
        raise error(f"{where}: {name!r}: control characters or backslashes in a file name")
    path = PurePosixPath(name)
    if path.is_absolute() or name.endswith("/"):
        raise error(f"{where}: {name!r}: expected a relative file name, not an absolute path or a folder")
    if any(part in ("", ".", "..") for part in name.split("/")):
        raise error(f"{where}: {name!r}: '..', '.' or empty parts in a file name")
    return path


def inside(root: str | os.PathLike, name: Any, where: str, error: type[UserError] = UserError) -> Path:
    """The file ``root / name``, where ``name`` comes from an input: :func:`check_relative`, and
    the path must resolve (symlinks included) to something under ``root``; ``error`` naming
    ``where`` otherwise. Whether it is a regular file is :func:`read_regular`'s check."""
    relative = check_relative(name, where, error)
    path = Path(root) / relative
    try:
        real = path.resolve(strict=True)
        base = Path(root).resolve(strict=True)
    except FileNotFoundError:
        raise error(f"{path}: file is missing ({where})") from None
    except (OSError, RuntimeError, ValueError) as e:  # a loop of links, a name too long
        raise error(f"{path}: cannot be resolved ({where}: {e})") from None
    if base not in real.parents:
        raise error(f"{path}: resolves to {real}, outside {base} ({where})")
    return path
