"""Inference for inspection: what-ifs on the priors, cached runs, query matches, frame outcomes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.data.log import read_log
from model.detector.box_coding import encode_boxes
from model.detector.inspection import Inspection
from model.detector.interface import Need
from model.detector.lru import BoundedLRU
from model.detector.matcher import HungarianMatcher
from model.detector.metrics3d import frame_outcomes
from model.detector.targets import frame_targets
from model.detector.trace import DecoderTrace, LayerTrace, QueryOrigins
from model.detector.what_ifs import ManualBox, WhatIf, apply_what_ifs
from model.errors import UserError
from model.priors.oracle import OracleKnobs
from tests.conftest import write_small_zoo


@pytest.fixture
def inspection(tmp_path):
    folder = write_small_zoo(tmp_path / "zoo")
    return Inspection(folder / "backbone", folder)


def test_what_ifs_blank_drop_delete_and_add(inspection, tiny_log):
    frame = read_log(tiny_log).frames[0]
    base = inspection.backbone_priors(frame)
    cams = frame.rig.camera_names
    counts = [len(d) for d in base.detections]
    blank = apply_what_ifs(base, cams, WhatIf(blank_semantic=True, blank_depth=True))
    assert blank.semantic.abs().sum() == 0 and blank.depth.abs().sum() == 0
    assert torch.equal(base.semantic, inspection.backbone_priors(frame).semantic)  # the cached priors are untouched
    added = ManualBox("CAM_BACK", (4.0, 5.0, 20.0, 30.0), 1, 0.7)
    changed = apply_what_ifs(base, cams, WhatIf(drop_camera="CAM_FRONT", added=(added,)))
    assert len(changed.detections[0]) == 0
    assert len(changed.detections[1]) == counts[1] + 1
    assert changed.detections[1].boxes[-1].tolist() == [4.0, 5.0, 20.0, 30.0]
    assert changed.detections[1].classes[-1] == 1 and changed.detections[1].scores[-1] == pytest.approx(0.7)
    if counts[0]:
        deleted = apply_what_ifs(base, cams, WhatIf(deleted=(("CAM_FRONT", 0),)))
        assert torch.equal(deleted.detections[0].boxes, base.detections[0].boxes[1:])
    with pytest.raises(UserError, match="unknown camera 'CAM_LEFT'"):
        apply_what_ifs(base, cams, WhatIf(drop_camera="CAM_LEFT"))


def test_the_oracle_what_if_takes_boxes_from_the_ground_truth(inspection, tiny_log):
    frame = read_log(tiny_log).frames[0]
    priors = inspection.priors(frame, WhatIf(oracle=OracleKnobs()))
    assert priors.detections[0].boxes.tolist() == [list(frame.boxes_2d["CAM_FRONT"].xyxy[0])]
    assert len(priors.detections[1]) == 0  # nothing in the back camera
    assert priors.features[0] is inspection.backbone_priors(frame).features[0]  # features reused


def test_runs_are_cached_per_frame_variant_and_what_if(inspection, tiny_log):
    frame = read_log(tiny_log).frames[1]
    first = inspection.run(frame, "feat,loc,query")
    again = inspection.run(frame, "feat,loc,query")
    assert not first.cached and again.cached and again.trace is first.trace
    other = inspection.run(frame, "feat,loc,query", WhatIf(blank_depth=True))
    assert not other.cached
    layers = inspection.model("feat,loc,query").config.num_layers
    # The cheap trace by default; the full one (sampling locations, weights) on request, after
    # which it also serves the cheap request.
    assert len(first.trace.layers) == layers and first.trace.layers[0].uv is None and not first.full
    full = inspection.run(frame, "feat,loc,query", full=True)
    assert not full.cached and full.full and full.trace.layers[0].weights is not None
    assert inspection.run(frame, "feat,loc,query").trace is full.trace
    assert torch.equal(full.trace.layers[-1].boxes, first.trace.layers[-1].boxes)
    with pytest.raises(UserError, match="no checkpoint for the variant 'feat,query'"):
        inspection.run(frame, "feat,query")


def test_peeking_hands_out_a_cached_result_and_computes_nothing(inspection, tiny_log):
    frame = read_log(tiny_log).frames[0]
    assert inspection.peek(frame, "feat,loc") is None  # not run yet: nothing is computed
    assert inspection.peek(frame, "feat,loc") is None
    first = inspection.run(frame, "feat,loc")
    seen = inspection.peek(frame, "feat,loc")
    assert seen.cached and seen.trace is first.trace and seen.layer_memo is first.layer_memo
    assert inspection.peek(frame, "feat,loc", WhatIf(blank_depth=True)) is None  # another what-if


def test_a_results_outcomes_are_computed_once_per_frame_and_threshold(inspection, tiny_log):
    frames = read_log(tiny_log).frames
    result = inspection.run(frames[0], "feat,loc")
    first = result.outcomes(frames[0], 0.3)
    p = result.predictions
    expected = frame_outcomes(p["boxes"], p["scores"], p["classes"], frames[0].boxes, frames[0].classes, 0.3)
    assert all(np.array_equal(first[k], expected[k]) for k in expected)
    assert result.outcomes(frames[0], 0.3) is first  # a redraw asks again
    assert inspection.run(frames[0], "feat,loc").outcomes(frames[0], 0.3) is first  # a cache hit shares them
    with pytest.raises(ValueError, match="read-only"):
        first["pred_match"][:] = 0
    assert result.outcomes(frames[0], 0.0) is not first and result.outcomes(frames[0], 0.3, nms=False) is not first
    other = result.outcomes(frames[1], 0.3)  # another frame's ground truth: computed for it
    assert len(other["gt_match"]) == len(frames[1].boxes)


def test_query_matches_are_the_training_matcher(inspection, tiny_log):
    frame = read_log(tiny_log).frames[0]
    result = inspection.run(frame, "none")
    last = result.trace.layers[-1]
    logits = torch.logit(last.scores.clamp(1e-6, 1 - 1e-6))
    pred, tgt = HungarianMatcher()(logits[None], last.boxes[None], [frame_targets(frame, 60.0)])[0]
    assert sorted(np.flatnonzero(result.match_gt >= 0).tolist()) == sorted(pred.tolist())
    assert np.isnan(result.match_cost[result.match_gt < 0]).all()
    assert set(result.match_gt[result.match_gt >= 0].tolist()) == set(tgt.tolist())  # both boxes are targets


def test_frame_outcomes_hand_worked():
    gt = np.array([[10, 0, 0, 4, 2, 1.5, 0], [20, 5, 0, 4, 2, 1.5, 0], [70, 0, 0, 4, 2, 1.5, 0]], float)
    boxes = np.array([[10.2, 0, 0, 4, 2, 1.5, 0], [10.1, 0, 0, 4, 2, 1.5, 0], [30, 0, 0, 4, 2, 1.5, 0],
                      [20, 5, 0, 0.5, 0.5, 1.7, 0]], float)  # fmt: skip
    scores = np.array([0.9, 0.8, 0.7, 0.1])
    out = frame_outcomes(boxes, scores, np.array([0, 0, 0, 0]), gt, np.array([0, 0, 0]), min_score=0.3)
    # The best-scored prediction takes box 0, the second finds it taken, the third hits nothing,
    # the fourth is below the threshold; box 1 is missed and box 2 is beyond 50 m.
    assert out["pred_match"].tolist() == [0, -1, -1, -2]
    assert out["gt_match"].tolist() == [0, -1, -2]


def test_bounded_lru_keeps_the_most_recent():
    lru = BoundedLRU(2)
    lru.put("a", 1)
    lru.put("b", 2)
    assert lru.get("a") == 1
    lru.put("c", 3)
    assert len(lru) == 2 and lru.get("b") is None and lru.get("a") == 1 and lru.get("c") == 3


def test_bounded_lru_keeps_to_its_budget_of_bytes():
    from model.detector.lru import payload_bytes

    mb = 2**20
    shared = torch.zeros(mb // 4)  # 1 MB
    assert payload_bytes({"a": shared, "b": [shared[:10], (np.zeros(mb, np.uint8)[5:],)]}) == 2 * mb
    lru = BoundedLRU(100, max_bytes=3 * mb)
    for k in range(5):
        lru.put(k, {"t": torch.zeros(mb // 4)})
    assert len(lru) == 3 and lru.bytes == 3 * mb and lru.get(1) is None and lru.get(4) is not None
    lru.put("big", torch.zeros(2 * mb))  # 8 MB alone: over the budget, but the newest stays
    assert len(lru) == 1 and lru.get("big") is not None and lru.bytes == 8 * mb
    lru.put("big", torch.zeros(1))  # replacing an entry gives its bytes back
    assert lru.bytes == 4


def test_evaluating_a_log_gives_each_variant_its_ap(inspection, tiny_log):
    log = read_log(tiny_log)
    seen = []
    results = inspection.evaluate(log, ["none", "feat,loc"], WhatIf(), lambda done, total: seen.append((done, total)))
    assert seen == [(1, 3), (2, 3), (3, 3)]
    for r in results.values():
        ap = r["ap_bev_iou_0.1"]["ap"]
        assert len(ap) == 2 and all(0.0 <= a <= 1.0 for a in ap)  # both classes have ground truth
        assert r["ap_centre_4m"]["num_gt"].tolist() == [3, 3]  # the car and the person in 3 frames
        assert len(r["ap_nuscenes"]["ap"]) == 2 and all(0.0 <= a <= 1.0 for a in r["ap_nuscenes"]["ap"])
    assert len(inspection._results) == 0  # a sweep leaves the cache as it was


def test_source_index_undoes_earlier_deletions():
    from model.detector.what_ifs import source_index

    deleted = (("CAM_FRONT", 1), ("CAM_FRONT", 3), ("CAM_BACK", 0))
    # Source boxes 0 1 2 3 4 5 of CAM_FRONT with 1 and 3 gone leave 0 2 4 5.
    assert [source_index(deleted, "CAM_FRONT", k) for k in range(4)] == [0, 2, 4, 5]
    assert source_index(deleted, "CAM_BACK", 0) == 1 and source_index((), "CAM_BACK", 2) == 2


class FixedBoxes:
    """A detector that is not our decoder: two queries with fixed boxes and scores, one block."""

    variant = None
    num_layers = 1
    needs: frozenset[Need] = frozenset()  # it reads nothing of the frame

    def forward_frame(self, priors, cameras, lidar=None, trace=False, frame=None):
        boxes = torch.tensor([[10.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0], [20.0, 5.0, 0.9, 0.6, 0.6, 1.8, 0.0]])
        logits = torch.tensor([[3.0, -5.0], [-5.0, 2.0]])
        out = [{"logits": logits, "code": encode_boxes(boxes), "boxes": boxes}]
        layer = LayerTrace(boxes[:, :3], boxes, torch.sigmoid(logits))
        return out, (DecoderTrace([layer], QueryOrigins.learned(2), boxes[:, :3]) if trace else None)


def test_any_detector_of_the_protocol_plugs_into_the_inspection(tmp_path, tiny_log):
    zoo = write_small_zoo(tmp_path / "zoo", ("none",))
    inspection = Inspection(zoo / "backbone", zoo, detectors={"fixed": FixedBoxes()})
    assert inspection.variants == ["none", "fixed"]
    assert inspection.model("fixed").num_layers == 1
    result = inspection.run(read_log(tiny_log).frames[0], "fixed")
    assert result.predictions["scores"][0] == pytest.approx(torch.sigmoid(torch.tensor(3.0)).item())
    assert result.predictions["classes"][:2].tolist() == [0, 1]
    np.testing.assert_allclose(result.predictions["boxes"][0, :2], [10.0, 0.0])


def test_a_checkpoint_is_served_as_its_config_says_and_a_broken_one_is_skipped(tmp_path):
    import shutil

    from model.checkpoint import checkpoint_paths
    from model.detector.zoo import detector_path

    zoo = write_small_zoo(tmp_path / "zoo", ("none", "feat,loc", "feat,loc,query"))
    files = zip(checkpoint_paths(detector_path(zoo, "none")), checkpoint_paths(detector_path(zoo, "feat,loc")))
    for src, dst in files:
        shutil.copy(src, dst)  # vanilla's files under the name of +feat +loc
    checkpoint_paths(detector_path(zoo, "feat,loc,query"))[0].write_bytes(b"not safetensors")
    inspection = Inspection(zoo / "backbone", zoo)
    errors = inspection.validate()
    assert inspection.variants == ["none"]
    assert len(errors) == 2 and all("\n" not in e for e in errors)
    assert any("a checkpoint of none, not of feat,loc" in e for e in errors)


def test_the_query_panel_says_what_the_post_processing_made_of_a_query():
    from inspector.panels import query_text
    from model.detector.postprocess import RAY_RESCORE, rescore_rays
    from tests.support import SAMPLE_LOG, SHIPPED

    frame = read_log(SAMPLE_LOG).frames[0]
    result = Inspection(SHIPPED / "backbone", SHIPPED).run(frame, "feat,loc,query")
    raw = result.trace.layers[-1].scores
    best = raw.max(dim=1)
    rescored = rescore_rays(raw, result.trace.origins).gather(1, best.indices[:, None])[:, 0]
    top = int(result.predictions["queries"][0])  # the frame's best prediction: the best of its ray
    assert "kept among the frame's predictions" in query_text(result, frame, top, 5)
    lowered = np.flatnonzero((rescored < best.values).numpy())
    assert len(lowered)
    q = int(lowered[int(best.values[lowered].argmax())])  # the most confident query its ray outranks
    assert float(rescored[q]) == pytest.approx(RAY_RESCORE * float(best.values[q]), rel=1e-5)
    text = query_text(result, frame, q, 5)
    assert f"score {float(best.values[q]):.3f}, rescored to {float(rescored[q]):.3f}" in text


def test_each_blocks_predictions_are_chosen_once_per_result_as_the_last_blocks_are(inspection, tiny_log):
    from model.detector.postprocess import top_predictions

    frame = read_log(tiny_log).frames[0]
    result = inspection.run(frame, "feat,loc,query")
    assert result.layer_predictions(-1) is result.predictions  # the run's own post-processing
    for k, block in enumerate(result.trace.layers):
        chosen = result.layer_predictions(k)
        direct = top_predictions(block.scores, block.boxes, result.trace.origins)
        assert all(np.array_equal(chosen[key], direct[key]) for key in direct)
        assert result.layer_predictions(k) is chosen  # computed once
    raw = result.layer_predictions(-1, nms=False)
    assert len(raw["scores"]) >= len(result.predictions["scores"])
    hit = inspection.run(frame, "feat,loc,query")
    assert hit.cached and hit.layer_predictions(0) is result.layer_predictions(0)  # a hit shares them


FORKED_CHECK = """
import multiprocessing, sys
import numpy as np, torch
from model.data.log import read_log
from model.detector.inspection import Inspection
from model.errors import UserError

