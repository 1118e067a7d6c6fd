"""Decoder traces from outside: the trace file format, any decoder recorded through forward hooks,
and the inspector drawing a trace file as it draws the live model."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from inspector.cli import main
from model.classes import CLASS_NAMES
from model.data.log import read_log
from model.data.nuscenes.results import sample_tokens
from model.detector.inspection import Inspection
from model.detector.interface import camera_tensors
from model.detector.results import TraceDetector
from model.detector.trace_file import FrameTrace, read_trace_file, write_traces
from model.detector.what_ifs import WhatIf
from model.detector.zoo import detector_path
from model.errors import UserError
from model.priors.oracle import OracleKnobs
from model.trace_capture import Cameras, HookSet, TraceCapture
from tests.conftest import write_small_zoo
from tests.support import SAMPLE_LOG, SHIPPED, write_tiny_trace


def our_decoder_hooks(num_layers: int) -> HookSet:
    """Our decoder's hook set, as docs/trace-format.md gives it: module inputs and outputs only."""
    return HookSet(
        layers=[f"layers.{i}.cross_attn" for i in range(num_layers)],
        # CrossAttention.forward(query, ref_norm, ref, features, cameras, image_size, trace)
        reference=lambda args, kwargs: args[2],
        head="",  # PriorDETR3D.forward returns (a dict per block, traces)
        outputs=lambda out: (
            torch.stack([torch.sigmoid(o["logits"]) for o in out[0]]),
            torch.stack([o["boxes"] for o in out[0]]),
            out[0][0]["valid"],
        ),
        weights=[f"layers.{i}.cross_attn.weights" for i in range(num_layers)],
        weights_of=lambda out: torch.sigmoid(out).unflatten(-1, (6, out.shape[-1] // 6)),
    )


def _cameras(rig) -> Cameras:
    cams = camera_tensors(rig)
    K4 = torch.zeros(len(rig.cameras), 3, 4)
    K4[:, :, :3] = cams["K"]
    projection = (K4 @ cams["T_cam_ego"]).numpy()  # ego -> pixels
    return Cameras(projection, np.array([[c.width, c.height] for c in rig.cameras]))


def test_our_decoder_recorded_through_hooks_alone_gives_its_own_trace(tmp_path, tiny_log):
    zoo = write_small_zoo(tmp_path / "zoo", ("feat,loc,query",))
    inspection = Inspection(zoo / "backbone", zoo)
    model = inspection.model("feat,loc,query")
    frame = read_log(tiny_log).frames[0]
    priors = inspection.priors(frame, WhatIf(oracle=OracleKnobs()))  # ground-truth boxes: rays to follow
    with torch.no_grad(), TraceCapture(model, our_decoder_hooks(model.num_layers)) as capture:
        _, live = model.forward_frame(priors, camera_tensors(frame.rig), trace="full")
    (got,) = capture.frames([_cameras(frame.rig)])
    assert len(live.origins) > 0 and got.reference.shape == (model.num_layers, len(live.origins), 3)
    for k, layer in enumerate(live.layers):
        assert np.allclose(got.reference[k], layer.reference.numpy(), atol=1e-5)
        assert np.allclose(got.boxes[k], layer.boxes.numpy(), atol=1e-5)
        assert np.allclose(got.scores[k], layer.scores.numpy(), atol=1e-6)
        assert (got.valid[k] == layer.valid.numpy()).all()
        seen = layer.valid.numpy()
        assert np.allclose(got.uv[k][seen], layer.uv.numpy()[seen], atol=1e-3)  # pixels
        assert np.allclose(got.weights[k], layer.weights.numpy(), atol=1e-6)


def test_a_hook_set_naming_no_submodule_is_refused(tmp_path):
    zoo = write_small_zoo(tmp_path / "zoo", ("none",))
    model = Inspection(zoo / "backbone", zoo).model("none")
    hooks = our_decoder_hooks(model.num_layers)
    hooks.layers[1] = "decoder.layers.1"
    with pytest.raises(ValueError, match="'decoder.layers.1' is not a submodule of PriorDETR3D"):
        TraceCapture(model, hooks)


@pytest.fixture(scope="module")
def dumped(tmp_path_factory):
    """The shipped +feat +loc +query decoder's traces of a sample log, written by eval."""
    tmp = tmp_path_factory.mktemp("traces")
    path = tmp / "traces.safetensors"
    common = ["--logs", SAMPLE_LOG, "--backbone", str(SHIPPED / "backbone"), "--cache", str(tmp / "cache")]
    checkpoint = ["--checkpoint", str(detector_path(SHIPPED, "feat,loc,query"))]
    assert main(["eval", *checkpoint, *common, "--dump-traces", str(path)]) == 0
    return path


def test_the_inspector_draws_a_trace_file_as_it_draws_the_live_model(tmp_path):
    """The live decoder's traces, written as eval --dump-traces writes them, then opened as one
    more detector: the camera views, the BEV, the rays and the Query tab are the same."""
    from inspector.commands.detector import write_decoder_traces
    from inspector.frame_view import DrawOptions, bev_view, camera_tiles, camera_views, result_drawables
    from inspector.panels import query_text

    log = read_log(SAMPLE_LOG)
    frames = log.frames[:3]
    inspection = Inspection(SHIPPED / "backbone", SHIPPED)
    lives = [inspection.run(frame, "feat,loc,query", full=True) for frame in frames]
    path = tmp_path / "traces.safetensors"
    write_decoder_traces(path, [log], [(f, r.trace) for f, r in zip(frames, lives)], "test")
    file = read_trace_file(path)
    inspection = Inspection(SHIPPED / "backbone", SHIPPED, detectors={"file": TraceDetector(file, [log])})
    assert inspection.variants[-1] == "file" and inspection.model("file").num_layers == 6
    for frame, live in zip(frames, lives):
        read = inspection.run(frame, "file", full=True)
        assert len(read.trace.origins) == len(live.trace.origins) > 0
        for a, b in zip(live.predictions.values(), read.predictions.values()):
            assert np.allclose(a, b, atol=1e-5)
        images = [frame.image(c) for c in frame.rig.camera_names]
        bases = camera_tiles(frame, images)
        rays = np.flatnonzero(live.trace.origins.kind.numpy() == 1)
        for layer in (0, 3, -1):
            # The query with the best score, so a box, its path and its sampling points all show.
            query = int(live.trace.layers[layer].scores.max(1).values.argmax())
            options = DrawOptions(layer=layer, query=query, min_score=0.2)
            drawn = [result_drawables(frame, r, options) for r in (live, read)]
            pictures = [(camera_views(frame, images, bases, d, options), bev_view(frame, d, options)) for d in drawn]
            for a, b in zip(*pictures):  # the same pictures, but for a stray anti-aliased pixel
                assert a.shape == b.shape and (a != b).any(axis=-1).mean() < 1e-4
            assert np.allclose(drawn[0].rays, drawn[1].rays, atol=1e-4) and len(drawn[0].rays) == len(
                np.unique(live.trace.origins.detection.numpy()[rays] + 1000 * live.trace.origins.camera.numpy()[rays])
            )
            # The Query tab's table and weights agree; only the origin line says where it came from.
            text = [query_text(r, frame, query, layer % 6).splitlines() for r in (live, read)]
            assert text[0][1:] == text[1][1:] and "trace file" in text[1][0]


def test_eval_dump_traces_writes_every_frame_with_every_field(dumped):
    """eval's traces run on the feature cache's priors: the live model's within its rounding."""
    log = read_log(SAMPLE_LOG)
    file = read_trace_file(dumped)
    assert len(file.traces) == len(log) and file.num_layers == 6
    assert [f["sample_token"] for f in file.header.frames] == sample_tokens(log)
    live = Inspection(SHIPPED / "backbone", SHIPPED).run(log.frames[0], "feat,loc,query", full=True)
    for k, layer in enumerate(live.trace.layers):
        got, want = file.traces[0].boxes[k], layer.boxes.numpy()
        assert np.abs(got[:, :6] - want[:, :6]).max() < 0.02, np.abs(got[:, :6] - want[:, :6]).max()
        # Yaw, across the +-pi seam. A middle block may regress a query's (sin, cos) near zero, where
        # the rounding of the cached features turns its angle: the last block's must all agree.
        agree = np.isclose(np.cos(got[:, 6] - want[:, 6]), 1.0, atol=1e-3)
        assert agree.mean() > 0.99 and (agree.all() or k < len(live.trace.layers) - 1), np.flatnonzero(~agree)
    header = json.loads(json.dumps(file.header.to_json()))
    assert header["conventions"]["frame"] == "ego" and header["classes"] == list(CLASS_NAMES)
    t = file.traces[0]
    layers, queries = t.reference.shape[:2]
    assert t.uv.shape == (layers, 6, queries, 2) and t.weights.shape == (layers, queries, 6, 3)
    assert (t.origin_kind == 1).all() and (t.origin_camera >= 0).all()  # every query is on a ray


def test_a_sensor_frame_trace_with_nuscenes_classes_and_w_l_order_reads_into_the_ego_frame(tiny_log, tmp_path):
    log = read_log(tiny_log)
    path = write_tiny_trace(tmp_path / "t.safetensors", log)
    plain = read_trace_file(path)
    # The same trace, written in a sensor frame turned 90 degrees and 1 m up, with sizes (w, l).
    T = np.array([[0.0, -1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 1.0]])
    inverse = np.linalg.inv(T)
    moved = []
    for t in plain.traces:
        boxes = t.boxes.copy()
        boxes[..., :3] = boxes[..., :3] @ inverse[:3, :3].T + inverse[:3, 3]
        boxes[..., 6] -= np.pi / 2
        boxes[..., [3, 4]] = boxes[..., [4, 3]] * [0.5, 1.0]  # (w, l) with w half of l, so a swap shows
        moved.append(FrameTrace(boxes[..., :3].copy(), boxes, t.scores, T_ego_trace=T))
    header = plain.header
    header.frame, header.box_order = "sensor", "x,y,z,w,l,h,yaw"
    other = read_trace_file(write_traces(tmp_path / "s.safetensors", header, moved))
    frame = log.frames[0]
    a = TraceDetector(plain, [log]).forward_frame(None, None, trace=True, frame=frame)
    b = TraceDetector(other, [log]).forward_frame(None, None, trace=True, frame=frame)
    for layer_a, layer_b in zip(a[1].layers, b[1].layers):
        assert np.allclose(layer_a.reference, layer_b.reference, atol=1e-5)
        assert np.allclose(layer_a.boxes[:, [0, 1, 2, 3, 5]], layer_b.boxes[:, [0, 1, 2, 3, 5]], atol=1e-5)
        assert np.allclose(layer_b.boxes[:, 3], 2 * layer_b.boxes[:, 4])  # l read from the second size column
        assert np.allclose(np.cos((layer_a.boxes[:, 6] - layer_b.boxes[:, 6]).numpy()), 1.0, atol=1e-5)
    assert np.allclose(a[1].layers[0].scores, plain.traces[0].scores[0])  # car -> vehicle, pedestrian -> human


@pytest.mark.parametrize(
    "change, expected",
    [
        (lambda t, h: setattr(t[1], "boxes", t[1].boxes[:1]), "1.boxes: 1 layers where the frame's other fields"),
        (lambda t, h: setattr(t[0], "scores", t[0].scores[..., :1]), "0.scores: 1 classes where the header lists 2"),
        (lambda t, h: t[2].boxes.__setitem__((0, 0, 4), np.nan), "2.boxes: expected finite float32"),
        (lambda t, h: t[1].boxes.__setitem__((0, 0, 3), 5e3), "1.boxes: expected sizes of 0 to 1000 m"),
        (lambda t, h: setattr(t[0], "origin_kind", np.ones(3, np.int64)), "0.origin_camera: every ray query"),
        (lambda t, h: setattr(t[0], "T_ego_trace", np.eye(4)), "0.T_ego_trace: given, but conventions.frame is ego"),
        (lambda t, h: setattr(h, "classes", ["car", "dragon"]), "classes: expected a list of class names"),
        (lambda t, h: setattr(h, "frame", "lidar"), "conventions.frame: expected one of ego, sensor"),
        (lambda t, h: setattr(h, "frame", "sensor"), "0.T_ego_trace: missing"),
        (lambda t, h: setattr(t[0], "uv", np.zeros((2, 2, 3, 2))), "0.valid: missing (uv and valid come together)"),
        (lambda t, h: t.__setitem__(1, FrameTrace(t[0].reference[:1], t[0].boxes[:1], t[0].scores[:1])),
         "1.reference: 1 layers, frame 0 has 2"),
    ],
)  # fmt: skip
def test_a_broken_trace_is_refused_in_one_line_naming_the_field(tiny_log, tmp_path, change, expected):
    log = read_log(tiny_log)
    good = read_trace_file(write_tiny_trace(tmp_path / "good.safetensors", log))
    change(good.traces, good.header)
    with pytest.raises(UserError) as e:
        write_traces(tmp_path / "bad.safetensors", good.header, good.traces)
    assert expected in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "bad.safetensors").exists()  # the writer checks before it writes


def test_inspect_refuses_a_trace_of_other_frames_or_cameras_in_one_line(tiny_log, tmp_path, capsys):
    log = read_log(tiny_log)
    zoo = write_small_zoo(tmp_path / "zoo", ("none",))
    stranger = write_tiny_trace(tmp_path / "a.safetensors", log, frames=[{"sample_token": "nope"}] * len(log))
    other_cams = write_tiny_trace(tmp_path / "b.safetensors", log, cameras=["CAM_FRONT", "CAM_SIDE"])
    base = ["inspect", str(tiny_log), "--checkpoints", str(zoo), "--host", "127.0.0.1", "--port", "0"]
    for path, expected in (
        (stranger, "frames[0]: sample_token 'nope' is a frame of none of the logs"),
        (other_cams, "cameras: CAM_SIDE is not a camera of the log"),
        (tmp_path / "missing.safetensors", "file is missing"),
    ):
        assert main([*base, "--traces", f"t={path}"]) == 2
        err = capsys.readouterr().err.strip()
        assert expected in err and str(path) in err and len(err.splitlines()) == 1, err
