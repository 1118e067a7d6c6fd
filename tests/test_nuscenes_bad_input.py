"""Hostile nuScenes results files: any mutation of a valid one is read or refused in one line that
names the file, never a traceback (property-based, like the log reader's tests)."""

from __future__ import annotations

import contextlib
import copy
import io
import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from model.data.log import read_log
from model.data.nuscenes.results import read_results
from model.errors import UserError
from tests.test_bad_input import BAD_VALUES, SETTINGS, _draw_place, _paths
from tests.test_nuscenes_results import _results


@pytest.fixture(scope="module")
def valid(tiny_log_module):
    log = read_log(tiny_log_module)
    return log, _results(log)


@pytest.fixture(scope="module")
def tiny_log_module(tmp_path_factory):
    from tests.conftest import write_tiny_log

    return write_tiny_log(tmp_path_factory.mktemp("results") / "tiny", frames=2)


def _mutate(doc, data, most: int) -> None:
    """Delete or replace (with a hostile value) one to ``most`` places of the JSON ``doc``."""
    for _ in range(data.draw(st.integers(1, most))):
        paths = [p for p, _ in _paths(doc) if p]
        if not paths:
            return
        parent, path = _draw_place(data, doc, paths)
        try:
            if data.draw(st.booleans()):
                del parent[path[-1]]
            else:
                parent[path[-1]] = copy.deepcopy(data.draw(BAD_VALUES))
        except (KeyError, IndexError, TypeError):
            continue  # an earlier mutation removed this place


@SETTINGS
@given(data=st.data())
def test_a_mutated_results_file_is_read_or_fails_in_one_line(valid, tmp_path_factory, data):
    log, pristine = valid
    doc = copy.deepcopy(pristine)
    _mutate(doc, data, 3)
    path = tmp_path_factory.mktemp("r") / "results.json"
    path.write_text(json.dumps(doc))
    try:
        read_results(path, [log])
    except UserError as e:
        message = str(e)
        assert message.startswith(str(path)) and "\n" not in message, message


@SETTINGS
@given(data=st.data())
def test_a_mutated_nuscenes_table_imports_or_fails_in_one_line(tmp_path_factory, data):
    from inspector.cli import main
    from model.data.nuscenes.tables import READ
    from tests.test_nuscenes_import import write_mini_nuscenes

    root = tmp_path_factory.mktemp("nus")
    write_mini_nuscenes(root)
    table = root / "v1.0-test" / f"{data.draw(st.sampled_from(READ))}.json"
    doc = json.loads(table.read_text())
    _mutate(doc, data, 2)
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
