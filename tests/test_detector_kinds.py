"""The kinds of detector files (model/detector/kinds.py): a new kind is one row of ``KINDS``, which
the inspector serves and the failure index indexes with no change to either; what a detector
declares it needs is what it is given."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from inspector.server import serve
from model.classes import CLASS_NAMES
from model.data.log import read_log
from model.detector.box_coding import encode_boxes
from model.detector.inspection import Inspection
from model.detector.interface import Need
from model.detector.kinds import KINDS, DetectorKind, files_by_kind, open_files
from model.detector.trace import DecoderTrace, LayerTrace, QueryOrigins
from model.detector.zoo import detector_path
from model.errors import UserError
from model.failure_index import FailureIndex, build_index, detector_specs
from tests.conftest import free_port, write_small_zoo

#: The toy file: two boxes (ego frame), their scores and classes.
TOY = {
    "boxes": [[10.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0], [20.0, 5.0, 0.9, 0.6, 0.6, 1.8, 0.0]],
    "scores": [0.9, 0.8],
    "classes": [0, 1],
}


class ShiftedBoxes:
    """A toy detector of a toy file: the file's boxes on every frame, moved forward by the frame's
    index in metres (so it reads the frame, and says so). It keeps what each call was given."""

    variant = None
    num_layers = 1
    needs = frozenset({Need.FRAME})

    def __init__(self, doc: dict):
        self.boxes = torch.tensor(doc["boxes"])
        self.classes = torch.tensor(doc["classes"])
        self.scores = torch.tensor(doc["scores"])
        self.given = []

    def forward_frame(self, priors, cameras, lidar=None, trace=False, frame=None):
        self.given.append((priors, lidar, frame))
        boxes = self.boxes.clone()
        boxes[:, 0] += frame.index
        logits = torch.full((len(boxes), len(CLASS_NAMES)), -9.0)
        logits[torch.arange(len(boxes)), self.classes] = torch.logit(self.scores)
        out = [{"logits": logits, "code": encode_boxes(boxes), "boxes": boxes}]
        if not trace:
            return out, None
        layer = LayerTrace(boxes[:, :3], boxes, torch.sigmoid(logits))
        origins = QueryOrigins.learned(len(boxes))
        return out, DecoderTrace([layer], origins, boxes[:, :3].clone(), rays_from_priors=False)


@pytest.fixture
def toy_kind(tmp_path, monkeypatch):
    """The toy kind in the table (for this test only), its file, and the detectors it opened."""
    opened = []

    def open_toy(path, logs):
        opened.append(ShiftedBoxes(json.loads(Path(path).read_text())))
        return opened[-1]

    monkeypatch.setitem(KINDS, "toy", DetectorKind("toy", "toys", open_toy))
    path = tmp_path / "mine.toy.json"
    path.write_text(json.dumps(TOY))
    return path, opened


def test_a_kind_added_to_the_table_is_served_and_indexed_like_the_shipped_ones(tmp_path, tiny_log, toy_kind):
    toy, opened = toy_kind
    zoo = write_small_zoo(tmp_path / "zoo", ("none",))
    log = read_log(tiny_log)
    srv = serve([str(tiny_log)], zoo, host="127.0.0.1", port=free_port(), block=False, files={"toy": {"mine": toy}})
    try:
        inspection = srv.shared.inspection
        assert inspection.variants == ["none", "mine"]
        result = inspection.run(log.frames[1], "mine")
    finally:
        srv.stop()
    p = result.predictions
    np.testing.assert_allclose(p["scores"][:2], TOY["scores"], rtol=1e-5)
    assert p["classes"][:2].tolist() == TOY["classes"]
    np.testing.assert_allclose(p["boxes"][:2, 0], [11.0, 21.0])  # moved by frame 1's index
    priors, lidar, frame = opened[0].given[-1]
    assert priors is None and lidar is None and frame.index == 1  # what it declared, nothing more

    specs = detector_specs(zoo, ["none"], files={"toy": {"mine": str(toy)}})
    assert specs["mine"].kind == "toy" and specs["mine"].backbone == str(zoo / "backbone")
    build_index([log], specs, tmp_path / "index")
    index = FailureIndex.open(tmp_path / "index", [log], keys={n: s.key() for n, s in specs.items()})
    rows = index.query(
        "SELECT frame, count(*) AS kept FROM predictions WHERE variant = 'mine' AND score > 0.5 GROUP BY frame "
        "ORDER BY frame"
    )
    assert rows == [{"frame": f.index, "kept": 2} for f in log.frames]


def test_a_checkpoint_file_is_one_more_detector_beside_the_folders_variants(tmp_path, tiny_log):
    zoo = write_small_zoo(tmp_path / "zoo", ("none",))
    log = read_log(tiny_log)
    files = files_by_kind({"checkpoint": {"again": str(detector_path(zoo, "none"))}})
    inspection = Inspection(zoo / "backbone", zoo, open_files(files, [log]))
    assert inspection.variants == ["none", "again"]
    assert inspection.model("again").variant == "none"  # declared: what its config says
    again, shipped = (inspection.run(log.frames[0], v).predictions for v in ("again", "none"))
    np.testing.assert_array_equal(again["boxes"], shipped["boxes"])
    np.testing.assert_array_equal(again["scores"], shipped["scores"])


def test_files_are_named_by_kind_or_by_option_and_each_name_is_one_detector():
    assert files_by_kind({"trace": {"a": "a.safetensors"}}, results={"b": "b.json"}, traces=None) == {
        "trace": {"a": "a.safetensors"},
        "results": {"b": "b.json"},
    }
    assert files_by_kind(None, results={}, traces={}) == {}
    with pytest.raises(UserError, match="'a': one name for two detectors"):
        files_by_kind({"trace": {"a": "a.safetensors"}}, results={"a": "a.json"})
    with pytest.raises(UserError, match="'film': not a kind of detector"):
        files_by_kind({"film": {"a": "a.mp4"}})
