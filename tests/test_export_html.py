"""The single HTML file (``--format html``): the viser client with the ``.viser`` recording
embedded, played from disk in Chromium with no server; ``--out FILE.html`` or a folder; the size
warning; ``--force``; the log's name in the title as text."""

from __future__ import annotations

import base64
import html
import json
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from playwright.sync_api import expect, sync_playwright

import inspector.export.html_file as html_file
from inspector.cli import main
from inspector.export.site import VISER_CLIENT
from model.data.log import encode_jpeg, read_log
from tests.conftest import CHROMIUM, CHROMIUM_ARGS, run_cli, wait_until, write_small_zoo, write_tiny_log

VARIANTS = ("none", "feat,loc,query")
#: The flat colour of every camera image of the log's frame k in the browser test (RGB): those of
#: frames 0 and 2, which it looks for, are drawn nowhere else in the scene.
FRAME_COLOURS = ((255, 0, 255), (0, 0, 0), (120, 0, 255))


@pytest.fixture
def zoo(tmp_path):
    return write_small_zoo(tmp_path / "zoo", VARIANTS)


def _export(log: Path, zoo: Path, out: Path, *extra: str, fmt: str = "html") -> tuple[int, list[str]]:
    """``priorlens export LOG --format FMT --out OUT``: its exit status and error lines."""
    rc, errors, _ = run_cli(["export", str(log), "--format", fmt, "--out", str(out), "--checkpoints", str(zoo), *extra])
    return rc, errors


def _embedded(page: Path) -> bytes:
    """The recording a page plays: the base64 of ``window.__VISER_EMBED_DATA__``, decoded."""
    (data,) = re.findall(r'window\.__VISER_EMBED_DATA__="([A-Za-z0-9+/=]*)"', page.read_text())
    return base64.b64decode(data)


def _title(page: Path) -> str:
    (title,) = re.findall(r"<title>([^<]*)</title>", page.read_text())
    return html.unescape(title)


def test_out_file_html_is_that_file_holding_the_viser_recording(tiny_log, zoo, tmp_path):
    page = tmp_path / "page.html"
    assert _export(tiny_log, zoo, page, "--variants", "feat,loc,query") == (0, [])
    assert _export(tiny_log, zoo, tmp_path / "viser", "--variants", "feat,loc,query", fmt="viser") == (0, [])
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_file()) == ["page.html"]  # no partial file left
    assert _embedded(page) == (tmp_path / "viser" / "tiny-feat-loc-query.viser").read_bytes()  # the same scene
    assert page.read_text().startswith("<!doctype html>") and _title(page) == "tiny · +feat +loc +query"


def test_out_folder_gets_a_file_per_log_and_variant(tiny_log, zoo, tmp_path):
    out = tmp_path / "out"
    assert _export(tiny_log, zoo, out, "--variants", *VARIANTS) == (0, [])
    titles = {p.name: _title(p) for p in out.iterdir()}
    assert titles == {"tiny-none.html": "tiny · vanilla", "tiny-feat-loc-query.html": "tiny · +feat +loc +query"}
    assert _embedded(out / "tiny-none.html") != _embedded(out / "tiny-feat-loc-query.html")


def test_several_files_into_one_file_html_is_one_line_and_writes_nothing(tiny_log, zoo, tmp_path):
    page = tmp_path / "page.html"
    rc, errors = _export(tiny_log, zoo, page, "--variants", *VARIANTS)
    said = f"priorlens: error: --out: {page} names one file, and 1 logs under 2 variants make 2; pass a folder"
    assert rc == 2 and errors == [said]
    other = write_tiny_log(tmp_path / "other", frames=1)
    rc, errors, _ = run_cli(["export", str(tiny_log), str(other), "--format", "html", "--out", str(page), "--variants"])
    assert rc == 2 and len(errors) == 1 and "2 logs under 1 variants make 2; pass a folder" in errors[0]
    assert not page.exists() and not list(tmp_path.glob(".page.html*"))


def test_an_existing_file_html_is_kept_without_force(tiny_log, zoo, tmp_path):
    page = tmp_path / "page.html"
    page.write_text("<p>mine</p>")
    rc, errors = _export(tiny_log, zoo, page, "--variants", "none")
    assert rc == 2 and errors == [f"priorlens: error: --out: {page} exists; pass --force to overwrite"]
    assert page.read_text() == "<p>mine</p>"
    assert _export(tiny_log, zoo, page, "--variants", "none", "--force") == (0, [])
    assert _title(page) == "tiny · vanilla"
    folder = tmp_path / "folder.html"
    folder.mkdir()
    rc, errors = _export(tiny_log, zoo, folder, "--variants", "none", "--force")
    assert rc == 2 and errors == [f"priorlens: error: --out: {folder} is a folder, not an HTML file"]
    assert not list(folder.iterdir())


