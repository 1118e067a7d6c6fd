"""Shared fixtures and helpers of the tests: a tiny, hand-made log written with the real LogWriter,
small untrained models in the shipped layout, and Debian's Chromium with the helpers that drive
the inspector in it."""

from __future__ import annotations

import re
import socket
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import torch
from playwright.sync_api import expect

from model.checkpoint import save_checkpoint
from model.data.log import Camera, LogWriter, Rig
from model.detector.decoder import DETECTOR_KIND, DetectorConfig, PriorConfig, PriorDETR3D
from model.detector.zoo import SAMPLE_LOGS, detector_path
from model.geometry import camera_rotation, intrinsics_from_fov, make_transform
from model.priors.backbone import BackboneConfig, MultiTaskBackbone
from model.priors.training import BACKBONE_KIND
from scripts import chromium


def tiny_rig(width: int = 64, height: int = 48) -> Rig:
    """Two cameras, front and back, 90 degree field of view."""
    cams = []
    for name, yaw, x in (("CAM_FRONT", 0.0, 1.5), ("CAM_BACK", np.pi, -1.5)):
        T = make_transform(camera_rotation(yaw), np.array([x, 0.0, 1.5]))
        cams.append(Camera(name, intrinsics_from_fov(np.pi / 2, width, height), width, height, T))
    return Rig(cameras=tuple(cams), T_ego_lidar=make_transform(np.eye(3), np.array([0.0, 0.0, 1.9])))


def write_tiny_log(path, frames: int = 3, dense: bool = True, lidar: bool = True):
    """Write a small valid log: one car driving ahead of the ego vehicle, one person behind."""
    rig = tiny_rig()
    rng = np.random.default_rng(0)
    with LogWriter(path, rig, name=path.name, source={"kind": "test"}) as w:
        for i in range(frames):
            boxes = [
                {"track_id": 1, "class": "vehicle", "subtype": "car", "center": [10.0 + i, 0.5, 0.75],
                 "size": [4.5, 1.8, 1.5], "yaw": 0.1, "visibility": 0.9, "lidar_points": 40},
                {"track_id": 2, "class": "human", "subtype": "pedestrian", "center": [-8.0, -2.0, 0.85],
                 "size": [0.5, 0.6, 1.7], "yaw": 1.2, "visibility": 0.5, "lidar_points": 5},
            ]  # fmt: skip
            images = {c.name: rng.integers(0, 255, (c.height, c.width, 3), dtype=np.uint8) for c in rig.cameras}
            depth = {c.name: np.full((c.height, c.width), 12.5, np.float32) for c in rig.cameras} if dense else None
            inst = {c.name: np.zeros((c.height, c.width), np.uint16) for c in rig.cameras} if dense else None
            boxes_2d = {
                "CAM_FRONT": [{"track_id": 1, "class": "vehicle", "xyxy": [20.5, 18.5, 40.5, 30.5],
                               "visible_fraction": 0.9, "pixels": 200}],
                "CAM_BACK": [],
            }  # fmt: skip
            pts = np.concatenate([rng.uniform(-20, 20, (100, 2)), rng.uniform(0, 3, (100, 1)), rng.random((100, 1))], 1)
            pts = pts.astype(np.float32) if lidar else None
            w.add_frame(i, 0.5 * i, make_transform(np.eye(3), np.array([float(i), 0, 0])), boxes, images,
                        lidar=pts, depth=depth, instances=inst, boxes_2d=boxes_2d)  # fmt: skip
    return path


@pytest.fixture
def tiny_log(tmp_path):
    """Path of a freshly written 3-frame log with dense ground truth and lidar."""
    return write_tiny_log(tmp_path / "tiny")


# --- small untrained models ----------------------------------------------------------------------


SMALL = BackboneConfig(widths=(8, 16, 16, 24, 32), blocks=(1, 1, 1, 1), fpn_channels=16, head_channels=16)


def small_config(priors: str) -> DetectorConfig:
    return DetectorConfig(
        priors=PriorConfig.parse(priors), embed_dim=16, num_heads=2, num_layers=3, ffn_dim=32,
        num_queries=20, feature_channels=SMALL.fpn_channels, max_rays=8, lidar_queries=20,
    )  # fmt: skip


