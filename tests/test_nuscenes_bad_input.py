"""Hostile nuScenes results files: any mutation of a valid one is read or refused in one line that
names the file, never a traceback (property-based, like the log reader's tests)."""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from model.data.log import read_log
from model.data.nuscenes.results import read_results, sample_tokens
from model.errors import UserError
from tests.support import SETTINGS, assert_one_line, damaged, hostile_text, mutate_json, truth_as_results


@pytest.fixture(scope="module")
def valid(tiny_log_module):
    log = read_log(tiny_log_module)
    return log, truth_as_results(log)


@pytest.fixture(scope="module")
def tiny_log_module(tmp_path_factory):
    from tests.conftest import write_tiny_log

    return write_tiny_log(tmp_path_factory.mktemp("results") / "tiny", frames=2)


#: Keys a hostile results file adds to its objects (a box's optional fields among them).
RESULT_KEYS = ["sample_token", "velocity", "attribute_name", "meta", "results", "use_camera", "detection_score"]


@SETTINGS
@given(data=st.data())
def test_a_hostile_or_damaged_results_file_is_read_or_fails_in_one_line(valid, tmp_path_factory, data):
    log, pristine = valid
    raw = hostile_text(pristine, data, RESULT_KEYS).encode()
    if data.draw(st.integers(0, 3)) == 0:
        raw = damaged(raw, data)
    path = tmp_path_factory.mktemp("r") / "results.json"
    path.write_bytes(raw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing, numpy's RuntimeWarnings included, may reach the terminal
        try:
            found = read_results(path, [log])
        except UserError as e:
            assert_one_line(e, path)
            return
    for boxes, scores, classes in found.values():  # what is read is what the benchmark allows
        assert np.isfinite(boxes).all() and ((boxes[:, 3:6] > 0) & (boxes[:, 3:6] <= 1000)).all()
        assert ((scores >= 0) & (scores <= 1)).all() and len(scores) == len(boxes) == len(classes)


def _box_edit(field: str, value):
    return lambda box: box.__setitem__(field, value)


@pytest.mark.parametrize(
    "edit, expected",
    [
        (_box_edit("detection_score", "0.9"), "[0].detection_score: expected a number"),
        (_box_edit("detection_score", True), "[0].detection_score: expected a number"),
        (_box_edit("detection_score", -1), "[0].detection_score: expected a number from 0 to 1"),
        (_box_edit("detection_score", 2), "[0].detection_score: expected a number within +-1"),
        (_box_edit("detection_score", [0.5]), "[0].detection_score: expected a number"),
        (lambda box: box.pop("detection_score"), "[0].detection_score: expected a number"),
        (_box_edit("translation", [[1.0, 2.0, 3.0]]), "[0].translation: expected a list of 3 numbers"),
        (_box_edit("translation", [1.0, [2.0], 3.0]), "[0].translation: expected a list of 3 numbers"),
        (_box_edit("translation", [1.0, True, 3.0]), "[0].translation: expected a list of 3 numbers"),
        (_box_edit("translation", ["1", "2", "3"]), "[0].translation: expected a list of 3 numbers"),
        (_box_edit("translation", [1.0, 2.0]), "[0].translation: expected a list of 3 numbers"),
        (_box_edit("translation", [1.0, 2.0, 10**400]), "[0].translation: expected a list of 3 numbers"),
        (_box_edit("size", [1.0, 2.0, math.nan]), "[0].size: expected a list of 3 numbers"),
        (_box_edit("size", [0.0, 2.0, 1.0]), "[0].size: expected sizes w, l, h of more than 0 m"),
        (_box_edit("size", [1e300, 2.0, 1.0]), "[0].size: expected a list of 3 numbers within +-1000"),
        (_box_edit("rotation", [1e-300, 0.0, 0.0, 0.0]), "[0].rotation: expected a quaternion"),
        (_box_edit("rotation", [0, 0, 0, 0]), "[0].rotation: expected a quaternion"),
        (_box_edit("rotation", [1.0, 0.0, 0.0]), "[0].rotation: expected a list of 4 numbers"),
        (_box_edit("rotation", [True, 0.0, 0.0, 0.0]), "[0].rotation: expected a list of 4 numbers"),
        (_box_edit("velocity", ["0", 0.0]), "[0].velocity: expected a list of 2 numbers or nulls"),
        (_box_edit("velocity", [0.0]), "[0].velocity: expected a list of 2 numbers or nulls"),
        (_box_edit("sample_token", "another-sample"), "[0].sample_token: expected the token the box is listed"),
        (_box_edit("sample_token", ["x"]), "[0].sample_token: expected the token the box is listed"),
        (_box_edit("attribute_name", 3), "[0].attribute_name: expected a string"),
        (_box_edit("detection_name", ["car"]), "[0].detection_name: expected one of car"),
    ],
)
def test_a_results_box_field_of_the_wrong_kind_is_refused_by_name(valid, tmp_path, capfd, edit, expected):
    log, pristine = valid
    doc = copy.deepcopy(pristine)
    token = sample_tokens(log)[0]
    edit(doc["results"][token][0])
    path = tmp_path / "results.json"
    path.write_text(json.dumps(doc))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(UserError) as e:
            read_results(path, [log])
    assert_one_line(e.value, path)
    assert f"results.{token}{expected}" in str(e.value), str(e.value)
    assert capfd.readouterr() == ("", "")  # numpy printed nothing


@pytest.mark.parametrize(
    "edit, expected",
    [
        (lambda d: d.update(meta={"use_camera": "yes"}), "meta: expected an object of booleans"),
        (lambda d: d.update(meta=[True]), "meta: expected an object of booleans"),
        (lambda d: d.update(results=[]), "results: expected an object"),
        (lambda d: d["results"].update({"a\nb": []}), "results.'a\\nb': a sample token of none of the logs"),
        (lambda d: next(iter(d["results"].values())).append(3), "]: expected an object (a box), got 3"),
    ],
)
def test_a_results_file_of_the_wrong_shape_is_refused_in_one_line(valid, tmp_path, edit, expected):
    log, pristine = valid
    doc = copy.deepcopy(pristine)
    edit(doc)
    path = tmp_path / "results.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(UserError) as e:
        read_results(path, [log])
    assert_one_line(e.value, path)
    assert expected in str(e.value), str(e.value)


def test_the_benchmarks_optional_fields_are_read(valid, tmp_path):
    log, pristine = valid
    doc = copy.deepcopy(pristine)
    for box in doc["results"][sample_tokens(log)[0]]:
        box["velocity"] = [None, None]  # the benchmark's boxes may leave velocity unknown
        del box["sample_token"], box["attribute_name"]
    del doc["meta"]
    path = tmp_path / "results.json"
    path.write_text(json.dumps(doc))
    found = read_results(path, [log])
    assert sum(len(scores) for _, scores, _ in found.values()) == sum(len(b) for b in pristine["results"].values())


@SETTINGS
@given(data=st.data())
def test_a_mutated_nuscenes_table_imports_or_fails_in_one_line(tmp_path_factory, data):
    from inspector.cli import main
    from model.data.nuscenes.tables import READ
    from tests.support import write_mini_nuscenes

    root = tmp_path_factory.mktemp("nus")
    write_mini_nuscenes(root)
    table = root / "v1.0-test" / f"{data.draw(st.sampled_from(READ))}.json"
    doc = json.loads(table.read_text())
    mutate_json(doc, data, 2)
    table.write_text(json.dumps(doc))
    out = root / "out"
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = main(["import", "nuscenes", str(root), "--version", "v1.0-test", "--out", str(out)])
    lines = [line for line in err.getvalue().replace("\r", "\n").splitlines() if "error" in line]
    assert rc == 0 or (rc == 2 and len(lines) == 1 and "Traceback" not in err.getvalue()), err.getvalue()
    assert ".staging" not in err.getvalue()  # the line names the dataset's table, not our half-written log
    if rc == 0:
        for log in out.iterdir():
            read_log(log).validate_files()  # what the import writes is a valid log
    else:
        assert not out.exists() or not any(p.is_dir() and not p.name.startswith(".") for p in out.iterdir())
