"""Atomic writes: a reader never sees half a file, and a failed write leaves the old one in place.

Everything half-written lives beside its final path under a hidden name that carries the writer's
process id, ``.NAME.PID.*`` (:func:`scratch_file`, :func:`scratch_folder`). A writer that is
killed (SIGKILL, power loss) cannot clean up, so the next writer of the same NAME removes the
scratch entries whose process is no longer running (:func:`remove_stale`) before it starts.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

_UMASK = os.umask(0)
os.umask(_UMASK)


def _running(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale(final: str | os.PathLike) -> list[Path]:
    """Remove the scratch files and folders that killed writers of ``final`` left beside it
    (``.NAME.PID.*`` whose PID no longer runs); returns what was removed."""
    final = Path(final)
    prefix = f".{final.name}."
    removed = []
    try:
        entries = list(os.scandir(final.parent))
    except OSError:
        return removed
    for entry in entries:
        if not entry.name.startswith(prefix):
            continue
        pid = entry.name[len(prefix) :].split(".", 1)[0]
        if not pid.isdigit() or _running(int(pid)):
            continue
        path = Path(entry.path)
        if entry.is_dir(follow_symlinks=False):
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
        removed.append(path)
    return removed


def scratch_file(final: str | os.PathLike, suffix: str = "") -> Path:
    """The path to write ``final`` into before renaming it into place: ``.NAME.PID.partial``
    plus ``suffix`` (e.g. ``.mp4`` for writers that go by the extension). Stale scratch entries
    of ``final`` are removed first."""
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(final)
    return final.with_name(f".{final.name}.{os.getpid()}.partial{suffix}")


def scratch_folder(final: str | os.PathLike, kind: str = "staging") -> Path:
    """A new, empty folder beside ``final`` to build it in (``.NAME.PID.XXXXXXXX.KIND``), after
    removing stale scratch entries of ``final``."""
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(final)
    return Path(tempfile.mkdtemp(prefix=f".{final.name}.{os.getpid()}.", suffix=f".{kind}", dir=final.parent))


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; give the usual permissions
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Text version of :func:`atomic_write_bytes` (UTF-8)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def replace_directory(staging: Path, final: Path) -> None:
    """Move a fully written ``staging`` folder to ``final``, replacing what was there.

    The old folder is moved aside first and deleted only after the new one is in place, so an
    interruption leaves either the old or the new folder under ``final``, never a mix.
    """
    final = Path(final)
    if final.exists():
        aside = final.with_name(f".{final.name}.{os.getpid()}.old")
        os.replace(final, aside)
        os.replace(staging, final)
        shutil.rmtree(aside, ignore_errors=True)
    else:
        os.replace(staging, final)


@contextmanager
def publishing(final: str | os.PathLike) -> Iterator[Path]:
    """All or nothing for a writer of several outputs (an import's logs): they are built in a
    scratch folder beside ``final``, and only when the block ends without an error are they moved
    into ``final`` (the whole folder when it does not exist yet; else each entry, replacing one of
    the same name, with :func:`replace_directory`). On an error nothing of them is left."""
    final = Path(final)
    staging = scratch_folder(final)
    try:
        yield staging
        if not final.exists():
            os.replace(staging, final)
            return
        for entry in sorted(staging.iterdir()):
            if entry.is_dir() and not entry.is_symlink():
                replace_directory(entry, final / entry.name)
            else:
                os.replace(entry, final / entry.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def atomic_write_json(path: str | os.PathLike, doc) -> None:
    """Write ``doc`` as indented JSON (one space a level, a newline at the end) to ``path``
    atomically (:func:`atomic_write_text`)."""
    atomic_write_text(path, json.dumps(doc, indent=1) + "\n")
