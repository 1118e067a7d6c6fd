"""Hostile trace files: any mutation of a valid one, in its JSON header or its tensors, is read or
refused in one line that names the file, never a traceback (property-based, like the log
reader's); what is read can be drawn."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from safetensors.numpy import save

from model.data.log import read_log
from model.detector.results import TraceDetector
from model.detector.trace_file import HEADER_KEY, read_trace_file
from model.errors import UserError
from tests.support import REPO, SETTINGS, SHIPPED, assert_one_line, damaged, hostile_text, mutate_json, write_tiny_trace


@pytest.fixture(scope="module")
def valid(tmp_path_factory):
    from safetensors.numpy import load

    from tests.conftest import write_tiny_log

    tmp = tmp_path_factory.mktemp("traces")
    log = read_log(write_tiny_log(tmp / "tiny", frames=2))
    path = write_tiny_trace(tmp / "valid.safetensors", log)
    data = path.read_bytes()
    n = int.from_bytes(data[:8], "little")
    header = json.loads(json.loads(data[8 : 8 + n])["__metadata__"][HEADER_KEY])
    return log, header, load(data)


@pytest.fixture(scope="module")
def pristine_bytes(valid) -> bytes:
    _, header, tensors = valid
    return save(tensors, metadata={HEADER_KEY: json.dumps(header)})


def _bad_tensor(data, value: np.ndarray) -> np.ndarray:
    """``value`` broken one way: another shape, dtype or content."""
    kind = data.draw(st.sampled_from(["drop_dim", "add_dim", "resize", "nan", "inf", "huge", "negative", "ints",
                                      "floats", "empty"]))  # fmt: skip
    if kind == "drop_dim":
        if value.ndim > 1:
            return value.reshape(-1)
        return value.reshape(-1)[:1].reshape(()) if value.size else value[None]
    if kind == "add_dim":
        return value[None]
    if kind == "resize":
        axis = data.draw(st.integers(0, max(value.ndim - 1, 0)))
        n = data.draw(st.integers(0, 5))
        return np.resize(value, tuple(n if i == axis else d for i, d in enumerate(value.shape)))
    if kind in ("nan", "inf", "huge", "negative") and value.size:
        out = value.astype(np.float32).copy()
        out.flat[data.draw(st.integers(0, value.size - 1))] = {"nan": np.nan, "inf": np.inf, "huge": 1e30,
                                                               "negative": -5.0}[kind]  # fmt: skip
        return out
    if kind == "ints":
        with np.errstate(invalid="ignore"):  # an earlier mutation may have left a NaN: any int will do
            return value.astype(np.int64)
    if kind == "floats":
        return value.astype(np.float64)
    return np.zeros((0,) * value.ndim, value.dtype)


@SETTINGS
@given(data=st.data())
def test_a_mutated_trace_file_is_read_or_fails_in_one_line(valid, tmp_path_factory, data):
    log, pristine_header, pristine = valid
    header, tensors = copy.deepcopy(pristine_header), {k: v.copy() for k, v in pristine.items()}
    for _ in range(data.draw(st.integers(1, 3))):
        where = data.draw(st.sampled_from(["header", "tensor", "drop", "rename", "add"]))
        names = sorted(tensors)
        if where == "header":
            mutate_json(header, data, 1)
        elif where == "tensor" and names:
            name = data.draw(st.sampled_from(names))
            tensors[name] = _bad_tensor(data, tensors[name])
        elif where == "drop" and names:
            del tensors[data.draw(st.sampled_from(names))]
        elif where == "rename" and names:
            name = data.draw(st.sampled_from(names))
            new = data.draw(st.sampled_from(["7.reference", "0.colour", "reference", "1.uv", "0.T_ego_trace"]))
            tensors[new] = tensors.pop(name)
        elif where == "add":
            field = data.draw(
                st.sampled_from(["uv", "valid", "weights", "origin_kind", "origin_camera", "T_ego_trace"])
            )
            tensors[f"{data.draw(st.integers(0, 1))}.{field}"] = np.zeros(
                data.draw(st.sampled_from([(2, 2, 3, 2), (2, 2, 3), (2, 3, 2, 3), (3,), (4, 4)])), np.float32
            )
    path = tmp_path_factory.mktemp("t") / "trace.safetensors"
    path.write_bytes(save(tensors, metadata={HEADER_KEY: json.dumps(header)}))
    try:
        detector = TraceDetector(read_trace_file(path), [log])
    except UserError as e:
        message = str(e)
        assert message.startswith(str(path)) and "\n" not in message, message
        return
    for frame in log.frames:  # what was read is drawable: every layer's fields, every camera
        outputs, trace = detector.forward_frame(None, None, trace="full", frame=frame)
        assert len(outputs) == len(trace.layers) == detector.num_layers
        for layer in trace.layers:
            assert layer.boxes.shape == (len(trace.origins), 7)
            assert layer.uv is None or layer.uv.shape[:2] == (len(frame.rig.cameras), len(trace.origins))


def test_a_file_that_is_not_safetensors_fails_in_one_line(tmp_path):
    for content in (b"", b"\x08\x00\x00\x00\x00\x00\x00\x00{}", b"\xff" * 64, b"\x02\x00\x00\x00\x00\x00\x00\x00{}"):
        path = tmp_path / "t.safetensors"
        path.write_bytes(content)
        with pytest.raises(UserError) as e:
            read_trace_file(path)
        assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)


def test_a_bfloat16_tensor_or_a_float64_beyond_float32_fails_in_one_line(valid, tmp_path):
    import torch
    from safetensors.torch import save as save_torch

    log, header, tensors = valid
    meta = {HEADER_KEY: json.dumps(header)}
    as_torch = {k: torch.from_numpy(v.copy()) for k, v in tensors.items()}
    cases = {
        "bf16": ({**as_torch, "0.scores": as_torch["0.scores"].bfloat16()}, "tensor dtype"),
        "huge": ({**as_torch, "0.reference": torch.full_like(as_torch["0.reference"], 1e300, dtype=torch.float64)},
                 "0.reference: expected finite float32"),
    }  # fmt: skip
    for name, (content, expected) in cases.items():
        path = tmp_path / f"{name}.safetensors"
        path.write_bytes(save_torch(content, metadata=meta))
        with pytest.raises(UserError) as e:
            read_trace_file(path)
        assert str(e.value).startswith(str(path)) and expected in str(e.value) and "\n" not in str(e.value)


def _read_or_one_line(path, log) -> None:
    """Read the trace file ``path`` as the inspector does: one :class:`UserError` line, or a trace
    that is drawn (every layer, every camera) without a warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing, numpy's RuntimeWarnings included, may reach the terminal
        try:
            detector = TraceDetector(read_trace_file(path), [log])
        except UserError as e:
            assert_one_line(e, path)
            return
        for frame in log.frames:
            outputs, trace = detector.forward_frame(None, None, trace="full", frame=frame)
            assert len(outputs) == len(trace.layers) == detector.num_layers
            assert all(np.isfinite(layer.boxes.numpy()).all() for layer in trace.layers)


