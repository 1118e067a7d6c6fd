"""The failure index finds planted errors and nothing else: a results file of the ground truth has
no failures; duplicated boxes are duplicates; boxes moved 10 m are background false positives
plus misses; boxes moved 2 m along the ray are localisation errors along it; our decoders'
rows carry their queries. The index is Parquet per variant and log, read by DuckDB, and a
stale or damaged one opens with one line."""

from __future__ import annotations

import copy
import json
import shutil

import numpy as np
import pytest

from model.data.log import read_log
from model.detector.failures import FP_KINDS, frame_failures
from model.detector.truth import frame_truth
from model.errors import UserError
from model.failure_index import FailureIndex
from tests.conftest import run_cli, write_small_zoo
from tests.support import truth_as_results


def mine(argv: list[str]) -> int:
    return run_cli(["mine", *argv])[0]


@pytest.fixture
def planted(tmp_path, tiny_log):
    """Results files of the tiny log's ground truth: as it is, every box twice, every box moved
    10 m sideways."""
    log = read_log(tiny_log)
    truth = truth_as_results(log)
    doubled, moved = copy.deepcopy(truth), copy.deepcopy(truth)
    for boxes in doubled["results"].values():
        boxes.extend([dict(b, detection_score=0.5) for b in boxes])
    for boxes in moved["results"].values():
        for b in boxes:
            b["translation"][1] += 10.0
    files = {}
    for name, doc in (("truth", truth), ("doubled", doubled), ("moved", moved)):
        files[name] = tmp_path / f"{name}.json"
        files[name].write_text(json.dumps(doc))
    return log, files


def test_planted_errors_show_as_their_kind_and_nothing_else(tmp_path, tiny_log, planted):
    log, files = planted
    runs = [f"{name}={path}" for name, path in files.items()]
    assert mine(["--logs", str(tiny_log), "--results", *runs, "--out", str(tmp_path / "index")]) == 0
    index = FailureIndex.open(tmp_path / "index", [log])
    rows = {(r["variant"], r["class"]): r for r in index.breakdown()}
    objects = sum(rows[("truth", c)]["objects"] for c in ("vehicle", "human"))
    assert objects == 6  # a car and a person in each of 3 frames
    for c in ("vehicle", "human"):
        t, d, m = rows[("truth", c)], rows[("doubled", c)], rows[("moved", c)]
        assert t["found_iou"] == t["objects"] and all(not t.get(f"fp_{k}") for k in FP_KINDS)
        assert d["found_iou"] == d["objects"] and d["fp_duplicate"] == d["objects"]
        assert all(not d.get(f"fp_{k}") for k in FP_KINDS if k != "duplicate")
        assert m["found_iou"] == 0 and m["found_4m"] == 0 and m["fp_background"] == m["objects"]
        assert all(not m.get(f"fp_{k}") for k in FP_KINDS if k != "background")
    missed = index.worst_objects("variant = ?", ["moved"])
    assert len(missed) == 6 and all(r["nearest_distance"] == pytest.approx(10.0, abs=1e-3) for r in missed)
    changed = index.compare("truth", "moved")
    assert len(changed["broke"]) == 6 and not changed["fixed"] and len(index.compare("moved", "truth")["fixed"]) == 6
    frames = index.query("SELECT variant, sum(missed) AS missed, sum(failure_score) AS s FROM frames GROUP BY variant")
    by = {r["variant"]: r for r in frames}
    assert by["truth"]["missed"] == 0 and by["truth"]["s"] == 0.0 and by["moved"]["missed"] == 6


