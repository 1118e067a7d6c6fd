"""Failure reels and CSV of a failure index (docs/failures.md): ``priorlens export --failures``
writes the N worst failures as N steps of a recording or N frames of a video, each captioned with
the Failures tab's words and the failure highlighted, and the index's tables as CSV whose text
cells never start a spreadsheet formula; bad flags are one line."""

from __future__ import annotations

import copy
import csv
import json

import cv2
import numpy as np
import pytest

from inspector.colours import HIGHLIGHT_COLOR
from inspector.tabs.failures import describe
from model.data.log import read_log
from model.failure_index import FailureIndex
from tests.conftest import run_cli, write_small_zoo
from tests.support import truth_as_results

HOSTILE = '=HYPERLINK("http://example.com/x","y")'


def _moved(tmp_path, log_dir):
    """A results file of the log's ground truth with every box moved 10 m sideways: every object
    missed, every box a background false positive."""
    doc = copy.deepcopy(truth_as_results(read_log(log_dir)))
    for boxes in doc["results"].values():
        for b in boxes:
            b["translation"][1] += 10.0
    path = tmp_path / "moved.json"
    path.write_text(json.dumps(doc))
    return path


@pytest.fixture
def mined(tmp_path, tiny_log):
    """(log folder, index folder, results file) of the moved boxes, indexed by ``priorlens mine``."""
    results = _moved(tmp_path, tiny_log)
    index = tmp_path / "index"
    rc, errors, _ = run_cli(["mine", "--logs", str(tiny_log), "--results", f"moved={results}", "--out", str(index)])
    assert rc == 0, errors
    return tiny_log, index, results


def _reel(log, index, fmt: str, out, *extra: str) -> tuple[int, list[str], str]:
    return run_cli(["export", str(log), "--format", fmt, "--failures", str(index), "--out", str(out), *extra])


def _recording(path) -> tuple[list[int], list[str], dict[str, int]]:
    """A reel's recording read back: the ``failure`` timeline's steps, the captions, and the rows
    of each entity."""
    from rerun.chunk import RrdReader

    steps, texts, rows = [], [], {}
    for chunk in RrdReader(path).stream():
        entity = str(chunk.entity_path)
        rows[entity] = rows.get(entity, 0) + chunk.num_rows
        if entity == "/failure/caption":
            batch = chunk.to_record_batch()
            steps += batch.column("failure").to_pylist()
            texts += [t[0] for t in batch.column("TextDocument:text").to_pylist()]
    return steps, texts, rows


def test_an_rrd_reel_is_one_step_per_failure_captioned_as_the_tab_says_it(mined, tmp_path):
    log, index, results = mined
    rc, errors, said = _reel(log, index, "rrd", tmp_path / "out", "--top", "2", "--results", f"moved={results}")
    assert rc == 0, errors
    path = tmp_path / "out" / "failures-moved-missed.rrd"
    assert f"wrote {path}" in said
    worst = FailureIndex.open(index).worst_failures("moved", "missed", limit=2)
    steps, texts, rows = _recording(path)
    assert steps == [1, 2]
    assert texts == [f"{k}. {r['log']}, frame {r['frame']}: {describe(r)}" for k, r in enumerate(worst, start=1)]
    for entity in ("/failure/bev", "/failure/cameras", "/world/ego/failure/boxes", "/world/ego/moved/predictions"):
        assert rows[entity] == 2, entity
    assert not list((tmp_path / "out").glob(".*"))  # no partial files left behind