log_dir, broken_dir, zoo = sys.argv[1:4]
variants = ["none", "feat,loc,query"]
runs = {}
for processes in (False, True):
    ins = Inspection(zoo + "/backbone", zoo, frame_processes=processes)
    frames = read_log(log_dir).frames
    runs[processes] = [(r, len(multiprocessing.active_children())) for r in ins.ahead(frames, variants, layers=True)]
assert all(children == 0 for _, children in runs[False])
assert all(children == 2 for _, children in runs[True]), [c for _, c in runs[True]]
assert not multiprocessing.active_children()  # the workers are gone once the frames are
for ((f_t, on_threads), _), ((f_p, in_processes), _) in zip(runs[False], runs[True]):
    assert f_t.index == f_p.index and set(on_threads) == set(in_processes) == set(variants)
    for v in variants:
        t, p = on_threads[v], in_processes[v]
        assert p.priors.features == [] and len(t.priors.features) > 0
        for a, b in zip(t.priors.detections, p.priors.detections):
            assert torch.equal(a.boxes, b.boxes) and torch.equal(a.scores, b.scores)
        assert torch.equal(t.priors.semantic, p.priors.semantic) and torch.equal(t.priors.depth, p.priors.depth)
        for a, b in zip(t.trace.layers, p.trace.layers):
            assert all(torch.equal(getattr(a, k), getattr(b, k)) for k in ("scores", "boxes", "reference"))
        assert all(np.array_equal(t.predictions[k], p.predictions[k]) for k in t.predictions)
        assert np.array_equal(t.match_gt, p.match_gt)
        assert sorted(t.layer_memo) == sorted(p.layer_memo) == [(k, True) for k in range(len(p.trace.layers))]
        for key in t.layer_memo:
            assert all(np.array_equal(t.layer_memo[key][k], p.layer_memo[key][k]) for k in t.layer_memo[key])
