"""nuScenes results files: ``priorlens eval --results`` scores any detector's boxes with the paper's
two APs, on the frames the file's sample tokens name; broken files fail in one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from inspector.cli import main
from model.data.log import read_log
from model.data.nuscenes.results import sample_tokens
from model.detector.truth import seen_by_a_camera
from model.detector.zoo import SHIPPED, detector_path
from tests.support import truth_as_results


def test_the_ground_truth_as_results_scores_ap_one(tiny_log, tmp_path, capsys):
    log = read_log(tiny_log)
    doc = truth_as_results(log)
    doc["results"][sample_tokens(log)[0]].append(
        {**doc["results"][sample_tokens(log)[0]][0], "detection_name": "barrier"}
    )
    (tmp_path / "gt.json").write_text(json.dumps(doc))  # a barrier is no class of ours: left out
    out = tmp_path / "figures.json"
    assert main(["eval", "--results", str(tmp_path / "gt.json"), "--logs", str(tiny_log), "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert figures["frames"] == figures["frames_with_results"] == len(log)
    for key in ("ap_bev_iou_0.1", "ap_centre_4m", "ap_nuscenes"):
        assert figures[key]["vehicle"] == pytest.approx(1.0) and figures[key]["human"] == pytest.approx(1.0)
    # Moved 1 m, a person's box (0.6 m) overlaps nothing, and is still within 4 m of its own.
    for boxes in doc["results"].values():
        for box in boxes:
            box["translation"][0] += 1.0
    (tmp_path / "moved.json").write_text(json.dumps(doc))
    argv = ["eval", "--results", str(tmp_path / "moved.json"), "--logs", str(tiny_log), "--json", str(out)]
    assert main([*argv, "--force"]) == 0  # the same figures file again
    moved = json.loads(out.read_text())
    assert moved["ap_bev_iou_0.1"]["human"] < 0.1 and moved["ap_centre_4m"]["human"] == pytest.approx(1.0)


def _broken(log, kind):
    doc = truth_as_results(log)
    first = sample_tokens(log)[0]
    box = doc["results"][first][0]
    if kind == "unknown sample":
        doc["results"]["no-such-token"] = []
    elif kind == "too many":
        doc["results"][first] = [box] * 501
    elif kind == "nan size":
        box["size"] = [float("nan"), 1.0, 1.0]
    elif kind == "class":
        box["detection_name"] = "spaceship"
    elif kind == "not json":
        return "{"
    return json.dumps(doc)


@pytest.mark.parametrize(
    "kind, expected",
    [
        ("unknown sample", "results.no-such-token: a sample token of none of the logs"),
        ("too many", "501 boxes, the benchmark allows at most 500"),
        ("nan size", "[0].size: expected a list of 3 numbers"),
        ("class", "[0].detection_name: expected one of car"),
        ("not json", "not valid JSON"),
    ],
)
def test_a_broken_results_file_fails_in_one_line_naming_the_field(tiny_log, tmp_path, capsys, kind, expected):
    path = tmp_path / "results.json"
    path.write_text(_broken(read_log(tiny_log), kind))
    out = tmp_path / "figures.json"
    assert main(["eval", "--results", str(path), "--logs", str(tiny_log), "--json", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and expected in err and "Traceback" not in err
    assert not out.exists()


def test_eval_needs_a_checkpoint_or_a_results_file(tiny_log, capsys):
    assert main(["eval", "--logs", str(tiny_log)]) == 2
    assert "expected --checkpoint or --results" in capsys.readouterr().err


def test_our_predictions_written_as_results_score_the_same_from_the_file(tmp_path):
    """The shipped +feat +loc decoder on a sample log: its figures, and those of the results file
    it writes, agree (the file keeps every prediction the metric scores)."""
    log, shipped = "sample_logs/test-000001", SHIPPED
    ours, theirs, results = tmp_path / "ours.json", tmp_path / "theirs.json", tmp_path / "results.json"
    common = ["--logs", log, "--backbone", str(shipped / "backbone"), "--cache", str(tmp_path / "cache")]
    checkpoint = ["--checkpoint", str(detector_path(shipped, "feat,loc"))]
    assert main(["eval", *checkpoint, *common, "--json", str(ours), "--results-out", str(results)]) == 0
    doc = json.loads(results.read_text())
    assert set(doc["results"]) == set(sample_tokens(read_log(log)))
    assert main(["eval", "--results", str(results), "--logs", log, "--json", str(theirs)]) == 0
    a, b = json.loads(ours.read_text()), json.loads(theirs.read_text())
    assert a["ap_centre_4m"]["vehicle"] > 0.3 and a["ap_centre_4m"]["human"] > 0.1  # a real detector's figures
    for key in ("ap_bev_iou_0.1", "ap_centre_4m", "ap_nuscenes"):
        for cls in ("vehicle", "human"):
            assert a[key][cls] == pytest.approx(b[key][cls], abs=1e-6), (key, cls)


def test_a_results_file_is_one_more_detector_of_the_inspection(tiny_log, tmp_path):
    from model.data.nuscenes.results import read_results
    from model.detector.inspection import Inspection
    from model.detector.results import ResultsDetector
    from tests.conftest import write_small_zoo

    log = read_log(tiny_log)
    path = tmp_path / "gt.json"
    path.write_text(json.dumps(truth_as_results(log)))
    zoo = write_small_zoo(tmp_path / "zoo", ("none",))
    inspection = Inspection(zoo / "backbone", zoo, detectors={"gt": ResultsDetector(read_results(path, [log]))})
    assert inspection.variants == ["none", "gt"]
    for frame in log.frames:
        result = inspection.run(frame, "gt")
        seen = seen_by_a_camera(frame)
        # Each box is one query; its other class's pair scores about 1e-4 and is not shown.
        p = {k: v[result.predictions["scores"] > 0.5] for k, v in result.predictions.items() if k != "queries"}
        order, truth = np.lexsort(p["boxes"][:, :2].T), np.lexsort(frame.boxes[seen][:, :2].T)
        assert np.allclose(p["boxes"][order], frame.boxes[seen][truth], atol=1e-4)
        assert (p["classes"][order] == frame.classes[seen][truth]).all() and np.allclose(p["scores"], 1.0, atol=1e-5)
        assert len(result.trace.layers) == 1 and len(result.trace.origins) == len(p["boxes"])


@pytest.mark.parametrize(
    "extra, expected",
    [
        (["--results", "no-equals-sign"], "--results: expected NAME=FILE.json"),
        (["--results", "feat,loc=x.json"], "the name 'feat,loc' is taken"),
        (["--results", "mine=x.json", "--no-model"], "drop --no-model"),
    ],
)
def test_inspect_results_flags_fail_in_one_line(tiny_log, capsys, extra, expected):
    assert main(["inspect", str(tiny_log), "--host", "127.0.0.1", "--port", "0", *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert expected in err and len(err.splitlines()) == 1


def test_the_nuscenes_ap_of_a_curve_is_the_devkits():
    from model.detector.metrics3d import nuscenes_ap_of_curve

    rng = np.random.default_rng(0)
    tp = rng.random(50) < 0.6
    tp_cum, fp_cum = np.cumsum(tp), np.cumsum(~tp)
    recall, precision = tp_cum / 40, tp_cum / (tp_cum + fp_cum)
    # The devkit's calc_ap(md, 0.1, 0.1) on these arrays, interpolated as its accumulate does
    # (nuscenes-devkit 1.2.0, run in .venv-nuscenes).
    assert nuscenes_ap_of_curve(recall, precision) == pytest.approx(0.25442515136399796, abs=1e-12)
    assert nuscenes_ap_of_curve(np.array([0.5, 1.0]), np.array([1.0, 1.0])) == pytest.approx(1.0)
    assert nuscenes_ap_of_curve(np.array([0.05]), np.array([1.0])) == 0.0  # below 10 % recall counts nothing