def test_an_error_along_the_ray_is_measured_along_it(tiny_log):
    """A prediction 2 m beyond an object, on the line from the camera that sees it, is a
    localisation error of +2 m along its ray and 0 across it."""
    frame = read_log(tiny_log).frames[0]
    truth = frame_truth(frame)
    car = int(np.flatnonzero(truth.classes == 0)[0])
    cam = frame.rig.camera("CAM_FRONT").T_ego_cam[:2, 3]  # the 2D box of the car is in CAM_FRONT
    u = (truth.boxes[car, :2] - cam) / np.linalg.norm(truth.boxes[car, :2] - cam)
    for step, kind in ((2.0, "localisation"), (5.0, "background")):
        box = truth.boxes[car].copy()
        box[:2] += step * u
        box[3:5] = (0.5, 0.5)  # small enough that IoU stays under 0.1 at 2 m
        objects, predictions = frame_failures(frame, truth, (box[None], np.array([0.9]), np.array([0])))
        assert predictions["fp_kind"].tolist() == [kind]
        assert objects["error_along_m"][car] == pytest.approx(step, abs=1e-6)
        assert objects["error_across_m"][car] == pytest.approx(0.0, abs=1e-6)
        assert not objects["found_iou"][car]


def test_our_decoders_rows_name_their_queries_and_origins(tmp_path, tiny_log):
    zoo = write_small_zoo(tmp_path / "zoo", variants=("none", "feat,loc"))
    args = ["--logs", str(tiny_log), "--checkpoints", str(zoo), "--out", str(tmp_path / "index")]
    assert mine(args) == 0
    index = FailureIndex.open(tmp_path / "index")
    sql = "SELECT variant, list(DISTINCT origin) AS o FROM predictions GROUP BY variant"
    origins = {r["variant"]: r["o"] for r in index.query(sql)}
    assert origins["none"] == ["learned"], origins  # (the untrained feat,loc has no 2D boxes, so no rays)
    assert index.query("SELECT min(query) AS q FROM predictions")[0]["q"] >= 0
    files = sorted(p.relative_to(tmp_path / "index").as_posix() for p in (tmp_path / "index").rglob("*.parquet"))
    assert files == ["ap_lost/feat_loc.parquet", "ap_lost/none.parquet"] + [
        f"{t}/{v}/tiny.parquet" for t in ("frames", "matches", "objects", "predictions") for v in ("feat_loc", "none")
    ]


def test_a_rebuild_computes_only_what_changed(tmp_path, tiny_log):
    """Mining again into an index keeps the files of each unchanged (variant, log); a checkpoint
    that changed is computed again, and an index opened against the new checkpoints is stale
    until then; --force computes everything; a folder that is no index is not replaced."""
    from model.detector.zoo import checkpoint_paths, detector_path
    from model.failure_index import DetectorSpec

    zoo = write_small_zoo(tmp_path / "zoo", variants=("none", "feat,loc"))
    out = tmp_path / "index"
    args = ["--logs", str(tiny_log), "--checkpoints", str(zoo), "--out", str(out)]
    assert mine(args) == 0
    units = lambda: {p: p.stat().st_ino for p in out.glob("*/*/*.parquet")}  # noqa: E731  (not ap_lost/*: computed)
    before = units()
    rc, _, said = run_cli(["mine", *args])
    assert rc == 0 and "0 log files computed, 2 unchanged and kept" in said
    assert units() == before  # the same files, linked
    config = checkpoint_paths(detector_path(zoo, "none"))[1]
    doc = json.loads(config.read_text())
    doc["note"] = "retrained"
    config.write_text(json.dumps(doc))
    key = DetectorSpec("decoder", str(zoo), "none", str(zoo / "backbone")).key()
    with pytest.raises(UserError, match="stale: variant 'none'"):
        FailureIndex.open(out, keys={"none": key})
    rc, _, said = run_cli(["mine", *args])
    assert rc == 0 and "1 log files computed, 1 unchanged and kept" in said
    FailureIndex.open(out, [read_log(tiny_log)], keys={"none": key})
    rc, _, said = run_cli(["mine", *args, "--force"])
    assert rc == 0 and "2 log files computed, 0 unchanged" in said
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "mine.txt").write_text("keep")
    rc, errors, _ = run_cli(["mine", *args[:-1], str(tmp_path / "notes")])
    assert rc == 2 and "not a failure index" in errors[0] and (tmp_path / "notes" / "mine.txt").exists()


