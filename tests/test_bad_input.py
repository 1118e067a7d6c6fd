"""Bad input everywhere a user hands us a file or a value: every reader either loads it or fails
with one clear line (a UserError), never a traceback or a hang. Property-based (hypothesis):
valid logs and checkpoints are mutated at random."""

from __future__ import annotations

import copy
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from model.checkpoint import save_checkpoint
from model.data.log import read_log
from model.detector.decoder import DETECTOR_KIND, PriorDETR3D
from model.detector.loading import load_detector
from model.errors import UserError
from tests.conftest import small_config, write_tiny_log
from tests.support import BAD_VALUES, HOSTILE_JSON, REPO, SETTINGS, draw_place, json_paths


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    return write_tiny_log(tmp_path_factory.mktemp("pristine") / "tiny", frames=2)


def _load_or_one_line(log: Path) -> None:
    try:
        opened = read_log(log)
        opened.validate_files()
        for frame in opened.frames:
            frame.lidar()
    except UserError as e:
        message = str(e)
        assert message and "\n" not in message, message
        assert "Traceback" not in message


@SETTINGS
@given(data=st.data())
def test_a_mutated_manifest_loads_or_fails_in_one_line(pristine, tmp_path_factory, data):
    log = Path(shutil.copytree(pristine, tmp_path_factory.mktemp("m") / "tiny"))
    doc = json.loads((log / "manifest.json").read_text())
    paths = [p for p, _ in json_paths(doc) if p]
    for _ in range(data.draw(st.integers(1, 3))):
        parent, path = draw_place(data, doc, paths)
        action = data.draw(st.sampled_from(["replace", "delete", "duplicate"]))
        try:
            if action == "delete":
                del parent[path[-1]]
            elif action == "duplicate" and isinstance(parent, list):
                parent.append(parent[path[-1]])
            else:
                parent[path[-1]] = copy.deepcopy(data.draw(BAD_VALUES))  # later mutations stay in doc
        except (KeyError, IndexError, TypeError):
            continue  # an earlier mutation removed this place
        paths = [p for p, _ in json_paths(doc) if p]
    (log / "manifest.json").write_text(json.dumps(doc))
    _load_or_one_line(log)


@SETTINGS
@given(data=st.data())
def test_hostile_json_anywhere_in_a_manifest_fails_in_one_line(pristine, tmp_path_factory, data):
    log = Path(shutil.copytree(pristine, tmp_path_factory.mktemp("j") / "tiny"))
    doc = json.loads((log / "manifest.json").read_text())
    parent, path = draw_place(data, doc, [p for p, _ in json_paths(doc) if p])
    parent[path[-1]] = "@@HOSTILE@@"
    (log / "manifest.json").write_text(json.dumps(doc).replace('"@@HOSTILE@@"', data.draw(HOSTILE_JSON)))
    _load_or_one_line(log)


