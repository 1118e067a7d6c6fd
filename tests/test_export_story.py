"""Every export carries the same story, one test over the exporters table (inspector.export.formats):
each format holds each requested variant's predictions, reference points and rays where the
inspector draws them (read back from the files), writes atomically, refuses to overwrite without
--force, names its files safely from the log's name and reports its rate. A format added to the
table without a reader here fails the first test."""

from __future__ import annotations

import base64
import json
import re
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import tqdm

from inspector.cli import main
from inspector.export.formats import FORMATS, LOGS, VARIANTS
from inspector.frame_view import DrawOptions, result_drawables
from model.data.log import read_log
from model.detector.inspection import Inspection
from model.detector.kinds import files_by_kind, open_files
from model.detector.variants import slug
from tests.conftest import write_small_zoo
from tests.support import truth_as_results, write_ray_trace

#: What the story is made of: a variant's drawings, as DrawOptions names them.
KINDS = ("pred", "refs", "rays")
#: The formats of logs under variants, and those of the logs alone.
OF_VARIANTS = [f.name for f in FORMATS.values() if f.reads == VARIANTS]
OF_LOGS = [f.name for f in FORMATS.values() if f.reads in (VARIANTS, LOGS)]


@pytest.fixture
def runs(tiny_log, tmp_path):
    """Two variants that need no training: a trace file of four queries on one camera ray (its
    predictions, reference points and the ray) and the log's truth as a results file (boxes and
    their centres, no rays); the untrained backbone for the views."""
    zoo = write_small_zoo(tmp_path / "zoo", ("none",))
    log = read_log(tiny_log)
    trace, _ = write_ray_trace(tmp_path / "trace.safetensors", log)
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps(truth_as_results(log)))
    return {"zoo": zoo, "files": {"traced": str(trace), "truth": str(truth)}}


def _export(tiny_log, runs, fmt: str, out: Path, *extra: str, files: bool = True) -> int:
    """``priorlens export`` of the log under the two runs' files (``files``), or under the
    untrained vanilla decoder (a log renamed no longer matches the files' frame ids)."""
    args = ["export", str(tiny_log), "--format", fmt, "--out", str(out), "--checkpoints", str(runs["zoo"])]
    if FORMATS[fmt].reads == VARIANTS:
        traced, truth = runs["files"]["traced"], runs["files"]["truth"]
        args += ["--variants", "--traces", f"traced={traced}", "--results", f"truth={truth}"] if files else []
    return main([*args, *extra])


def _inspection(tiny_log, runs) -> tuple[Inspection, list]:
    log = read_log(tiny_log)
    files = files_by_kind(results={"truth": runs["files"]["truth"]}, traces={"traced": runs["files"]["traced"]})
    return Inspection(runs["zoo"] / "backbone", {}, open_files(files, [log])), log.frames


def _expected(tiny_log, runs) -> dict[str, dict[str, int]]:
    """Variant -> kind -> how many of it the inspector draws over the log's frames."""
    inspection, frames = _inspection(tiny_log, runs)
    out = {}
    for variant in runs["files"]:
        drawn = [result_drawables(f, inspection.run(f, variant), DrawOptions()) for f in frames]
        out[variant] = {
            "pred": sum(len(d.pred["boxes"]) for d in drawn),
            "refs": sum(len(d.refs) for d in drawn),
            "rays": sum(len(d.rays) for d in drawn),
        }
    return out


# --- readers: what each format holds of a variant, read back from its files --------------------


def _rrd(out: Path, variants) -> dict[str, dict[str, int]]:
    """Instances logged under ``/world/ego/<variant>/{predictions,reference_points,rays}``."""
    from rerun.chunk import RrdReader

    entities = {"pred": "predictions", "refs": "reference_points", "rays": "rays"}
    counts = {v: dict.fromkeys(KINDS, 0) for v in variants}
    for chunk in RrdReader(next(out.glob("*.rrd"))).stream():
        parts = str(chunk.entity_path).strip("/").split("/")
        if len(parts) != 4 or parts[:2] != ["world", "ego"]:
            continue
        variant = next((v for v in variants if slug(v) == parts[2]), None)
        kind = next((k for k, e in entities.items() if e == parts[3]), None)
        if variant and kind:
            batch = chunk.to_record_batch()
            column = next(n for n in batch.schema.names if n.endswith((":centers", ":positions", ":strips")))
            counts[variant][kind] += sum(len(row or []) for row in batch.column(column).to_pylist())
    return counts


def _viser_messages(recording: bytes) -> tuple[list, list[int]]:
    """The scene messages of a serialised viser recording and its binary buffers' lengths."""
    import msgspec
    import zstandard

    inner = int.from_bytes(recording[:8], "little")
    raw = zstandard.ZstdDecompressor().decompress(recording[8:], max_output_size=inner)
    size = int.from_bytes(raw[:8], "little")
    doc = msgspec.msgpack.decode(raw[8 : 8 + size])
    return doc["messages"], list(doc["binaryBufferLengths"])


