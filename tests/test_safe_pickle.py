"""The allow-list unpickler: the real mmdetection3d info file reads; a pickle that names any other
callable (``os.system``, ``builtins.eval``, ``subprocess.Popen``) is refused in one line and
nothing it asks for runs; object arrays, damaged files and special files are one line too."""

from __future__ import annotations

import os
import pickle
import pickletools

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from model.errors import UserError
from model.safe_pickle import load_pickle
from tests.support import INFO, SETTINGS, PickledCall


@pytest.mark.skipif(not INFO.is_file(), reason="the real keyframe is not in ../shared/data")
def test_the_real_mmdet3d_info_file_reads_as_plain_data():
    doc = load_pickle(INFO)
    assert doc["metainfo"]["info_version"] == "1.1" and len(doc["data_list"]) == 1
    sample = doc["data_list"][0]
    assert len(sample["instances"]) == 69 and set(sample["images"]) >= {"CAM_FRONT", "CAM_BACK"}
    assert isinstance(sample["instances"][0]["num_lidar_pts"], np.integer)


@pytest.mark.parametrize(
    "call",
    [
        lambda marker: PickledCall(os.system, f"touch {marker}"),
        lambda marker: PickledCall(eval, f"open({str(marker)!r}, 'w')"),
        lambda marker: PickledCall(exec, f"open({str(marker)!r}, 'w')"),
        lambda marker: PickledCall(__import__("subprocess").Popen, ["touch", str(marker)]),
        lambda marker: PickledCall(getattr, PickledCall(__import__, "os"), "system"),
        lambda marker: PickledCall(np.load, str(marker)),  # numpy, but not an allowed name
    ],
)
def test_a_pickle_that_calls_anything_else_is_refused_and_nothing_runs(tmp_path, call):
    marker = tmp_path / "ran"
    path = tmp_path / "info.pkl"
    path.write_bytes(pickle.dumps({"data_list": [{"token": "x", "payload": call(marker)}]}, protocol=2))
    with pytest.raises(UserError, match="not on the allow-list") as e:
        load_pickle(path)
    assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)
    assert not marker.exists()


def test_an_object_array_is_refused(tmp_path):
    path = tmp_path / "info.pkl"
    path.write_bytes(pickle.dumps({"a": np.array([{"x": 1}], dtype=object)}))
    with pytest.raises(UserError, match="refused") as e:
        load_pickle(path)
    assert "\n" not in str(e.value)


def _dtype_state_at(raw: bytes) -> int:
    """The offset of the flags byte of the first pickled dtype state in ``raw`` (its elsize -1 and
    alignment -1, then the flags)."""
    ops = list(pickletools.genops(raw))
    for k in range(len(ops) - 2):
        if [(o.name, arg) for o, arg, _ in ops[k : k + 2]] == [("BININT", -1)] * 2 and ops[k + 2][0].name == "BININT1":
            return ops[k + 2][2] + 1
    raise AssertionError("no dtype state in the pickle")


@pytest.mark.parametrize("flags", [1, 3, 63])
def test_a_dtype_whose_pickled_flags_are_not_its_own_is_refused(tmp_path, flags):
    """numpy's own dtype state would take these flags (1: it holds object references, and numpy
    would read the array's bytes as pointers); the reader takes only a dtype's own state."""
    for protocol in (2, 4):
        raw = bytearray(pickle.dumps({"a": np.array([1.0, 2.0])}, protocol=protocol))
        at = _dtype_state_at(bytes(raw))
        assert raw[at - 1] == ord("K") and raw[at] == np.dtype("f8").__reduce__()[2][-1]
        raw[at] = flags
        path = tmp_path / f"flags{flags}-{protocol}.pkl"
        path.write_bytes(bytes(raw))
        with pytest.raises(UserError, match="dtype float64 whose pickled state is not its own") as e:
            load_pickle(path)
        assert "\n" not in str(e.value)


class _ShortArray:
    """Pickles as numpy pickles an array of four float64, with the bytes of three."""

    def __reduce__(self):
        state = (1, (4,), np.dtype("f8"), False, bytes(24))
        return np.ndarray.__reduce__(np.zeros(1))[0], (np.ndarray, (0,), b"b"), state