def write_small_zoo(folder, variants=("none", "feat", "feat,loc", "feat,loc,query", "feat,lidar")):
    """An untrained backbone ``folder/backbone`` and one untrained decoder per variant, shipped layout."""
    torch.manual_seed(0)
    save_checkpoint(folder / "backbone", BACKBONE_KIND, SMALL, MultiTaskBackbone(SMALL).state_dict())
    for v in variants:
        save_checkpoint(
            detector_path(folder, v), DETECTOR_KIND, small_config(v), PriorDETR3D(small_config(v)).state_dict()
        )
    return folder


# --- the browser ---------------------------------------------------------------------------------


def demo_logs() -> list[Path]:
    """The logs ``make demo`` opens, in its order: ``priorlens inspect``'s default."""
    repo = Path(__file__).resolve().parents[1]
    return [repo / name for name in SAMPLE_LOGS]


#: Debian's Chromium, as a path, and the arguments every browser test launches it with (owned by
#: scripts/chromium.py, which the benchmarks and the scripts use too).
CHROMIUM = Path(chromium.CHROMIUM)
CHROMIUM_ARGS = chromium.CHROMIUM_ARGS
#: The marks of a test module that drives Debian's Chromium (skipped where it is not installed).
IN_CHROMIUM = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's /usr/bin/chromium is not installed"),
]
START_TIMEOUT_S = 60.0  # generous for a loaded CI machine; not a performance bound


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(proc: subprocess.Popen, port: int, log: Path) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"inspector exited with {proc.returncode}:\n{log.read_text()}")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.1)
    pytest.fail(f"inspector did not answer on port {port}:\n{log.read_text()}")


#: Page waits in the browser tests (ms): generous for a loaded CI machine, not a performance bound.
TIMEOUT_MS = 20_000


def wait_until(condition, timeout_s: float = 20.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    pytest.fail("the server did not reach the expected state")


@contextmanager
def inspector_in_chromium(logs: list[str], checkpoints, **serve_args):
    """``(page, view)``: the inspector served in this process on a free port, Debian's Chromium
    open on it; everything is closed afterwards."""
    from playwright.sync_api import sync_playwright

    from inspector.server import serve

    srv = serve(logs, checkpoints, host="127.0.0.1", port=free_port(), block=False, **serve_args)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            try:
                yield open_inspector_page(browser, srv)
            finally:
                browser.close()
    finally:
        srv.stop()


def open_inspector_page(opener, srv, last: int = 2, timeout_ms: int = TIMEOUT_MS, size=(1600, 1000)):
    """A new page (of a browser or a context) on the server, and the server's view of its tab
    (``last``: the log's last frame position)."""
    page = opener.new_page()
    page.set_viewport_size({"width": size[0], "height": size[1]})
    before = set(srv.views)
    page.goto(f"http://127.0.0.1:{srv.get_port()}")
    expect(page.get_by_text(re.compile(rf"Frame 0 / {last} · index 0"))).to_be_visible(timeout=timeout_ms)
    (view_id,) = wait_until(lambda: set(srv.views) - before)  # client ids start at 0
    return page, srv.views[view_id]


def run_cli(argv: list[str]) -> tuple[int, list[str], str]:
    """``priorlens ARGV`` in this process: its exit status, the error lines of its stderr (not the
    progress bars) and its stdout; it must print no traceback and raise no numeric warning."""
    import contextlib
    import io
    import warnings

    from inspector.cli import main

    out, err = io.StringIO(), io.StringIO()
    with (
        contextlib.redirect_stdout(out),
        contextlib.redirect_stderr(err),
        warnings.catch_warnings(record=True) as said,
    ):
        warnings.simplefilter("always")
        rc = main(argv)
    text = err.getvalue()
    assert "Traceback" not in text, text
    assert not [w for w in said if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in said]
    return rc, [line for line in text.replace("\r", "\n").splitlines() if "error" in line], out.getvalue()