def test_a_stale_foreign_or_damaged_index_opens_with_one_line(tmp_path, tiny_log, planted):
    log, files = planted
    assert mine(["--logs", str(tiny_log), "--results", f"truth={files['truth']}", "--out", str(tmp_path / "i")]) == 0
    other = tmp_path / "other"
    shutil.copytree(tiny_log, other)
    manifest = json.loads((other / "manifest.json").read_text())
    manifest["frames"] = manifest["frames"][:2]
    (other / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(UserError, match="stale"):
        FailureIndex.open(tmp_path / "i", [read_log(other)])
    (tmp_path / "i" / "objects" / "truth" / "tiny.parquet").write_bytes(b"PAR1 not really")
    with pytest.raises(UserError, match="not a readable index") as e:
        FailureIndex.open(tmp_path / "i")
    assert "\n" not in str(e.value)
    (tmp_path / "i" / "index.json").write_text("{}")
    with pytest.raises(UserError, match="failure index"):
        FailureIndex.open(tmp_path / "i")


def test_a_ray_querys_prediction_names_its_camera_and_step(tiny_log):
    import torch

    from model.detector.trace import FROM_LIDAR, FROM_RAY, QueryOrigins

    frame = read_log(tiny_log).frames[0]
    truth = frame_truth(frame)
    t = lambda *v: torch.tensor(v, dtype=torch.long)  # noqa: E731
    origins = QueryOrigins(t(FROM_RAY, FROM_LIDAR, FROM_RAY), t(1, -1, 0), t(0, -1, 2), t(3, -1, 7), t(-1, 40, -1))
    boxes = truth.boxes[:2].copy()
    _, predictions = frame_failures(
        frame, truth, (boxes, np.array([0.9, 0.8]), truth.classes[:2]), np.array([2, 0]), origins
    )
    assert predictions["origin"].tolist() == ["ray", "ray"]
    assert predictions["origin_camera"].tolist() == [frame.rig.camera_names[0], frame.rig.camera_names[1]]
    assert predictions["origin_step"].tolist() == [7, 3] and predictions["query"].tolist() == [2, 0]


def test_dap_of_each_kind_on_a_case_worked_by_hand(tiny_log):
    """One frame, vehicles: a car found (0.9) behind a background box (0.95) and before its own
    duplicate (0.8), a second car missed far from any box. AP = 0.25 (precision 1/2 at recall 1/2,
    the envelope's area); fixing the background gives 0.5, the miss 0.5 (precision 1/2 at recall 1),
    the duplicate nothing, everything 1."""
    from model.detector.error_breakdown import delta_aps
    from model.detector.truth import FrameTruth

    frame = read_log(tiny_log).frames[0]
    car = frame.boxes[frame.classes == 0][0]
    other = car.copy()
    other[:2] = (-20.0, 15.0)
    truth = FrameTruth(np.stack([car, other]), np.array([0, 0]), (np.zeros((0, 7)), np.zeros(0)))
    far = car.copy()
    far[:2] = (30.0, -20.0)
    pred = (np.stack([far, car, car]), np.array([0.95, 0.9, 0.8]), np.array([0, 0, 0]))
    d = delta_aps([(frame, truth, pred)])
    vehicle = {k: float(v[0]) for k, v in d.items()}
    assert vehicle["ap"] == pytest.approx(0.25)
    assert vehicle["background"] == pytest.approx(0.25) and vehicle["miss"] == pytest.approx(0.25)
    assert vehicle["duplicate"] == pytest.approx(0.0) and vehicle["localisation"] == pytest.approx(0.0)
    assert vehicle["ap"] + vehicle["all"] == pytest.approx(1.0)


def test_a_localisation_error_fixed_is_a_true_positive(tiny_log):
    from model.detector.error_breakdown import delta_aps

    frame = read_log(tiny_log).frames[0]
    truth = frame_truth(frame)
    car = truth.boxes[truth.classes == 0][0].copy()
    car[0] += 2.0
    car[3:5] = (0.5, 0.5)  # 2 m off and small: under IoU 0.1, within 4 m
    d = delta_aps([(frame, truth, (car[None], np.array([0.9]), np.array([0])))])
    assert d["ap"][0] == pytest.approx(0.0) and d["localisation"][0] == pytest.approx(1.0)


def test_a_trace_file_of_our_decoder_indexes_as_the_decoder_itself(tmp_path):
    """Outside runs: the shipped decoder's traces on three frames, written as eval --dump-traces
    writes them and indexed with --traces, give the decoder's own rows, queries and origins too."""
    from inspector.commands.detector import write_decoder_traces
    from model.detector.inspection import Inspection
    from tests.support import SAMPLE_LOG, SHIPPED

    log_dir = tmp_path / "short"
    shutil.copytree(SAMPLE_LOG, log_dir)
    manifest = json.loads((log_dir / "manifest.json").read_text())
    manifest["frames"] = manifest["frames"][:3]
    (log_dir / "manifest.json").write_text(json.dumps(manifest))
    log = read_log(log_dir)
    inspection = Inspection(SHIPPED / "backbone", SHIPPED)
    traces = [(f, inspection.run(f, "feat,loc,query").trace) for f in log.frames]
    write_decoder_traces(tmp_path / "t.safetensors", [log], traces, "ours")
    argv = ["--logs", str(log_dir), "--checkpoints", str(SHIPPED), "--variants", "feat,loc,query"]
    assert mine([*argv, "--traces", f"file={tmp_path / 't.safetensors'}", "--out", str(tmp_path / "i")]) == 0
    index = FailureIndex.open(tmp_path / "i", [log])
    columns = "frame, row, found_iou, found_4m, query, nearest_query"
    ours = index.query(f"SELECT {columns} FROM objects WHERE variant = 'feat,loc,query' ORDER BY frame, row")
    theirs = index.query(f"SELECT {columns} FROM objects WHERE variant = 'file' ORDER BY frame, row")
    assert ours == theirs and any(r["found_iou"] for r in ours)
    sql = "SELECT origin, origin_camera, origin_step, fp_kind FROM predictions WHERE variant = ? ORDER BY frame, row"
    assert index.query(sql, ["feat,loc,query"]) == index.query(sql, ["file"])


def _same_rows(a: list[dict], b: list[dict]) -> bool:
    """Rows equal, floats to 1e-5 (a worker runs torch on one thread, whose sums may round apart)."""
    import math

    def same(x, y):
        if isinstance(x, float) and isinstance(y, float):
            return (math.isnan(x) and math.isnan(y)) or math.isclose(x, y, rel_tol=1e-5, abs_tol=1e-5)
        return x == y

    return len(a) == len(b) and all(r.keys() == s.keys() and all(same(r[k], s[k]) for k in r) for r, s in zip(a, b))


def test_shards_built_apart_merge_into_the_one_build(tmp_path):
    """Two logs indexed in two worker processes, and the same two logs as two shards built apart
    (--shard K/N, '{rank}' in --out) and merged: the same rows in every table and the same
    breakdown, the logs in their places."""
    from tests.conftest import write_tiny_log

    logs = [write_tiny_log(tmp_path / name) for name in ("alpha", "beta")]
    zoo = write_small_zoo(tmp_path / "zoo", variants=("none",))
    common = ["--logs", *map(str, logs), "--checkpoints", str(zoo)]
    assert mine([*common, "--workers", "2", "--out", str(tmp_path / "whole")]) == 0
    for k in (0, 1):
        assert mine([*common, "--shard", f"{k}/2", "--out", str(tmp_path / "part{rank}")]) == 0
    assert [e["name"] for e in json.loads((tmp_path / "part1" / "index.json").read_text())["logs"]] == ["beta"]
    assert mine(["--merge", str(tmp_path / "part0"), str(tmp_path / "part1"), "--out", str(tmp_path / "merged")]) == 0
    whole, merged = FailureIndex.open(tmp_path / "whole"), FailureIndex.open(tmp_path / "merged")
    for table in ("objects", "predictions", "frames", "matches"):
        keys = "variant, log, frame" + (", row" if table in ("objects", "predictions") else "")
        keys += ", fix, split, class, seq" if table == "matches" else ""
        sql = f"SELECT * FROM {table} ORDER BY {keys}"
        assert _same_rows(whole.query(sql), merged.query(sql)), table
    assert [(e["name"], e["ordinal"]) for e in merged.manifest["logs"]] == [("alpha", 0), ("beta", 1)]

    def figures(m):
        return [(s, k, c, v) for s, by in m["breakdown"]["none"].items() for k, cs in by.items() for c, v in cs.items()]

    assert _same_rows(
        [dict(zip("skcv", f)) for f in figures(whole.manifest)],
        [dict(zip("skcv", f)) for f in figures(merged.manifest)],
    )
    rc, errors, _ = run_cli(
        ["mine", "--merge", str(tmp_path / "part0"), str(tmp_path / "whole"), "--out", str(tmp_path / "m2")]
    )
    assert rc == 2 and "'alpha' is in two of the indexes" in errors[0]


def test_a_bad_frame_is_skipped_and_named(tmp_path, tiny_log):
    """A frame whose image is damaged is left out of the index, for every variant, and named; the
    other frames are indexed."""
    image = sorted((tiny_log / "images" / "CAM_FRONT").iterdir())[1]
    image.write_bytes(b"not an image")
    zoo = write_small_zoo(tmp_path / "zoo", variants=("none", "feat,loc"))
    rc, _, said = run_cli(["mine", "--logs", str(tiny_log), "--checkpoints", str(zoo), "--out", str(tmp_path / "i")])
    assert rc == 0 and "skipped: log 'tiny' frame 1:" in said and said.count("skipped:") == 1
    index = FailureIndex.open(tmp_path / "i")
    frames = index.query(
        "SELECT variant, list(frame ORDER BY frame) AS f FROM frames GROUP BY variant ORDER BY variant"
    )
    assert [r["f"] for r in frames] == [[0, 2], [0, 2]]


def test_the_breakdown_ranks_as_the_ap_does(tmp_path, tiny_log, planted):
    """The index's breakdown, computed in DuckDB from the matches of every frame, equals the one
    computed in memory (delta_aps), and its AP equals the AP of the evaluation, ties of score
    across frames included (every box, and its double, scores 0.5)."""
    from model.data.nuscenes.results import read_results
    from model.detector.error_breakdown import delta_aps
    from model.detector.metrics3d import ap_bev_iou
    from model.failure_index import build_index, results_detector

    log, files = planted
    doc = json.loads(files["doubled"].read_text())
    for boxes in doc["results"].values():
        for b in boxes:
            b["detection_score"] = 0.5
    (tmp_path / "tied.json").write_text(json.dumps(doc))
    found = read_results(tmp_path / "tied.json", [log])
    built = build_index([log], {"doubled": results_detector(found)}, tmp_path / "i")
    frames = []
    for frame in log.frames:
        pred = found[(str(frame.log_dir), frame.index)]
        frames.append((frame, frame_truth(frame), pred))
    memory = delta_aps(frames, split=None)
    ap = ap_bev_iou([p for _, _, p in frames], [(t.boxes, t.classes) for _, t, _ in frames])["ap"]
    stored = built["breakdown"]["doubled"]
    for split, by_kind in memory.items():
        for kind, values in by_kind.items():
            for c, value in zip(("vehicle", "human"), values):
                want = None if not np.isfinite(value) else pytest.approx(value, abs=1e-6)
                assert stored[split][kind][c] == want, (split, kind, c)
    assert [stored["all"]["ap"][c] for c in ("vehicle", "human")] == pytest.approx(ap.tolist())
    assert stored["all"]["duplicate"]["vehicle"] > 0  # the duplicates cost AP, and fixing them gives it back
    assert stored["all"]["ap"]["vehicle"] + stored["all"]["duplicate"]["vehicle"] == pytest.approx(1.0)
    gains = _check_frame_gains(FailureIndex.open(tmp_path / "i"), "doubled", frames)
    assert max(gains) > 0 and min(gains) == 0  # (the last frame's duplicates rank after every find)
    rng = np.random.default_rng(1)  # scores of their own, a third of the boxes 10 m off
    for boxes in doc["results"].values():
        for b in boxes:
            b["detection_score"] = float(rng.uniform(0.1, 1.0))
            b["translation"][1] += 10.0 * (rng.random() < 0.33)
    (tmp_path / "mixed.json").write_text(json.dumps(doc))
    found = read_results(tmp_path / "mixed.json", [log])
    build_index([log], {"mixed": results_detector(found)}, tmp_path / "j")
    frames = [(f, frame_truth(f), found[(str(f.log_dir), f.index)]) for f in log.frames]
    assert max(_check_frame_gains(FailureIndex.open(tmp_path / "j"), "mixed", frames)) > 0


def _check_frame_gains(index, variant: str, frames: list) -> None:
    """Each frame's AP gain in the index equals the AP recomputed with that frame's errors fixed
    (every kind, as the breakdown fixes them) and the other frames as they are."""
    from model.detector.error_breakdown import KINDS, _fixed
    from model.detector.failures import frame_failures
    from model.detector.metrics3d import ap_bev_iou

    def ap(items):
        return ap_bev_iou([p for p, _ in items], [t for _, t in items])["ap"]

    plain = [(p, (t.boxes, t.classes)) for _, t, p in frames]
    base = ap(plain)
    rows = {r["frame"]: r for r in index.query("SELECT * FROM frames WHERE variant = ?", [variant])}
    gains = []
    for k, (frame, truth, pred) in enumerate(frames):
        objects, predictions = frame_failures(frame, truth, pred)
        fixed = _fixed(truth, pred, objects, predictions, set(KINDS))
        want = ap(plain[:k] + [fixed] + plain[k + 1 :]) - base
        got = [rows[frame.index]["ap_gain_vehicle"], rows[frame.index]["ap_gain_human"]]
        assert got == pytest.approx(want.tolist(), abs=1e-9, nan_ok=True), frame.index
        lost = rows[frame.index]["ap_lost_share_vehicle"]
        assert lost == pytest.approx(want[0] / (1 - base[0]), abs=1e-9) if base[0] < 1 else lost != lost
        gains.append(want[0])
    return gains


@pytest.fixture
def short_sample(tmp_path):
    """The first frames of a shipped sample log (real scenes: many cars and people, six cameras)."""
    from tests.support import SAMPLE_LOG

    log_dir = tmp_path / "short"
    shutil.copytree(SAMPLE_LOG, log_dir)
    manifest = json.loads((log_dir / "manifest.json").read_text())
    manifest["frames"] = manifest["frames"][:10]
    (log_dir / "manifest.json").write_text(json.dumps(manifest))
    return read_log(log_dir)


def test_dropping_one_cameras_boxes_shows_misses_in_its_view(tmp_path, short_sample):
    """The shipped all-priors decoder, and the same without CAM_FRONT's 2D boxes (a what-if): the
    objects the second loses are the ones CAM_FRONT sees, far beyond that camera's share."""
    from model.detector.what_ifs import WhatIf
    from model.failure_index import DetectorSpec, build_index
    from tests.support import SHIPPED

    backbone = str(SHIPPED / "backbone")
    specs = {
        "all": DetectorSpec("decoder", str(SHIPPED), "feat,loc,query", backbone),
        "dropped": DetectorSpec("decoder", str(SHIPPED), "feat,loc,query", backbone, WhatIf(drop_camera="CAM_FRONT")),
    }
    build_index([short_sample], specs, tmp_path / "i")
    index = FailureIndex.open(tmp_path / "i", [short_sample])
    broke = index.compare("all", "dropped", min_score=0.3)["broke"]
    seen = [("CAM_FRONT" in r["cameras"].split(",")) for r in broke]
    sql = "SELECT avg(list_contains(string_split(cameras, ','), 'CAM_FRONT')::INT) AS f FROM objects WHERE in_range"
    share = index.query(sql + " AND variant = 'all'")[0]["f"]
    assert len(broke) >= 10 and np.mean(seen) >= 0.7 and np.mean(seen) >= 1.5 * share, (
        len(broke),
        np.mean(seen),
        share,
    )


def test_oracle_noise_along_the_ray_shows_as_localisation_errors_along_it(tmp_path, short_sample):
    """The ground truth with each box moved 2.5-3.5 m along the ray it is seen along (nearer or
    farther; not into 5 m of another object or moved box, nor past 48 m): the objects
    missed are moved ones (a long car moved along its length may still overlap itself), each
    one's nearest box is its own, off along its ray as planted and not across it; every false
    positive is a localisation error, one per object missed; nothing else is wrong, and fixing
    the localisation errors gives an AP of 1."""
    from model.detector.failures import object_rays
    from tests.support import truth_as_results

    doc, rng = truth_as_results(short_sample), np.random.default_rng(0)
    planted = {}
    for frame, boxes in zip(short_sample.frames, doc["results"].values()):
        truth = frame_truth(frame)
        origins, _ = object_rays(frame, truth)
        ray = truth.boxes[:, :2] - origins
        shift = rng.choice([-1.0, 1.0], len(ray)) * rng.uniform(2.5, 3.5, len(ray))
        moved = truth.boxes[:, :2] + shift[:, None] * ray / np.linalg.norm(ray, axis=1, keepdims=True)
        for row, b in enumerate(boxes):
            near = np.hypot(*(np.concatenate([truth.boxes[:, :2], moved]) - moved[row]).T)
            near[[row, len(ray) + row]] = np.inf
            if near.min() < 5.0 or max(np.hypot(*truth.boxes[row, :2]), np.hypot(*moved[row])) > 48.0:
                continue  # into a crowd (another's duplicate or find) or across the 50 m edge: left alone
            world = frame.T_world_ego[:2, :2] @ (moved[row] - truth.boxes[row, :2])
            b["translation"][0] += float(world[0])
            b["translation"][1] += float(world[1])
            planted[frame.index, row] = shift[row]
    (tmp_path / "along.json").write_text(json.dumps(doc))
    argv = ["--logs", str(short_sample.path), "--results", f"along={tmp_path / 'along.json'}"]
    assert mine([*argv, "--out", str(tmp_path / "i")]) == 0
    index = FailureIndex.open(tmp_path / "i", [short_sample])
    missed = index.query("SELECT * FROM objects WHERE in_range AND NOT found_iou")
    assert len(missed) >= 20
    assert {(r["frame"], r["row"]) for r in missed} <= set(planted)
    rows = {(r["frame"], r["row"]): r for r in index.query("SELECT * FROM objects WHERE in_range")}
    for key in set(planted) & set(rows) - {(r["frame"], r["row"]) for r in missed}:  # still over its object
        assert rows[key]["class"] == "vehicle" and rows[key]["prediction"] == key[1]
    for r in missed:
        shift = planted[r["frame"], r["row"]]
        assert r["nearest_prediction"] == r["row"]  # its own box (the results file keeps the truth's order)
        assert r["nearest_distance"] == pytest.approx(abs(shift), abs=0.05)
        assert r["error_along_m"] == pytest.approx(shift, abs=0.05) and r["error_across_m"] < 0.05
    kinds = index.query("SELECT fp_kind, count(*) AS n FROM predictions WHERE in_range AND NOT tp GROUP BY fp_kind")
    assert {r["fp_kind"]: r["n"] for r in kinds} == {"localisation": len(missed)}
    figures = index.manifest["breakdown"]["along"]["all"]
    for c in ("vehicle", "human"):
        assert figures["ap"][c] + figures["localisation"][c] == pytest.approx(1.0)
        assert all(figures[k][c] == pytest.approx(0.0) for k in ("duplicate", "class", "background", "miss"))


def test_the_inspector_refuses_an_index_of_other_checkpoints(tmp_path, tiny_log):
    """inspect --index: an index mined from a decoder whose checkpoint changed since is stale, in
    one line, before the server starts; mined again, it serves."""
    from inspector.server import serve
    from model.detector.zoo import checkpoint_paths, detector_path
    from tests.conftest import free_port

    zoo = write_small_zoo(tmp_path / "zoo", variants=("none",))
    assert mine(["--logs", str(tiny_log), "--checkpoints", str(zoo), "--out", str(tmp_path / "i")]) == 0
    config = checkpoint_paths(detector_path(zoo, "none"))[1]
    config.write_text(json.dumps(json.loads(config.read_text()) | {"note": "retrained"}))
    with pytest.raises(UserError, match="stale: variant 'none'"):
        serve([str(tiny_log)], zoo, host="127.0.0.1", port=free_port(), block=False, index=tmp_path / "i")
    assert mine(["--logs", str(tiny_log), "--checkpoints", str(zoo), "--out", str(tmp_path / "i")]) == 0
    srv = serve([str(tiny_log)], zoo, host="127.0.0.1", port=free_port(), block=False, index=tmp_path / "i")
    srv.stop()


def test_an_objects_row_says_whether_a_prior_ray_passes_near_it(tiny_log):
    """The ray through the 2D box of the car (CAM_FRONT) passes near the car and not near the
    person behind; the rows carry each object's visibility and lidar points; without rays (a
    detector without location priors, a results file) the distance is unknown."""
    import torch

    from model.detector.failures import prior_rays
    from model.priors.interface import Detections2D

    frame = read_log(tiny_log).frames[0]
    truth = frame_truth(frame)
    boxes = {"CAM_FRONT": np.asarray(frame.boxes_2d["CAM_FRONT"].xyxy[:1], np.float32)}
    detections = [
        Detections2D(torch.tensor(boxes.get(c, np.zeros((0, 4))), dtype=torch.float32).reshape(-1, 4),
                     torch.zeros(len(boxes.get(c, [])), dtype=torch.long), torch.ones(len(boxes.get(c, []))))
        for c in frame.rig.camera_names
    ]  # fmt: skip
    rays = prior_rays(frame, detections)
    assert rays.shape == (1, 4) and np.linalg.norm(rays[0, 2:]) == pytest.approx(1.0)
    pred = (np.zeros((0, 7)), np.zeros(0), np.zeros(0, np.int64))
    objects, _ = frame_failures(frame, truth, pred, rays=rays)
    car, person = int(np.flatnonzero(truth.classes == 0)[0]), int(np.flatnonzero(truth.classes == 1)[0])
    assert objects["ray_near"][car] and objects["ray_distance_m"][car] < 1.0
    assert not objects["ray_near"][person] and objects["ray_distance_m"][person] == np.inf  # behind the camera
    assert objects["visibility"][[car, person]].tolist() == [0.9, 0.5]
    assert objects["lidar_points"][[car, person]].tolist() == [40, 5]
    objects, _ = frame_failures(frame, truth, pred)
    assert np.isnan(objects["ray_distance_m"]).all() and not objects["ray_near"].any()