def test_an_array_is_made_only_from_its_checked_state(tmp_path):
    """numpy.ndarray called by the pickle itself, and an array state whose bytes do not fill its
    shape, are refused in one line; one array shared many times reads once."""
    calls = [
        (b"\x80\x04cnumpy\nndarray\n(K\x01\x85X\x01\x00\x00\x00OC\x08AAAAAAAAtR.", "not a readable pickle"),
    ]
    short = pickle.dumps(_ShortArray(), protocol=4)
    calls.append((short, "with 24 bytes of float64"))
    for k, (data, said) in enumerate(calls):
        path = tmp_path / f"call{k}.pkl"
        path.write_bytes(data)
        with pytest.raises(UserError, match=said) as e:
            load_pickle(path)
        assert "\n" not in str(e.value)
    shared = [np.eye(3)] * 1000
    path = tmp_path / "shared.pkl"
    path.write_bytes(pickle.dumps({"a": shared, "b": (shared[0], [shared[0]])}, protocol=4))
    back = load_pickle(path)
    assert all(a is back["a"][0] for a in back["a"]) and back["b"][0] is back["a"][0]
    assert np.array_equal(back["b"][1][0], np.eye(3))


def test_numeric_arrays_and_plain_containers_read_back(tmp_path):
    value = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": [1, 2.5, True, None, "x", b"\x00"], "c": (1,)}
    for protocol in (2, 4, 5):
        path = tmp_path / f"ok{protocol}.pkl"
        path.write_bytes(pickle.dumps(value, protocol=protocol))
        back = load_pickle(path)
        assert np.array_equal(back["a"], value["a"]) and back["a"].dtype == np.float32
        assert back["b"] == value["b"] and back["c"] == (1,)


@pytest.mark.parametrize("target", ["fifo", "/dev/zero", "/dev/urandom"])
def test_a_special_file_is_refused_without_hanging(tmp_path, target):
    path = tmp_path / "info.pkl"
    if target == "fifo":
        os.mkfifo(path)
    else:
        path.symlink_to(target)
    with pytest.raises(UserError, match="not a regular file"):
        load_pickle(path)


def test_nesting_deeper_than_the_limit_is_refused(tmp_path):
    deep: list = []
    for _ in range(100):
        deep = [deep]
    path = tmp_path / "deep.pkl"
    path.write_bytes(pickle.dumps(deep))
    with pytest.raises(UserError, match="nested deeper"):
        load_pickle(path)


@SETTINGS
@given(data=st.data())
def test_a_damaged_pickle_reads_or_fails_in_one_line(tmp_path_factory, data):
    """Truncated, flipped or spliced bytes of a valid info-like pickle (500 cases)."""
    value = {"data_list": [{"token": "t", "ego2global": np.eye(4), "instances": [{"bbox_3d": [1.0] * 7}]}]}
    raw = bytearray(pickle.dumps(value, protocol=data.draw(st.sampled_from([2, 4]))))
    for _ in range(data.draw(st.integers(1, 3))):
        kind = data.draw(st.sampled_from(["cut", "flip", "splice"]))
        at = data.draw(st.integers(0, max(0, len(raw) - 1)))
        if kind == "cut":
            raw = raw[:at]
        elif kind == "flip" and raw:
            raw[at] ^= data.draw(st.integers(1, 255))
        else:
            splice = [b"cos\nsystem\n", b"c__builtin__\neval\n", b"\x80\x05", b"R", b"."]
            raw[at:at] = data.draw(st.sampled_from(splice))
    path = tmp_path_factory.mktemp("p") / "info.pkl"
    path.write_bytes(bytes(raw))
    try:
        load_pickle(path)
    except UserError as e:
        assert str(e).startswith(str(path)) and "\n" not in str(e)


def test_the_allow_list_names_only_what_the_real_file_needs():
    """The real file's globals are a subset of the allow-list (read without running it)."""
    if not INFO.is_file():
        pytest.skip("the real keyframe is not in ../shared/data")
    from model.safe_pickle import ALLOWED

    named = {tuple(arg.split(" ")) for op, arg, _ in pickletools.genops(INFO.read_bytes()) if op.name == "GLOBAL"}
    assert named <= set(ALLOWED)