#: Keys a hostile trace adds to its header's objects (a frame id's fields among them).
TRACE_KEYS = ["sample_token", "log", "frame", "detector", "version", "units", "classes", "cameras", "frames"]


@SETTINGS
@given(data=st.data())
def test_a_trace_file_with_hostile_json_or_damaged_bytes_is_read_or_fails_in_one_line(
    valid, pristine_bytes, tmp_path_factory, data
):
    log, header, tensors = valid
    n = 8 + int.from_bytes(pristine_bytes[:8], "little")  # where the safetensors header ends
    target = data.draw(st.sampled_from(["trace header", "safetensors header", "bytes"]))
    if target == "trace header":
        raw = save(tensors, metadata={HEADER_KEY: hostile_text(header, data, TRACE_KEYS)})
    elif target == "safetensors header":
        keys = ["__metadata__", "dtype", "shape", "data_offsets", HEADER_KEY]
        text = hostile_text(json.loads(pristine_bytes[8:n]), data, keys).encode()
        raw = len(text).to_bytes(8, "little") + text + pristine_bytes[n:]
    else:
        raw = damaged(pristine_bytes, data, focus=n)
    path = tmp_path_factory.mktemp("t") / "trace.safetensors"
    path.write_bytes(raw)
    _read_or_one_line(path, log)


def _frame_edit(i: int, field: str, value):
    return lambda h: h["frames"][i].__setitem__(field, value)