def test_a_file_over_the_size_limit_says_how_to_make_it_smaller(tiny_log, zoo, tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    export = ["export", str(tiny_log), "--format", "html", "--out", str(out), "--checkpoints", str(zoo), "--force"]
    assert main([*export, "--variants", *VARIANTS]) == 0
    assert "warning" not in capsys.readouterr().err  # a tiny log's pages are far below 100 MB
    monkeypatch.setattr(html_file, "WARN_BYTES", 100_000)
    assert main([*export, "--variants", *VARIANTS]) == 0
    warnings = [line for line in capsys.readouterr().err.replace("\r", "\n").splitlines() if "warning" in line]
    named = [line.split(": ")[2] for line in warnings]
    assert named == [str(out / "tiny-none.html"), str(out / "tiny-feat-loc-query.html")]
    for line in warnings:
        assert "MB for 3 frames, over 0.1 MB" in line and "export fewer frames (--frames START:END)" in line


def test_the_logs_alone_make_one_page_with_progress_after_each_frame(tiny_log, tmp_path):
    calls = []
    log = read_log(tiny_log)
    written = html_file.export_html([log], None, [], tmp_path, progress=lambda: calls.append(1))
    assert written == [tmp_path / "tiny.html"] and len(calls) == len(log)
    assert _title(written[0]) == "tiny · ground truth"


@pytest.mark.parametrize(
    "name", ["</title><script>alert(1)</script>", "a & b &amp; \"c\" 'd'", "<!-- x", "{{x}} ]]> `y` <img src=x>"]
)
def test_a_log_name_in_the_title_is_text(name):
    client = VISER_CLIENT.read_text()
    named = html_file.titled(client, name)
    (inner,) = re.findall(r"<title>(.*?)</title>", named)
    assert "<" not in inner and ">" not in inner and html.unescape(inner) == name
    assert named.replace(f"<title>{inner}</title>", "<title>Viser</title>") == client  # only the title changed


def _marked_log(path: Path) -> Path:
    """The tiny log, without lidar, with every camera image of frame k one flat colour
    (``FRAME_COLOURS[k]``) and the car moved 6 m to the right in the last frame."""
    log = write_tiny_log(path, lidar=False)
    record = read_log(log)
    for frame in record.frames:
        for name, file in frame.image_files.items():
            camera = record.rig.camera(name)
            flat = np.full((camera.height, camera.width, 3), FRAME_COLOURS[frame.index], np.uint8)
            (log / file).write_bytes(encode_jpeg(flat))
    manifest = log / "manifest.json"
    doc = json.loads(manifest.read_text())
    doc["frames"][-1]["boxes"][0]["center"][1] = -6.0  # the car: y is to the left
    manifest.write_text(json.dumps(doc))
    return log


def _pixels_of(shot: np.ndarray, colour) -> np.ndarray:
    """Where the screenshot ``shot`` ``[H, W, 3]`` (RGB) shows ``colour``, give or take JPEG's error."""
    return np.abs(shot.astype(int) - colour).max(-1) < 40


def _car_column(shot: np.ndarray) -> float:
    """The mean column (pixels) of the vehicle's orange in ``shot`` ``[H, W, 3]`` (RGB): hue 10 to 40
    degrees, as the thin box edges are drawn. A mean moves by a fraction of a pixel where the
    renderer shifts the view by one, so a moved box is told from a redrawn one."""
    hsv = cv2.cvtColor(np.ascontiguousarray(shot), cv2.COLOR_RGB2HSV).astype(int)  # hue in 0..180
    orange = (hsv[..., 0] >= 5) & (hsv[..., 0] <= 20) & (hsv[..., 1] > 90) & (hsv[..., 2] > 150)
    assert orange.sum() > 100, "no car in the view"
    return float(np.nonzero(orange)[1].mean())


@pytest.mark.browser
@pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's /usr/bin/chromium is not installed")
def test_the_file_plays_from_disk_and_each_frame_shows_its_scene_and_images(tmp_path, zoo):
    log = _marked_log(tmp_path / "tiny")
    page_file = tmp_path / "tiny.html"
    assert _export(log, zoo, page_file, "--variants", "feat,loc,query") == (0, [])
    shutil.rmtree(zoo)
    shutil.rmtree(log)  # the file holds everything it shows
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 640, "height": 400})
            urls = []
            page.on("request", lambda request: urls.append(request.url))
            page.goto(page_file.as_uri())
            page.add_style_tag(content=".mantine-Notifications-root { display: none }")  # "software WebGL"
            bar = page.locator(".mantine-Paper-root").filter(has=page.locator("[role=slider]"))
            clock = bar.locator("[role=slider]")  # the playback time, seconds
            expect(clock).to_have_attribute("aria-valuemax", "1.5", timeout=60_000)  # 3 frames, 0.5 s apart
            started = clock.get_attribute("aria-valuenow")
            expect(clock).not_to_have_attribute("aria-valuenow", started, timeout=60_000)  # it plays by itself
            bar.locator("button:has(.tabler-icon-player-pause-filled)").click()
            expect(bar.locator(".tabler-icon-player-play-filled")).to_be_attached(timeout=60_000)
            assert page.title() == "tiny · +feat +loc +query"
            canvas = page.locator("canvas[data-engine]")
            track = bar.locator(".mantine-Slider-root").bounding_box()

            def frame_at(fraction: float, k: int) -> np.ndarray:
                """Seek to ``fraction`` of the recording; the canvas once frame ``k``'s images show
                (``k`` 0 or 2) and the other's do not."""
                page.mouse.click(track["x"] + fraction * track["width"], track["y"] + track["height"] / 2)

                def shown():
                    shot = cv2.imdecode(np.frombuffer(canvas.screenshot(), np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
                    ours, other = (_pixels_of(shot, FRAME_COLOURS[f]).sum() for f in (k, 2 - k))
                    return (shot,) if ours > 400 and other < ours / 100 else None

                return wait_until(shown, timeout_s=60.0)[0]

            first, last, again = frame_at(0.05, 0), frame_at(0.95, 2), frame_at(0.05, 0)
            assert _car_column(last) - _car_column(first) > 30  # the car moved right in the last frame
            assert abs(_car_column(again) - _car_column(first)) < 3  # and is back in frame 0
            assert all(url.startswith(("file:", "blob:", "data:")) for url in urls), urls  # no server asked
        finally:
            browser.close()
