"""Exports: .rrd read back with Rerun's reader and verified by its CLI, .viser recordings, .mp4
video, the static site served by a plain file server, atomic writes and --force."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from playwright.sync_api import expect, sync_playwright

from inspector.cli import main
from model.data.log import read_log
from tests.conftest import CHROMIUM, CHROMIUM_ARGS, free_port, wait_for_port, write_small_zoo

VARIANTS = ("none", "feat,loc,query")


@pytest.fixture
def zoo(tmp_path):
    return write_small_zoo(tmp_path / "zoo", VARIANTS)


def _export(tiny_log, zoo, fmt: str, out: Path, *extra: str) -> int:
    args = ["export", str(tiny_log), "--format", fmt, "--out", str(out), "--checkpoints", str(zoo), *extra]
    return main(args)


def test_rrd_has_the_rig_tree_every_variant_and_a_blueprint(tiny_log, zoo, tmp_path):
    from rerun.chunk import RrdReader

    assert _export(tiny_log, zoo, "rrd", tmp_path / "out") == 0
    path = tmp_path / "out" / "tiny.rrd"
    reader = RrdReader(path)
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    rows: dict[str, int] = {}
    for chunk in reader.stream():
        rows[str(chunk.entity_path)] = rows.get(str(chunk.entity_path), 0) + chunk.num_rows
    frames = 3
    for cam in ("CAM_FRONT", "CAM_BACK"):
        assert rows[f"/world/ego/{cam}"] >= frames  # mount and pinhole (static) and one image per frame
    assert rows["/world/ego"] == frames and rows["/world/ego/ground_truth"] == frames
    assert rows["/world/ego/lidar"] == frames
    for v in ("none", "feat-loc-query"):
        for entity in ("predictions", "reference_points", "rays", "layers/1/boxes", "layers/3/reference_points"):
            assert rows[f"/world/ego/{v}/{entity}"] == frames
        assert rows[f"/bev/{v}"] == frames and rows[f"/metrics/{v}/tp"] == frames
    views = {}  # the blueprint's views: origin -> kind
    for chunk in reader.stream(store=reader.blueprints()[0]):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:space_origin" in batch.schema.names:
            origin = batch.column("ViewBlueprint:space_origin").to_pylist()[0][0]
            views[origin] = batch.column("ViewBlueprint:class_identifier").to_pylist()[0][0]
    assert views == {
        "/world": "3D", "/world/ego/CAM_FRONT": "2D", "/world/ego/CAM_BACK": "2D",
        "/bev/none": "2D", "/bev/feat-loc-query": "2D", "/metrics": "TimeSeries",
    }  # fmt: skip
    cli = Path(sys.executable).with_name("rerun")
    verify = subprocess.run([str(cli), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stderr


def test_mp4_has_a_frame_per_log_frame_at_the_log_rate(tiny_log, zoo, tmp_path):
    assert _export(tiny_log, zoo, "mp4", tmp_path / "out", "--variants", "feat,loc,query") == 0
    video = cv2.VideoCapture(str(tmp_path / "out" / "tiny-feat-loc-query.mp4"))
    assert video.get(cv2.CAP_PROP_FRAME_COUNT) == 3 and video.get(cv2.CAP_PROP_FPS) == pytest.approx(2.0)
    ok, image = video.read()
    assert ok and image.shape[1] >= 600  # camera views above the BEV
    assert not list((tmp_path / "out").glob(".*"))  # no partial files left behind


def test_existing_outputs_need_force_and_failures_leave_nothing(tiny_log, zoo, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    assert _export(tiny_log, zoo, "viser", out, "--variants", "none") == 0
    recording = out / "tiny-none.viser"
    before = recording.read_bytes()
    assert len(before) > 1000
    assert _export(tiny_log, zoo, "viser", out, "--variants", "none") == 2
    assert "tiny-none.viser exists; pass --force" in capsys.readouterr().err
    assert _export(tiny_log, zoo, "viser", out, "--variants", "feat") == 2
    assert "no checkpoint for feat" in capsys.readouterr().err

    import inspector.export.viser_recording as rec

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(rec, "record_logs", broken)
    with pytest.raises(RuntimeError):
        _export(tiny_log, zoo, "viser", out, "--variants", "none", "--force")
    assert recording.read_bytes() == before  # the old file is untouched
    assert sorted(p.name for p in out.iterdir()) == ["tiny-none.viser"]  # nothing half-written


@pytest.mark.browser
@pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's /usr/bin/chromium is not installed")
def test_the_static_site_plays_a_recording_from_a_plain_file_server(tiny_log, zoo, tmp_path):
    site = tmp_path / "site"
    assert _export(tiny_log, zoo, "web", site) == 0
    entries = json.loads((site / "recordings.json").read_text())
    assert [e["title"] for e in entries] == ["tiny · vanilla", "tiny · +feat +loc +query"]
    for e in entries:
        assert (site / e["recording"]).stat().st_size > 1000 and (site / e["thumbnail"]).read_bytes()[:2] == b"\xff\xd8"
    shutil.rmtree(zoo)  # nothing of the model is needed to view the site
    port = free_port()
    log = tmp_path / "http.out"
    with open(log, "w") as f:
        server = subprocess.Popen(
            [sys.executable, "-m", "http.server", str(port), "--bind", "127.0.0.1", "--directory", str(site)],
            stdout=f, stderr=subprocess.STDOUT,
        )  # fmt: skip
    try:
        wait_for_port(server, port, log)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            try:
                page = browser.new_page(viewport={"width": 1400, "height": 900})
                page.goto(f"http://127.0.0.1:{port}/index.html")
                expect(page.get_by_text("2 recordings: pick one to play.")).to_be_visible(timeout=20_000)
                page.get_by_role("button", name="tiny · +feat +loc +query").click()
                player = page.frame_locator("#player")
                canvas = player.locator("canvas").first
                expect(canvas).to_be_visible(timeout=30_000)
                box = canvas.bounding_box()
                assert box["width"] > 300 and box["height"] > 300
                page.wait_for_timeout(3000)  # let the player draw a few frames
                shot = page.screenshot(path=str(tmp_path / "site.png"))
                image = cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_COLOR)
                x0, y0 = int(box["x"]), int(box["y"])
                drawn = image[y0 + 20 : y0 + int(box["height"]) - 20, x0 + 20 : x0 + int(box["width"]) - 20]
                assert drawn.std() > 5  # the canvas shows a scene, not a blank fill
            finally:
                browser.close()
    finally:
        server.terminate()
        server.wait(timeout=10)


def test_output_names_from_manifests_never_become_paths():
    from inspector.export.naming import output_name
    from model.naming import safe_name

    assert safe_name("test-000001") == "test-000001"
    for hostile in ("../../x", "/etc/passwd", "sub/dir", "a\\b", "..", "", "\x00\x1b[31m", "name\nline"):
        name = output_name(hostile, "feat,loc", ".rrd")
        assert "/" not in name and "\\" not in name and not name.startswith(".")
        assert name.isprintable() and name.endswith("-feat-loc.rrd")
    assert len(safe_name("x" * 1000)) <= 120


def test_the_export_runs_the_backbone_in_the_precision_asked_for(tiny_log, zoo, tmp_path, monkeypatch):
    import model.detector.inspection as inspection
    from model.priors.sources import resolve_precision

    made, real = [], inspection.BackboneSource
    monkeypatch.setattr(inspection, "BackboneSource", lambda *a, **k: made.append(real(*a, **k)) or made[-1])
    out = tmp_path / "out"
    assert _export(tiny_log, zoo, "mp4", out / "a", "--variants", "none", "--backbone-precision", "bfloat16") == 0
    assert _export(tiny_log, zoo, "mp4", out / "b", "--variants", "none") == 0  # the default: auto
    assert [m.precision for m in made] == ["bfloat16", resolve_precision("auto")]


@pytest.mark.parametrize("fmt", ["mp4", "viser"])
def test_an_export_of_several_variants_runs_each_frames_backbone_once(tiny_log, zoo, tmp_path, monkeypatch, fmt):
    import model.detector.inspection as inspection

    real, calls = inspection.BackboneSource, tmp_path / "calls"

    class Counted(real):
        def __call__(self, frame):
            with open(calls, "a") as f:  # the frames may be computed in worker processes
                f.write(f"{frame.index}\n")
            return super().__call__(frame)

    monkeypatch.setattr(inspection, "BackboneSource", Counted)
    # Fewer frames than the log holds: a pass per variant would run the first frames' backbone again.
    monkeypatch.setattr(inspection, "PRIOR_FRAMES", 2)
    assert _export(tiny_log, zoo, fmt, tmp_path / "out", "--variants", "none", "feat,loc,query") == 0
    ran = sorted(int(line) for line in calls.read_text().split())
    assert ran == sorted(f.index for f in read_log(tiny_log).frames)
    assert len(list((tmp_path / "out").glob(f"*.{fmt}"))) == 2


def test_the_command_the_tab_and_the_docs_loop_over_the_one_formats_table():
    import argparse

    from inspector.cli import build_parser
    from inspector.export.formats import FORMATS, REELS, markdown_table
    from inspector.tabs.export_tab import TAB_FORMATS

    commands = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices
    choices = next(a for a in commands["export"]._actions if a.dest == "format").choices
    assert choices == list(FORMATS) and REELS == ("rrd", "mp4")
    # those that take variants; a folder zipped
    assert list(TAB_FORMATS) == ["rrd", "viser", "mp4", "web (zip)", "mcap (zip)", "html"]
    for f in FORMATS.values():
        assert callable(f.exporter()) and (f.reel is None or callable(f.reel_writer())), f.name
        assert f.opens and f.what, f"{f.name}: say what it holds and what opens it"
    doc = (Path(__file__).resolve().parents[1] / "docs" / "exports.md").read_text()
    assert markdown_table() in doc, "docs/exports.md: paste inspector.export.formats.markdown_table()"
