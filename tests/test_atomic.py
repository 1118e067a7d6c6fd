"""Writers that are killed leave nothing the next writer trips on (model/atomic.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from model.atomic import atomic_write_text, remove_stale, scratch_file, scratch_folder

REPO = Path(__file__).resolve().parents[1]


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_stale_scratch_entries_of_dead_writers_are_removed_and_live_ones_kept(tmp_path):
    final = tmp_path / "log.rrd"
    dead, alive = _dead_pid(), os.getppid()
    stale = [
        tmp_path / f".log.rrd.{dead}.partial",
        tmp_path / f".log.rrd.{dead}.abc123.tmp",
    ]
    for p in stale:
        p.write_bytes(b"half")
    (tmp_path / f".log.rrd.{dead}.x1y2.staging").mkdir()
    (tmp_path / f".log.rrd.{dead}.x1y2.staging" / "frame.jpg").write_bytes(b"x")
    kept = [
        tmp_path / f".log.rrd.{alive}.partial",  # a writer that is still running
        tmp_path / f".other.rrd.{dead}.partial",  # another file's scratch
        tmp_path / ".log.rrd.notapid.partial",
        tmp_path / "log.rrd.old",
    ]
    for p in kept:
        p.write_bytes(b"keep")
    removed = remove_stale(final)
    assert sorted(removed) == sorted([*stale, tmp_path / f".log.rrd.{dead}.x1y2.staging"])
    assert all(p.exists() for p in kept)
    assert not any(p.exists() for p in removed)


def test_every_scratch_helper_cleans_before_it_starts(tmp_path):
    dead = _dead_pid()
    for make in (
        lambda f: scratch_file(f),
        lambda f: scratch_folder(f),
        lambda f: atomic_write_text(f, "new"),
    ):
        final = tmp_path / "out.json"
        left = tmp_path / f".out.json.{dead}.partial"
        left.write_bytes(b"half")
        made = make(final)
        assert not left.exists()
        if made is not None:
            assert made.name.startswith(f".out.json.{os.getpid()}.")


def test_a_log_writer_killed_mid_log_leaves_a_folder_the_next_writer_removes(tmp_path):
    script = f"""
import sys, numpy as np
sys.path.insert(0, {str(REPO)!r})
from model.data.writer import LogWriter
from tests.conftest import write_tiny_log
from model.data.log import read_log
from pathlib import Path
rig = read_log(write_tiny_log(Path({str(tmp_path / "src")!r}), frames=1)).rig
w = LogWriter({str(tmp_path / "out" / "scene")!r}, rig, name="scene")
print(w.staging, flush=True)
import time; time.sleep(60)
"""
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, cwd=REPO)
    staging = Path(child.stdout.readline().strip())
    assert staging.is_dir() and staging.name.startswith(".scene.")
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert staging.is_dir()  # SIGKILL gave it no chance to clean up
    from model.data.log import read_log
    from model.data.writer import LogWriter

    rig = read_log(tmp_path / "src").rig
    w = LogWriter(tmp_path / "out" / "scene", rig, name="scene")
    assert not staging.exists()  # the next writer of the same log removed it
    assert w.staging.is_dir()
    w.abort()
    child.stdout.close()
    assert list((tmp_path / "out").iterdir()) == []
