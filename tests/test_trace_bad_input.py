"""Hostile trace files: any mutation of a valid one, in its JSON header or its tensors, is read or
refused in one line that names the file, never a traceback (property-based, like the log
reader's); what is read can be drawn."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from safetensors.numpy import save

from model.data.log import read_log
from model.detector.results import TraceDetector
from model.detector.trace_file import HEADER_KEY, read_trace_file
from model.errors import UserError
from tests.test_bad_input import SETTINGS
from tests.test_nuscenes_bad_input import _mutate
from tests.test_trace_file import _tiny_trace


@pytest.fixture(scope="module")
def valid(tmp_path_factory):
    from safetensors.numpy import load

    from tests.conftest import write_tiny_log

    tmp = tmp_path_factory.mktemp("traces")
    log = read_log(write_tiny_log(tmp / "tiny", frames=2))
    path = _tiny_trace(tmp / "valid.safetensors", log)
    data = path.read_bytes()
    n = int.from_bytes(data[:8], "little")
    header = json.loads(json.loads(data[8 : 8 + n])["__metadata__"][HEADER_KEY])
    return log, header, load(data)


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
            _mutate(header, data, 1)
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