@pytest.mark.parametrize(
    "edit, expected",
    [
        (lambda h: h.update(version=True), "version: expected 1, got True"),
        (lambda h: h.update(version=1.0), "version: expected 1, got 1.0"),
        (lambda h: h.update(version="1"), "version: expected 1, got '1'"),
        (_frame_edit(0, "sample_token", ["a", "b"]), "frames[0].sample_token: expected a token"),
        (_frame_edit(0, "sample_token", {"a": 1}), "frames[0].sample_token: expected a token"),
        (_frame_edit(1, "sample_token", 7), "frames[1].sample_token: expected a token"),
        (_frame_edit(1, "frame", True), "frames[1].frame: expected a frame index"),
        (_frame_edit(1, "frame", 10**30), "frames[1].frame: expected a frame index"),
        (_frame_edit(0, "log", ["tiny"]), "frames[0].log: expected a log name"),
        (lambda h: h["frames"].__setitem__(0, {}), "frames[0]: expected {sample_token} or {log, frame}"),
        (lambda h: h.update(detector=["x"]), "detector: expected a string of at most 1000 characters"),
        (lambda h: h.update(detector="x" * 5000), "detector: expected a string of at most 1000 characters"),
        (lambda h: h["conventions"].update(units=3), "conventions.units: expected a string"),
        (lambda h: h["conventions"].update(frame=["ego"]), "conventions.frame: expected one of ego, sensor"),
        (lambda h: h.update(cameras=["CAM_FRONT", 7]), "cameras: expected a list of 1 to 32 distinct camera names"),
        (lambda h: h.update(classes=["car"] * 1001), "classes: expected a list of class names (1 to 1000)"),
        (lambda h: h.update(classes=[["car"]]), "classes: expected a list of class names"),
    ],
)
def test_a_trace_header_field_of_the_wrong_kind_is_refused_by_name(valid, tmp_path, edit, expected):
    log, pristine, tensors = valid
    header = copy.deepcopy(pristine)
    edit(header)
    path = tmp_path / "trace.safetensors"
    path.write_bytes(save(tensors, metadata={HEADER_KEY: json.dumps(header)}))
    with pytest.raises(UserError) as e:
        TraceDetector(read_trace_file(path), [log])
    assert_one_line(e.value, path)
    assert f"metadata.{HEADER_KEY}.{expected}" in str(e.value), str(e.value)


@pytest.mark.parametrize(
    "where, text, expected",
    [
        ("trace header", "[" * 2500 + "]" * 2500, "nested deeper than 32 levels"),
        ("trace header", '{"a":' * 40 + "0" + "}" * 40, "detector.a.a.a"),
        ("trace header", "9" * 5000, "4300 digits"),
        ("trace header", '"\\udc00"', "detector: not valid Unicode text"),
        ("safetensors header", "[" * 2500 + "]" * 2500, "safetensors header: not valid JSON (nested deeper"),
        ("safetensors header", "9" * 5000, "safetensors header: not valid JSON"),
    ],
)
def test_hostile_json_in_either_header_is_refused_in_one_line(valid, pristine_bytes, tmp_path, where, text, expected):
    log, header, tensors = valid
    if where == "trace header":
        raw = save(tensors, metadata={HEADER_KEY: json.dumps({**header, "detector": "@@"}).replace('"@@"', text)})
    else:
        n = 8 + int.from_bytes(pristine_bytes[:8], "little")
        head = json.dumps({**json.loads(pristine_bytes[8:n]), "extra": "@@"}).replace('"@@"', text).encode()
        raw = len(head).to_bytes(8, "little") + head + pristine_bytes[n:]
    path = tmp_path / "trace.safetensors"
    path.write_bytes(raw)
    with pytest.raises(UserError) as e:
        read_trace_file(path)
    assert_one_line(e.value, path)
    assert expected in str(e.value), str(e.value)


#: Runs ``inspector.cli.main`` on each argument list of argv[1] (JSON) and prints each exit status
#: and what it wrote to stderr: the command line's path, in a process the test can time out.
CLI_RUNS = """
import contextlib, io, json, sys
from inspector.cli import main
out = []
for args in json.loads(sys.argv[1]):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = main(args)
    out.append([args, rc, err.getvalue()])
print(json.dumps(out))
"""


def test_fifos_devices_and_folders_are_refused_by_the_trace_and_results_readers_without_hanging(
    valid, pristine_bytes, tmp_path
):
    """Each is one line and exit status 2, at once: nothing blocks on a FIFO or reads /dev/zero
    until memory runs out (the process is killed after 60 s, which fails the test)."""
    log, _, _ = valid
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "folder").mkdir()
    targets = [tmp_path / "fifo", tmp_path / "folder", "/dev/zero", "/dev/urandom"]
    for name in ("fifo", "folder", "/dev/zero", "/dev/urandom"):
        link = tmp_path / f"link-to-{name.strip('/').replace('/', '-')}"
        link.symlink_to(tmp_path / name if "/" not in name else name)
        targets.append(link)
    runs = []
    for target in targets:
        runs.append(["inspect", str(log.path), "--checkpoints", str(SHIPPED), "--port", "0",
                     "--traces", f"t={target}"])  # fmt: skip
        runs.append(["eval", "--results", str(target), "--logs", str(log.path)])
    done = subprocess.run(
        [sys.executable, "-c", CLI_RUNS, json.dumps(runs)], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    for args, rc, err in json.loads(done.stdout):
        target = args[-1].removeprefix("t=") if args[0] == "inspect" else args[2]
        assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, (args, err)
        assert err.startswith(f"priorlens: error: {target}: ") and "not a regular file" in err, (args, err)