def _viser_kinds(recording: bytes) -> dict[str, int]:
    """Bytes of points the frames send to the scene nodes of predictions, reference points (of
    every decoder block) and rays (the nodes' creation holds a placeholder point: not counted)."""
    nodes = {
        "pred": r"/ego/results/1/blocks/\d+/predictions", "refs": r"/ego/results/1/blocks/\d+/reference_points",
        "rays": r"/ego/results/1/rays",
    }  # fmt: skip
    messages, lengths = _viser_messages(recording)
    counts = dict.fromkeys(KINDS, 0)
    for _, message in messages:
        name = message.get("name") or ""
        kinds = [k for k, pattern in nodes.items() if re.fullmatch(pattern, name)]
        kind = kinds[0] if kinds and message.get("type") == "SceneNodeUpdateMessage" else None
        points = (message.get("updates") or {}).get("points") if kind else None
        if isinstance(points, dict) and "__binary_index" in points:
            counts[kind] += lengths[points["__binary_index"]]
    return counts


def _per_variant_files(out: Path, variants, suffix: str, read) -> dict[str, dict[str, int]]:
    return {v: read(next(out.rglob(f"*-{slug(v)}{suffix}")).read_bytes()) for v in variants}


def _viser(out: Path, variants):
    return _per_variant_files(out, variants, ".viser", _viser_kinds)


def _embedded(html: bytes) -> bytes:
    """The recording a single-file HTML export embeds for the viser client."""
    found = re.search(rb'__VISER_EMBED_DATA__\s*=\s*"([A-Za-z0-9+/=]+)"', html)
    assert found, "the page embeds no recording"
    return base64.b64decode(found.group(1))


def _html(out: Path, variants):
    return _per_variant_files(out, variants, ".html", lambda b: _viser_kinds(_embedded(b)))