def test_an_mp4_reel_is_one_frame_per_failure_with_the_failure_in_magenta(mined, tmp_path):
    log, index, results = mined
    out = tmp_path / "out"
    rc, errors, _ = _reel(log, index, "mp4", out, "--top", "2", "--kind", "background", "--results", f"moved={results}")
    assert rc == 0, errors
    video = cv2.VideoCapture(str(out / "failures-moved-background.mp4"))
    assert video.get(cv2.CAP_PROP_FRAME_COUNT) == 2
    for _ in range(2):
        ok, bgr = video.read()
        assert ok
        bev = bgr[bgr.shape[0] // 2 :, :, ::-1].astype(int)  # the BEV, below the camera views
        magenta = (np.abs(bev - HIGHLIGHT_COLOR.astype(int)) < 60).all(-1).sum()
        assert magenta > 20, magenta  # the false positive's outline (nothing else in the BEV is magenta)
    rc, errors, _ = _reel(log, index, "mp4", out, "--kind", "background", "--results", f"moved={results}")
    assert rc == 2 and errors == [
        f"priorlens: error: --out: {out / 'failures-moved-background.mp4'} exists; pass --force to overwrite"
    ]


def test_a_decoders_reel_runs_it_again_on_each_failures_frame(tmp_path, tiny_log):
    zoo = write_small_zoo(tmp_path / "zoo", variants=("none",))
    index = tmp_path / "index"
    assert run_cli(["mine", "--logs", str(tiny_log), "--checkpoints", str(zoo), "--out", str(index)])[0] == 0
    out = tmp_path / "out"
    rc, errors, _ = _reel(tiny_log, index, "rrd", out, "--top", "1", "--checkpoints", str(zoo))
    assert rc == 0, errors
    worst = FailureIndex.open(index).worst_failures("none", "missed", limit=1)
    steps, texts, rows = _recording(out / "failures-none-missed.rrd")
    assert rows["/world/ego/none/predictions"] == 1 and rows["/world/ego/failure/query"] == 1  # the decoder's drawing
    assert steps == [1] and texts == [f"1. tiny, frame {worst[0]['frame']}: {describe(worst[0])}"]


def test_csv_has_every_row_and_no_cell_that_starts_a_formula(tmp_path, tiny_log):
    manifest = tiny_log / "manifest.json"
    doc = json.loads(manifest.read_text())
    doc["name"] = HOSTILE
    manifest.write_text(json.dumps(doc))
    results = _moved(tmp_path, tiny_log)
    index = tmp_path / "index"
    assert run_cli(["mine", "--logs", str(tiny_log), "--results", f"@x={results}", "--out", str(index)])[0] == 0
    out = tmp_path / "csv"
    rc, errors, _ = _reel(tiny_log, index, "csv", out)
    assert rc == 0, errors
    opened = FailureIndex.open(index)
    for table in ("objects", "predictions", "frames"):
        with open(out / f"{table}.csv", newline="") as f:
            header, *rows = list(csv.reader(f))
        (count,) = opened.db.execute(f"SELECT count(*) FROM {table}").fetchone()
        assert len(rows) == count > 0
        assert header == [d[0] for d in opened.db.execute(f"SELECT * FROM {table} LIMIT 0").description]
        cells = {name: [r[k] for r in rows] for k, name in enumerate(header)}
        assert set(cells["log"]) == {"'" + HOSTILE} and set(cells["variant"]) == {"'@x"}  # text, not formulas
        assert all(not c or c[0] not in "=+-@\t\r" for name in ("log", "variant") for c in cells[name])
        if table == "objects":
            assert "-1" in cells["prediction"]  # numbers stay numbers
    assert _reel(tiny_log, index, "csv", out)[0] == 2  # no overwrite without --force
    assert _reel(tiny_log, index, "csv", out, "--force")[0] == 0


def test_bad_flags_and_a_stale_or_foreign_index_are_one_line(mined, tmp_path):
    log, index, results = mined
    out = tmp_path / "out"
    ok = ["--results", f"moved={results}"]
    cases = [
        (["--format", "rrd", "--variant", "nope", *ok], "--variant"),
        (["--format", "rrd", "--kind", "nope", *ok], "--kind"),
        (["--format", "mp4", "--top", "0", *ok], "--top"),
        (["--format", "viser", *ok], "--failures"),
        (["--format", "rrd"], "--variant"),  # no results file to draw the variant's boxes from
        (["--format", "rrd", "--results", f"other={results}"], "--results"),
        (["--format", "rrd", "--frames", "0:1", *ok], "--frames"),  # a reel takes its failures' frames
        (["--format", "rrd", "--traces", f"t={results}", *ok], "--traces"),
    ]
    for argv, flag in cases:
        rc, errors, _ = run_cli(["export", str(log), "--failures", str(index), "--out", str(out), *argv])
        assert rc == 2 and len(errors) == 1 and errors[0].startswith(f"priorlens: error: {flag}"), (argv, errors)
    for argv, flag in (
        (["--format", "csv"], "--format csv"),
        (["--format", "rrd", "--top", "2"], "--top"),
    ):  # without --failures
        rc, errors, _ = run_cli(["export", str(log), "--out", str(out), *argv])
        assert rc == 2 and len(errors) == 1 and errors[0].startswith(f"priorlens: error: {flag}"), (argv, errors)
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps(truth_as_results(read_log(log))))
    rc, errors, _ = _reel(log, index, "rrd", out, "--results", f"moved={truth}")  # not the file it was built from
    assert rc == 2 and len(errors) == 1 and "stale" in errors[0], errors
    manifest = log / "manifest.json"
    doc = json.loads(manifest.read_text())
    manifest.write_text(json.dumps(doc | {"name": "other"}))  # a log the index was not built from
    rc, errors, _ = _reel(log, index, "rrd", out, *ok)
    assert rc == 2 and len(errors) == 1 and errors[0].startswith("priorlens: error: --failures:"), errors
    assert not out.exists() or not list(out.iterdir())


def test_a_reel_whose_detector_gives_other_rows_than_the_index_is_stale(mined, tmp_path):
    """An index without content keys (built from detectors in memory) is checked row by row."""
    from inspector.export.failure_reel import failure_steps
    from model.data.nuscenes.results import read_results
    from model.errors import UserError
    from model.failure_index import results_detector

    log_dir, index, results = mined
    log = read_log(log_dir)
    rows = FailureIndex.open(index).worst_failures("moved", "missed", limit=1)
    same = results_detector(read_results(results, [log]))
    (step,) = failure_steps(rows, [log], lambda frame: (*same(frame), None), "INDEX")
    assert step.highlight.names[0].startswith("the human") and len(step.highlight.boxes) == 2  # and its nearest box
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps(truth_as_results(log)))
    other = results_detector(read_results(truth, [log]))
    with pytest.raises(UserError, match="INDEX: stale: variant 'moved'"):
        list(failure_steps(rows, [log], lambda frame: (*other(frame), None), "INDEX"))


def test_every_cell_start_a_spreadsheet_runs_gets_a_quote_and_nothing_else_does():
    import duckdb

    from inspector.export.failure_csv import FORMULA_STARTS, table_sql

    db = duckdb.connect()
    db.execute("CREATE TABLE objects (log VARCHAR, row BIGINT)")
    texts = [f"{c}cmd|' /C calc'!A0" for c in FORMULA_STARTS] + ["plain", "a=b", "", None, "'quoted"]
    db.executemany("INSERT INTO objects VALUES (?, ?)", [(t, -k) for k, t in enumerate(texts)])
    got = dict(db.execute(f"SELECT row, log FROM ({table_sql(db, 'objects')})").fetchall())
    assert [got[-k] for k in range(len(texts))] == [f"'{t}" for t in texts[: len(FORMULA_STARTS)]] + texts[-5:]