def test_hostile_json_is_refused_by_name(tmp_path):
    from model.jsonio import MAX_DEPTH, parse_json

    for text, expected in [
        ('{"K": ' + "7" * 5000 + "}", "4300 digits"),
        ("[" * 5000 + "]" * 5000, "nested deeper"),
        ('{"a": ' * (MAX_DEPTH + 1) + "0" + "}" * (MAX_DEPTH + 1), "a.a.a"),
        ('{"rig": {"name": "\\ud800"}}', "rig.name: not valid Unicode text"),
        ('{"\\udc00": 1}', "(top level): not valid Unicode text"),
        (b"\xff\xfe{}", "not UTF-8"),
    ]:
        with pytest.raises(UserError) as e:
            parse_json(text, tmp_path / "x.json")
        assert expected in str(e.value) and str(e.value).startswith(str(tmp_path / "x.json")), str(e.value)
        assert "\n" not in str(e.value)
    assert parse_json('{"a": [1, {"b": "ok"}]}', "x.json") == {"a": [1, {"b": "ok"}]}


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda d: d["rig"].pop("T_ego_lidar"), "rig.T_ego_lidar"),
        (lambda d: d.update(source="a string"), "source"),
        (lambda d: d.update(source=None), "source"),
        (lambda d: d.update(name={"a": 1}), "name"),
    ],
)
def test_manifest_fields_of_the_wrong_kind_are_refused(pristine, tmp_path, edit, field):
    log = Path(shutil.copytree(pristine, tmp_path / "tiny"))
    doc = json.loads((log / "manifest.json").read_text())
    assert any(fr.get("lidar") for fr in doc["frames"])  # the tiny log has lidar sweeps
    edit(doc)
    (log / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(UserError, match=f"manifest.json: {field}: expected"):
        read_log(log)


@SETTINGS
@given(data=st.data())
def test_truncated_or_replaced_files_fail_in_one_line(pristine, tmp_path_factory, data):
    log = Path(shutil.copytree(pristine, tmp_path_factory.mktemp("f") / "tiny"))
    files = sorted(p for p in log.rglob("*") if p.is_file())
    target = data.draw(st.sampled_from(files))
    raw = target.read_bytes()
    how = data.draw(st.sampled_from(["truncate", "empty", "garbage", "other-image"]))
    if how == "truncate":
        target.write_bytes(raw[: data.draw(st.integers(0, max(0, len(raw) - 1)))])
    elif how == "empty":
        target.write_bytes(b"")
    elif how == "garbage":
        target.write_bytes(data.draw(st.binary(min_size=1, max_size=256)))
    else:  # an image of the wrong size where a camera image belongs
        import cv2

        target.write_bytes(cv2.imencode(".jpg", np.zeros((7, 9, 3), np.uint8))[1].tobytes())
    _load_or_one_line(log)


def test_duplicate_camera_names_are_refused_in_one_line(pristine, tmp_path):
    log = Path(shutil.copytree(pristine, tmp_path / "tiny"))
    doc = json.loads((log / "manifest.json").read_text())
    doc["rig"]["cameras"][1]["name"] = doc["rig"]["cameras"][0]["name"]
    (log / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(UserError) as e:
        read_log(log)
    assert "\n" not in str(e.value)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("ckpt")
    torch.manual_seed(0)
    save_checkpoint(
        folder / "detector", DETECTOR_KIND, small_config("none"), PriorDETR3D(small_config("none")).state_dict()
    )
    return folder


@SETTINGS
@given(data=st.data())
def test_corrupt_or_mismatched_checkpoints_fail_in_one_line(checkpoint, tmp_path_factory, data):
    folder = Path(shutil.copytree(checkpoint, tmp_path_factory.mktemp("c") / "ckpt"))
    which = data.draw(st.sampled_from(["detector.safetensors", "detector.json"]))
    target = folder / which
    raw = target.read_bytes()
    how = data.draw(st.sampled_from(["truncate", "garbage", "flip", "config"]))
    if how == "truncate":
        target.write_bytes(raw[: data.draw(st.integers(0, len(raw) - 1))])
    elif how == "garbage":
        target.write_bytes(data.draw(st.binary(max_size=512)))
    elif how == "flip":
        i = data.draw(st.integers(0, len(raw) - 1))
        target.write_bytes(raw[:i] + bytes([raw[i] ^ 0xFF]) + raw[i + 1 :])
    else:
        doc = json.loads((folder / "detector.json").read_text())
        key = data.draw(st.sampled_from(sorted(doc["config"])))
        doc["config"][key] = copy.deepcopy(data.draw(BAD_VALUES))
        (folder / "detector.json").write_text(json.dumps(doc))
    try:
        load_detector(folder / "detector")
    except UserError as e:
        assert "\n" not in str(e), str(e)


@pytest.mark.parametrize(
    "field, value", [("embed_dim", 65536), ("ffn_dim", 65536), ("num_queries", 65536), ("num_layers", 65536)]
)
def test_a_config_that_asks_for_a_huge_model_is_refused_before_allocating(checkpoint, tmp_path, field, value):
    import resource

    folder = Path(shutil.copytree(checkpoint, tmp_path / "ckpt"))
    doc = json.loads((folder / "detector.json").read_text())
    doc["config"][field] = value
    (folder / "detector.json").write_text(json.dumps(doc))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(UserError) as e:
        load_detector(folder / "detector")
    assert "\n" not in str(e.value) and ("num_layers" in str(e.value) or "does not fit" in str(e.value))
    # The model is built on the meta device first: a few GB would show in the peak RSS.
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 500_000  # KiB


TRAIN_FEAT = ["train", "--priors", "feat", "--logs", "sample_logs", "--out", "x"]


@pytest.mark.parametrize(
    "args",
    [
        ["synth", "--preset", "nope", "--out", "x"],
        ["synth", "--preset", "train", "--logs", "-3", "--out", "x"],
        ["inspect", "/no/such/folder", "--port", "1"],
        ["eval", "--checkpoint", "/no/such/ckpt", "--logs", "sample_logs"],
        ["export", "sample_logs", "--format", "gif", "--out", "x"],
        ["train", "--priors", "feat,query", "--logs", "sample_logs", "--out", "x"],
        ["train", "--priors", "feat,loc", "--logs", "sample_logs", "--out", "x", "--max-rays", "0"],
        ["train", "--priors", "feat,loc", "--logs", "sample_logs", "--out", "x", "--max-logs", "-1"],
        ["train", "--priors", "feat,loc", "--logs", "sample_logs", "--out", "x", "--spare-radius", "2,0"],
        [*TRAIN_FEAT, "--spare-suppressed", "--spare-radius", "2"],
        [*TRAIN_FEAT, "--spare-suppressed", "--spare-radius", "a,b"],
        ["info", "/no/such/log"],
    ],
)
def test_bad_flags_exit_2_with_one_line_and_no_traceback(args, tmp_path):
    cmd = [sys.executable, "-m", "inspector.cli", *args]
    done = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("priorlens") and ": error:" in line]
    assert len(errors) == 1 and errors[0] == lines[-1], done.stderr  # argparse's usage may come first


def test_damaged_images_are_refused_and_the_decoders_print_nothing(pristine, tmp_path, capfd):
    from model.data.codecs import read_jpeg, read_png16

    log = Path(shutil.copytree(pristine, tmp_path / "tiny"))
    jpeg = sorted(log.rglob("*.jpg"))[0]
    png = sorted(log.rglob("*.png"))[0]
    assert read_jpeg(jpeg).ndim == 3 and read_png16(png).ndim == 2
    raw = jpeg.read_bytes()
    middle = len(raw) // 2
    jpeg.write_bytes(raw[:middle] + bytes([raw[middle] ^ 0xFF, 0xFF, 0xD9]) + raw[middle + 3 :])
    raw = png.read_bytes()
    png.write_bytes(raw[:40] + bytes([raw[40] ^ 0xFF]) + raw[41:])
    for path, read in ((jpeg, read_jpeg), (png, read_png16)):
        with pytest.raises(UserError, match=f"{path.name}: (JPEG|PNG) (is damaged|does not decode)"):
            read(path)
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # libjpeg's, libpng's and OpenCV's warnings are caught
    done = subprocess.run(
        [sys.executable, "-m", "inspector.cli", "info", str(log)], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr


NPY_SHAPES = st.one_of(
    st.tuples(st.integers(-5, 2**62), st.sampled_from([3, 4])),
    st.lists(st.integers(-(2**40), 2**62), max_size=4).map(tuple),
    st.just((2**31, 2**31)),
)
NPY_DTYPES = st.sampled_from(["<f4", "<f2", ">f4", "|O", "<c16", "<f8", "|u1", "x", "<U9", "V8", "[('a', '<f4')]"])


@SETTINGS
@given(shape=NPY_SHAPES, descr=NPY_DTYPES, fortran=st.booleans(), body=st.binary(max_size=256), raw=st.booleans())
def test_hostile_npy_headers_fail_in_one_line_without_allocating(tmp_path_factory, shape, descr, fortran, body, raw):
    import resource

    from model.data.codecs import read_lidar

    quoted = descr if descr.startswith("[") else repr(descr)
    header = f"{{'descr': {quoted}, 'fortran_order': {fortran}, 'shape': {shape!r}, }}"
    if raw:  # a header that need not even be a dict
        header = header[: len(header) // 2]
    text = header.encode("latin1") + b" " * (63 - (len(header) + 10) % 64) + b"\n"
    path = tmp_path_factory.mktemp("npy") / "sweep.npy"
    path.write_bytes(b"\x93NUMPY\x01\x00" + len(text).to_bytes(2, "little") + text + body)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    try:
        points = read_lidar(path)
        assert (
            points.ndim == 2 and points.shape[1] == 4 and points.nbytes <= 3 * len(body)
        )  # float16 [P, 3] becomes float32 [P, 4]
    except UserError as e:
        assert "\n" not in str(e) and str(e).startswith(str(path)), str(e)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 200_000  # KiB


ANY_TEXT = st.text(st.characters(codec=None, exclude_categories=()), max_size=300)


@SETTINGS
@given(name=st.one_of(ANY_TEXT, st.sampled_from(["..", "../../x", "/etc/passwd", "a/../../b", ".hidden", "\x00"])))
def test_any_name_from_a_file_becomes_one_safe_component_inside_out(name):
    from inspector.export.formats import FORMATS, INDEX, output_paths
    from model.naming import MAX_STEM, safe_name

    stem = safe_name(name)
    assert stem and len(stem) <= MAX_STEM and not stem.startswith(".") and stem.isascii() and stem.isprintable()
    assert "/" not in stem and "\\" not in stem and stem not in (".", "..")
    out = Path("/srv/out")
    for fmt in (f.name for f in FORMATS.values() if f.reads != INDEX):
        for path in output_paths(fmt, [name], ["feat,loc,query", "none"], out):
            assert path == out or path.parent == out, path


SYMLINK_AIMS = st.sampled_from(
    ["fifo", "/dev/zero", "/dev/urandom", "/dev/null", "outside", "folder", "dangling", "loop"]
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(aim=SYMLINK_AIMS, which=st.sampled_from(["image", "depth", "lidar"]), hops=st.integers(1, 3))
def test_symlinks_out_of_the_log_or_to_special_files_fail_in_one_line(pristine, tmp_path_factory, aim, which, hops):
    import os

    root = tmp_path_factory.mktemp("s")
    log = Path(shutil.copytree(pristine, root / "tiny"))
    doc = json.loads((log / "manifest.json").read_text())
    frame = doc["frames"][0]
    rel = {"image": next(iter(frame["images"].values())), "depth": next(iter(frame.get("depth", {}).values()), None)}
    rel["lidar"] = frame.get("lidar")
    if rel[which] is None:
        return
    victim = log / rel[which]
    if aim == "fifo":
        os.mkfifo(log / "fifo")
        target = log / "fifo"
    elif aim == "outside":
        target = root / victim.name
        target.write_bytes(victim.read_bytes())
    elif aim == "folder":
        target = log / "images"
    elif aim == "dangling":
        target = log / "nothing-here"
    elif aim == "loop":
        target = victim.with_name("loop")
        target.symlink_to(victim)
    else:
        target = Path(aim)
    victim.unlink()
    for k in range(hops - 1):  # a chain of links inside the log
        hop = log / f"hop{k}"
        hop.symlink_to(target)
        target = hop
    victim.symlink_to(target)
    opened = read_log(log)
    with pytest.raises(UserError) as e:
        opened.validate_files()
    assert "\n" not in str(e.value) and victim.name in str(e.value), str(e.value)