def _mcap(out: Path, variants) -> dict[str, dict[str, int]]:
    """Cubes of ``/<variant>/predictions``, points of its ``reference_points`` cloud and line
    segments of its ``rays``."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    counts = {v: dict.fromkeys(KINDS, 0) for v in variants}
    with open(next(out.glob("*.mcap")), "rb") as f:
        for _, channel, _, message in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            parts = channel.topic.strip("/").split("/")
            variant = next((v for v in variants if slug(v) == parts[0]), None)
            if variant is None or len(parts) != 2:
                continue
            if parts[1] == "predictions":
                counts[variant]["pred"] += sum(len(e.cubes) for e in message.entities)
            elif parts[1] == "reference_points":
                counts[variant]["refs"] += len(message.data) // message.point_stride
            elif parts[1] == "rays":
                counts[variant]["rays"] += sum(len(p.points) // 2 for e in message.entities for p in e.lines)
    return counts


def _mp4(out: Path, variants, tiny_log=None, runs=None) -> dict[str, dict[str, int]]:
    """Whether each kind is drawn in a variant's video: on the pixels where the inspector's own
    drawing of the first frame changes when the kind is turned off, the video's frame is nearer
    the drawing with it than without (1: drawn, 0: not, or nothing of it to draw)."""
    from inspector.export.video import composite

    inspection, frames = _inspection(tiny_log, runs)
    counts = {}
    for v in variants:
        video = cv2.VideoCapture(str(next(out.glob(f"*-{slug(v)}.mp4"))))
        ok, bgr = video.read()
        video.release()
        assert ok
        shown = bgr[:, :, ::-1].astype(np.int16)
        result = inspection.run(frames[0], v)
        full = composite(frames[0], result, v, DrawOptions()).astype(np.int16)
        counts[v] = {}
        for kind in KINDS:
            without = composite(frames[0], result, v, replace(DrawOptions(), **{kind: False})).astype(np.int16)
            where = np.abs(full - without).max(-1) > 40
            near = np.abs(shown - full)[where].mean() if where.any() else np.inf
            counts[v][kind] = int(bool(where.any()) and near < np.abs(shown - without)[where].mean())
    return counts


def _web(out: Path, variants):
    return _per_variant_files(out / "recordings", variants, ".viser", _viser_kinds)


READERS = {"rrd": _rrd, "viser": _viser, "mp4": _mp4, "web": _web, "mcap": _mcap, "html": _html}


def test_every_format_of_variants_has_a_reader_here():
    assert sorted(READERS) == sorted(OF_VARIANTS)


@pytest.mark.parametrize("fmt", OF_VARIANTS)
def test_every_format_holds_each_variants_predictions_reference_points_and_rays(tiny_log, runs, tmp_path, fmt):
    expected = _expected(tiny_log, runs)
    # What the two variants are made for: the trace draws all three, the truth no rays.
    assert all(expected["traced"][k] > 0 for k in KINDS) and expected["truth"]["pred"] > 0
    assert expected["truth"]["rays"] == 0
    out = tmp_path / "out"
    assert _export(tiny_log, runs, fmt, out) == 0
    extra = {"tiny_log": tiny_log, "runs": runs} if fmt == "mp4" else {}
    held = READERS[fmt](out, list(runs["files"]), **extra)
    for variant, kinds in expected.items():
        for kind, n in kinds.items():
            assert (held[variant][kind] > 0) == (n > 0), (fmt, variant, kind, held[variant][kind], n)
            if fmt in ("rrd", "mcap") and kind != "rays":  # counted exactly (a ray's strip may be split)
                assert held[variant][kind] == n, (fmt, variant, kind)


@pytest.mark.parametrize("fmt", OF_LOGS)
def test_every_format_refuses_to_overwrite_without_force_and_reports_its_rate(tiny_log, runs, tmp_path, fmt, capsys):
    out = tmp_path / "out"
    assert _export(tiny_log, runs, fmt, out) == 0
    said = capsys.readouterr().out
    frames = len(read_log(tiny_log)) * (len(runs["files"]) if FORMATS[fmt].per_variant else 1)
    if FORMATS[fmt].reads == LOGS:
        frames = len(read_log(tiny_log))
    assert re.search(rf"exported {frames} frames in [0-9.]+ s: [0-9.]+ frames/s", said), said
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert before
    assert _export(tiny_log, runs, fmt, out) == 2
    assert "pass --force" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before  # the first export is intact
    assert _export(tiny_log, runs, fmt, out, "--force") == 0


@pytest.mark.parametrize("fmt", OF_LOGS)
def test_every_format_takes_a_range_of_frames(tiny_log, runs, tmp_path, fmt, capsys):
    assert _export(tiny_log, runs, fmt, tmp_path / "out", "--frames", "1:") == 0
    per_variant = len(runs["files"]) if FORMATS[fmt].per_variant and FORMATS[fmt].reads == VARIANTS else 1
    assert f"exported {2 * per_variant} frames in" in capsys.readouterr().out
    assert _export(tiny_log, runs, fmt, tmp_path / "none", "--frames", "3:") == 2
    assert "--frames: " in capsys.readouterr().err and not (tmp_path / "none").exists()


@pytest.mark.parametrize("fmt", OF_LOGS)
def test_every_format_is_atomic(tiny_log, runs, tmp_path, fmt, monkeypatch):
    """An export that fails after its first frame leaves the last complete one as it was, and
    nothing half-written beside it."""
    out = tmp_path / "out"
    assert _export(tiny_log, runs, fmt, out) == 0
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file() and out in p.parents}
    real = tqdm.tqdm.update

    def fail_after_one(bar, n=1):
        real(bar, n)
        if bar.n >= 2:
            raise OSError("disk full")

    monkeypatch.setattr(tqdm.tqdm, "update", fail_after_one)
    with pytest.raises(OSError, match="disk full"):
        _export(tiny_log, runs, fmt, out, "--force")
    after = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file() and out in p.parents}
    assert after == before
    assert not [p for p in tmp_path.rglob("*") if p.name.startswith(".") and out.parent in p.parents]


@pytest.mark.parametrize("fmt", OF_LOGS)
def test_every_format_names_its_files_safely_from_the_log_name(tiny_log, runs, tmp_path, fmt):
    manifest = tiny_log / "manifest.json"
    doc = json.loads(manifest.read_text())
    doc["name"] = "../../escaped"
    manifest.write_text(json.dumps(doc))
    out = tmp_path / "deep" / "er" / "out"
    assert _export(tiny_log, runs, fmt, out, files=False) == 0
    named = [p for p in tmp_path.rglob("*escaped*") if p.is_file()]
    assert all(out in p.parents for p in named)
    if FORMATS[fmt].suffix is not None:  # its files are named from the log's name (a folder's are not)
        assert named


def test_a_viser_recording_holds_every_decoder_block_and_shows_the_last(tiny_log, runs, tmp_path):
    """The scene tree of the viser client (a .viser, the site, an HTML file) switches blocks."""
    assert _export(tiny_log, runs, "viser", tmp_path / "out") == 0
    messages, lengths = _viser_messages(next((tmp_path / "out").glob("*-traced.viser")).read_bytes())
    drawn, visible = set(), {}
    for _, message in messages:
        found = re.fullmatch(r"/ego/results/1/blocks/(\d+)/reference_points", message.get("name") or "")
        if found and message["type"] == "SceneNodeUpdateMessage" and "points" in message["updates"]:
            drawn.add(int(found.group(1)))
        if found and message["type"] == "SetSceneNodeVisibilityMessage":
            visible[int(found.group(1))] = message["visible"]
    assert drawn == {1, 2}  # the trace's two blocks
    assert visible == {1: False, 2: True}