ins = Inspection(zoo + "/backbone", zoo, frame_processes=True)
for _ in ins.ahead(read_log(log_dir).frames, variants):
    break  # left early: the pending frames are cancelled and the workers stop
assert not multiprocessing.active_children()
try:
    list(ins.ahead(read_log(broken_dir).frames, variants))
except UserError as e:
    assert "not a JPEG" in str(e) and broken_dir in str(e), e
else:
    raise AssertionError("a broken image in a worker was not reported")
print("forked workers: the same results")
"""


def test_frames_computed_in_forked_workers_are_the_threads_results_bit_for_bit(tmp_path):
    """Run in a fresh interpreter: this one may hold other tests' threads, and with threads
    running the inspection computes on threads instead (``frame_processes``)."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    from tests.conftest import write_tiny_log

    log = write_tiny_log(tmp_path / "tiny", frames=4)
    broken = tmp_path / "broken"
    shutil.copytree(log, broken)
    frame = read_log(broken).frames[2]
    (broken / frame.image_files[frame.rig.camera_names[0]]).write_bytes(b"not a jpeg")
    zoo = write_small_zoo(tmp_path / "zoo", ("none", "feat,loc,query"))
    repo = Path(__file__).resolve().parents[1]
    done = subprocess.run(
        [sys.executable, "-c", FORKED_CHECK, str(log), str(broken), str(zoo)],
        cwd=repo, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert "forked workers: the same results" in done.stdout


def test_the_five_callers_of_the_one_evaluation_give_the_same_figures_on_one_log(tiny_log, tmp_path):
    """One evaluation of frames (model/detector/evaluation.py): the inspector's *Evaluate this log*
    (the Metrics tab), ``priorlens eval``'s figures of a detector and of its predictions as a
    results file (``eval --results``), the diagnosis's APs per band and the failure index of one
    detector on one log are the same numbers, APs and error breakdown alike."""
    import json

    from inspector.cli import main
    from model.data.nuscenes.results import results_document
    from model.detector.diagnosis import BAND_MARGIN, DISTANCE_BANDS, localisation_errors
    from model.detector.evaluation import evaluate_detector, evaluate_frames
    from model.detector.results import ResultsDetector
    from model.detector.truth import frame_truth
    from model.failure_index import build_index, decoder_detector

    log = read_log(tiny_log)
    # A detector of the truth, some boxes moved a little and some far, and a false positive: its
    # figures are neither all 0 nor all 1.
    near = {}
    for k, frame in enumerate(log.frames):
        truth = frame_truth(frame)
        boxes = np.concatenate([truth.boxes, [[30.0, -20.0, 0.8, 4.5, 1.9, 1.6, 0.0]]])
        boxes[:-1, 0] += np.where(np.arange(len(truth.boxes)) % 2 == k % 2, 0.3, 3.0)
        scores = np.linspace(0.9, 0.2, len(boxes))[:: -1 if k % 2 else 1]
        near[(str(frame.log_dir), frame.index)] = (boxes, scores, np.append(truth.classes, 0).astype(np.int64))
    zoo = write_small_zoo(tmp_path / "zoo", ("none",))
    inspection = Inspection(zoo / "backbone", zoo, detectors={"near": ResultsDetector(near)})
    ours = inspection.evaluate(log, ["near"])["near"]
    model = inspection.model("near")
    theirs = evaluate_detector(model, [log], lambda frame: inspection.priors(frame))
    kept = {
        (str(log.frames[0].log_dir), d["frame"]): tuple(
            np.array(d["predictions"][k]) for k in ("boxes", "scores", "classes")
        )
        for d in theirs["predictions"]
    }
    (tmp_path / "results.json").write_text(json.dumps(results_document([log], kept)))
    argv = ["eval", "--results", str(tmp_path / "results.json"), "--logs", str(tiny_log)]
    assert main([*argv, "--json", str(tmp_path / "figures.json")]) == 0
    from_file = json.loads((tmp_path / "figures.json").read_text())
    aps = [float(ours[key]["ap"][c]) for key in ("ap_bev_iou_0.1", "ap_centre_4m") for c in (0, 1)]
    assert any(0.0 < ap < 1.0 for ap in aps), aps  # figures worth comparing
    for key in ("ap_bev_iou_0.1", "ap_centre_4m", "ap_nuscenes"):
        assert [theirs[key][c] for c in ("vehicle", "human")] == pytest.approx(ours[key]["ap"].tolist(), abs=1e-9)
        assert [from_file[key][c] for c in ("vehicle", "human")] == pytest.approx(ours[key]["ap"].tolist(), abs=1e-6)
    diagnosed = localisation_errors(model, [log], lambda frame: inspection.priors(frame))["summary"]
    evaluation = evaluate_frames(log.frames, {"near": inspection.frame_predictions("near")})["near"]
    seen = []  # without keep, each frame is handed on and none is held (a failure index's memory)
    streamed = evaluate_frames(log.frames, {"near": inspection.frame_predictions("near")}, seen.append, keep=False)
    assert streamed["near"].frames == [] and [s["near"].position for s in seen] == list(range(len(log)))
    assert [s["near"].matches for s in seen][-1].keys() == evaluation.frames[-1].matches.keys()
    for band, band_ap in enumerate(evaluation.band_aps(DISTANCE_BANDS, BAND_MARGIN)):
        for c, name in enumerate(("vehicle", "human")):
            assert diagnosed[name]["bands"][band]["ap"] == pytest.approx(float(band_ap[c]), nan_ok=True), (band, name)
    indexed = build_index([log], {"near": decoder_detector(inspection, "near")}, tmp_path / "i")
    figures = indexed["breakdown"]["near"]
    for split, by_kind in ours["error_breakdown"].items():
        for kind, values in by_kind.items():
            for c, name in enumerate(("vehicle", "human")):
                want = None if not np.isfinite(values[c]) else pytest.approx(float(values[c]), abs=1e-6)
                assert theirs["error_breakdown"][split][kind][name] == want, (split, kind, name)
                assert figures[split][kind][name] == want, (split, kind, name)
