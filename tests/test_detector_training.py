"""Decoder training: the loss falls, checkpoints fit their config, DDP keeps ranks in step."""

from __future__ import annotations

import json
import os
import socket
from dataclasses import asdict

import pytest
import torch
import torch.multiprocessing as mp

from model.checkpoint import CheckpointError, checkpoint_paths
from model.data.log import read_log
from model.detector.box_coding import decode_boxes
from model.detector.decoder import DetectorConfig, FrameInputs, PriorDETR3D, self_attention
from model.detector.interface import camera_tensors
from model.detector.loading import load_detector
from model.detector.losses import SetCriterion
from model.detector.targets import frame_targets
from model.detector.training import DetectorTrainConfig, train_detector
from model.priors.oracle import OracleSource
from tests.support import stand_in_features, tiny_detector_config


@pytest.mark.parametrize("priors", ["none", "feat,loc,query", "feat,lidar"])
def test_a_few_training_steps_lower_the_loss(tiny_log, priors):
    log = read_log(tiny_log)
    frame = log.frames[0]
    oracle = OracleSource(stand_in_features)
    inputs, cams = oracle(frame), camera_tensors(log.rig)
    lidar = torch.from_numpy(frame.lidar())
    torch.manual_seed(0)
    model = PriorDETR3D(tiny_detector_config(priors))
    criterion = SetCriterion()
    optimizer = torch.optim.AdamW(model.parameters(), lr=2e-3)
    targets = [frame_targets(frame, 60.0)]
    losses = []
    for _ in range(25):
        outputs, _ = model.forward_frame(inputs, cams, lidar)
        loss = criterion([{k: v[None] for k, v in o.items()} for o in outputs], targets)["total"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert sum(losses[-3:]) / 3 < 0.7 * sum(losses[:3]) / 3


def test_checkpoint_that_does_not_fit_the_config_fails_in_one_line(tiny_log, tmp_path):
    log = read_log(tiny_log)
    oracle = OracleSource(stand_in_features)
    config = tiny_detector_config("feat,loc")
    path, model = train_detector([log], oracle, tmp_path / "run", config, DetectorTrainConfig(epochs=1), progress=False)
    loaded, doc = load_detector(path)
    assert doc["config"]["priors"]["location"] is True
    meta = checkpoint_paths(path)[1]
    raw = json.loads(meta.read_text())
    raw["config"]["embed_dim"] = 64
    meta.write_text(json.dumps(raw))
    with pytest.raises(CheckpointError, match="shape") as e:
        load_detector(path)
    assert "\n" not in str(e.value)


def test_a_fine_tuning_stage_starts_from_the_checkpoint_and_continues_its_history(tiny_log, tmp_path):
    from model.errors import UserError

    log = read_log(tiny_log)
    oracle = OracleSource(stand_in_features)
    config = tiny_detector_config("feat,loc")
    first, model = train_detector([log], oracle, tmp_path / "a", config, DetectorTrainConfig(epochs=2), progress=False)
    frames = len(log.frames)
    stage = DetectorTrainConfig(
        epochs=1, lr=1e-9, warmup_steps=1, spare_suppressed=True, init=str(tmp_path / "a/detector")
    )
    path, tuned = train_detector([log], oracle, tmp_path / "b", config, stage, progress=False)
    # With a vanishing learning rate the stage leaves the weights where the checkpoint had them.
    for (name, a), b in zip(model.state_dict().items(), tuned.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-5), name
    history = load_detector(path)[1]["history"]
    steps = -(-frames // 4)
    assert history["init"]["epoch"] == 2 and history["init"]["step"] == 2 * steps
    assert [e["epoch"] for e in history["epochs"]] == [1, 2, 3]
    assert history["loss"][-1]["step"] == 3 * steps and history["loss"][-1]["epoch"] == 3
    assert history["train_config"]["init"] == str(tmp_path / "a/detector")
    from inspector.report import _stages

    assert _stages(history) == "2 plain + 1 sparing"  # the report's Training table
    # The training time counts both stages, on this machine.
    before = load_detector(first)[1]["history"]
    assert 0 < before["seconds"] < history["seconds"]
    assert history["machines"] == before["machines"] and history["machines"][0]["processes"] == 1
    assert "seconds_partial" not in history  # the first stage was clocked
    # Another variant's checkpoint is refused in one line, naming it.
    with pytest.raises(UserError, match="another configuration") as e:
        train_detector([log], oracle, tmp_path / "c", tiny_detector_config("feat"), stage, progress=False)
    assert str(checkpoint_paths(first)[1]) in str(e.value) and "\n" not in str(e.value)


def _ddp_worker(rank: int, world: int, port: int, log_dir: str, out: str, result: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE=str(world), RANK=str(rank))
    torch.set_num_threads(1)
    log = read_log(log_dir)
    _, model = train_detector(
        [log], OracleSource(stand_in_features), out, tiny_detector_config("feat,loc,query"),
        DetectorTrainConfig(epochs=2, warmup_steps=1), progress=False,
    )  # fmt: skip
    from safetensors.torch import save_file

    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, f"{result}.{rank}.safetensors")
    torch.distributed.destroy_process_group()


def test_two_process_gloo_ddp_gives_the_same_weights_on_both_ranks(tmp_path):
    from safetensors.torch import load_file

    from tests.conftest import write_tiny_log

    log = write_tiny_log(tmp_path / "log", frames=4)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    result = str(tmp_path / "weights")
    mp.start_processes(
        _ddp_worker, args=(2, port, str(log), str(tmp_path / "run"), result), nprocs=2, join=True, start_method="spawn"
    )
    a, b = load_file(f"{result}.0.safetensors"), load_file(f"{result}.1.safetensors")
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    torch.manual_seed(0)  # train_detector's seed: the same initial weights
    initial = PriorDETR3D(tiny_detector_config("feat,loc,query")).state_dict()
    assert sum(not torch.equal(a[k], initial[k]) for k in a) > len(a) // 2  # training moved them


@pytest.mark.parametrize("priors", ["none", "feat,loc,query", "feat,lidar"])
def test_a_padded_batch_predicts_what_each_frame_predicts_alone(tmp_path, priors):
    from tests.conftest import write_tiny_log

    log = read_log(write_tiny_log(tmp_path / "log", frames=3))
    oracle = OracleSource(stand_in_features)
    cams = camera_tensors(log.rig)
    frames = [FrameInputs(oracle(f), cams, torch.from_numpy(f.lidar())) for f in log.frames]
    if priors == "feat,loc,query":  # frames with different numbers of ray queries, one with none
        frames[0].priors.detections = [
            d if c == 0 else type(d).empty() for c, d in enumerate(frames[0].priors.detections)
        ]
        frames[2].priors.detections = [type(d).empty() for d in frames[2].priors.detections]
    torch.manual_seed(0)
    model = PriorDETR3D(tiny_detector_config(priors)).eval()
    with torch.no_grad():
        batched, traces = model(frames, trace="full")
        for b, frame in enumerate(frames):
            alone, trace = model.forward_frame(frame.priors, frame.cameras, frame.lidar, trace="full")
            n = len(alone[-1]["logits"])
            assert int(batched[-1]["valid"][b].sum()) == n
            for key in ("logits", "boxes"):
                assert torch.allclose(batched[-1][key][b, :n], alone[-1][key], atol=1e-5), key
            assert torch.allclose(traces[b].layers[-1].weights, trace.layers[-1].weights, atol=1e-6)
    if priors == "feat,loc,query":
        assert [int(v.sum()) for v in batched[0]["valid"]][2] == 0 < int(batched[0]["valid"][1].sum())
    # A frame without queries in the batch leaves the loss and every gradient finite.
    model.train()
    targets = [frame_targets(f, 60.0) for f in log.frames]
    SetCriterion()(model(frames)[0], targets)["total"].backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def test_padded_query_slots_are_never_matched_and_take_no_loss():
    torch.manual_seed(0)
    logits = torch.randn(2, 5, 2, requires_grad=True)
    code = torch.randn(2, 5, 8, requires_grad=True)
    valid = torch.tensor([[True, True, True, True, True], [True, True, False, False, False]])
    targets = [
        {"classes": torch.tensor([0, 1, 0]), "boxes": torch.tensor([[5.0, 0, 0, 4, 2, 1.5, 0]] * 3)},
        {"classes": torch.tensor([1, 0, 1]), "boxes": torch.tensor([[5.0, 0, 0, 4, 2, 1.5, 0]] * 3)},
    ]
    criterion = SetCriterion()
    indices = criterion.matcher(logits.detach(), decode_boxes(code.detach()), targets, valid)
    assert set(indices[1][0].tolist()) == {0, 1}  # two real queries for three boxes
    criterion([{"logits": logits, "code": code, "valid": valid}], targets)["total"].backward()
    assert logits.grad[1, 2:].abs().sum() == 0 and code.grad[1, 2:].abs().sum() == 0
    assert logits.grad[1, :2].abs().sum() > 0


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_asking_for_a_gpu_that_is_not_there_is_one_line(capsys):
    from inspector.cli import main

    assert main(["train", "--priors", "none", "--logs", "sample_logs", "--out", "unused", "--device", "cuda"]) == 2
    err = capsys.readouterr().err
    assert "--device: cuda asked for, but torch sees no GPU" in err and err.count("\n") == 1


def test_ray_coding_starts_at_the_prior_and_moves_along_the_ray_in_metres(tiny_log):
    from model.detector.decoder import RAY_SCALES
    from model.detector.sampling import project_points
    from model.detector.trace import FROM_RAY

    log = read_log(tiny_log)
    priors, cams = OracleSource(stand_in_features)(log.frames[0]), camera_tensors(log.rig)
    torch.manual_seed(0)
    model = PriorDETR3D(tiny_detector_config("feat,loc,query")).eval()
    assert model.config.centre_coding == "ray"
    _, _, ref_norm, origins, axes = model.initial_queries(priors, cams, None)
    rays = origins.kind == FROM_RAY
    assert rays.sum() > 3
    with torch.no_grad():
        outputs, trace = model.forward_frame(priors, cams, trace=True)
        # Block 1 starts where the rays put the queries (the offset's output layer starts at zero).
        assert torch.allclose(outputs[0]["code"][:, :3], trace.initial_reference, atol=1e-5)
        model.reg_heads[0][-1].bias[:3] = torch.tensor([1.0, 0.0, 0.0])  # one unit along the ray
        moved, _ = model.forward_frame(priors, cams)
    ref = trace.initial_reference
    step = moved[0]["code"][:, :3] - ref
    assert torch.allclose(step.norm(dim=-1)[rays], torch.full((int(rays.sum()),), RAY_SCALES[0]), atol=1e-4)
    # Moving along the axis keeps the query on its ray: it projects onto the same pixel.
    inside = rays & (ref.abs() < 50).all(dim=-1)
    for q in torch.nonzero(inside).flatten().tolist():
        c = int(origins.camera[q])
        ends = torch.stack([ref[q], ref[q] + step[q]])
        uv, _ = project_points(ends, cams["K"][c : c + 1], cams["T_cam_ego"][c : c + 1])
        assert torch.allclose(uv[0, 0], uv[0, 1], atol=1e-2)
    # The three axes are orthogonal, the second horizontal, scaled to RAY_SCALES metres.
    gram = axes[rays] @ axes[rays].transpose(1, 2)
    assert torch.allclose(gram, torch.diag(torch.tensor(RAY_SCALES) ** 2).expand_as(gram), atol=1e-5)
    assert axes[rays, 1, 2].abs().max() < 1e-6


def test_a_config_written_before_centre_coding_existed_reads_as_the_sigmoid_coding(tmp_path):
    from model.checkpoint import config_from_json, config_to_json

    raw = config_to_json(tiny_detector_config("feat,loc"))
    del raw["centre_coding"]
    config = config_from_json(DetectorConfig, raw, tmp_path / "old.json")
    assert config.centre_coding == "sigmoid"
    with pytest.raises(CheckpointError, match="centre_coding"):
        config_from_json(DetectorConfig, {**raw, "centre_coding": "polar"}, tmp_path / "bad.json")


def test_a_run_state_written_before_spare_suppressed_existed_resumes_and_another_setting_does_not(tmp_path):
    from model.errors import UserError
    from model.training_state import resume_training_state, save_training_state

    config = tiny_detector_config("feat,loc")
    model = PriorDETR3D(config)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    old = asdict(DetectorTrainConfig())
    del old["spare_suppressed"]  # as runs wrote it before the field
    history = {"loss": [], "epochs": [], "train_frames": 1, "world_size": 1}
    save_training_state(tmp_path / "last", "detector-training-state", config, model, optimizer, 7, old, history)
    now = DetectorTrainConfig()
    keys = ("loss", "epochs", "train_frames", "world_size")
    step, _ = resume_training_state(
        tmp_path / "last", "detector-training-state", config, model, optimizer,
        asdict(now), keys, now.ADDED_FIELDS,
    )  # fmt: skip
    assert step == 7
    sparing = asdict(DetectorTrainConfig(spare_suppressed=True))
    with pytest.raises(UserError, match="another configuration"):
        resume_training_state(
            tmp_path / "last", "detector-training-state", config, model, optimizer, sparing, keys, now.ADDED_FIELDS
        )


def test_spare_radii_take_the_suppression_radii_by_default_and_refuse_a_wrong_count_or_sign():
    from model.detector.training import spare_radii

    assert spare_radii("", 2, (2.0, 0.7, 9.0)) == (2.0, 0.7)
    assert spare_radii("2.0,0", 2, (2.0, 0.7)) == (2.0, 0.0)
    for bad in ("2.0", "2,0,1", "2,-1", "x,1", "2,,"):
        with pytest.raises(ValueError, match="expected 2 comma-separated metres"):
            spare_radii(bad, 2, (2.0, 0.7))


def test_a_runs_clock_leaves_out_the_time_its_process_was_stopped(monkeypatch):
    """A heartbeat that comes late by more than STOPPED_AFTER_S (the process was stopped: Ctrl-Z,
    SIGSTOP) adds its lateness to the stopped seconds, a busy process's small lateness does not,
    and a clock's lap leaves the stopped time out (a fake clock: no real time passes)."""
    import model.training_state as ts

    now = [0.0]

    def beat(late: float) -> None:
        ts._beat(lambda: now[0], lambda s: now.__setitem__(0, now[0] + s + late))

    monkeypatch.setitem(ts._stopped, "seconds", 0.0)
    beat(0.0)
    beat(ts.STOPPED_AFTER_S)  # late, as a thread of a busy process may be: not a stop
    assert ts._stopped["seconds"] == 0.0
    monkeypatch.setattr(ts.time, "monotonic", lambda: now[0])
    monkeypatch.setattr(ts, "stopped_seconds", lambda: ts._stopped["seconds"])
    history = {}
    clock = ts.TrainingClock(history)
    now[0] += 1.0  # a second of training
    beat(3.0)  # half a second of heartbeat, then stopped for three seconds
    clock.lap()
    assert ts._stopped["seconds"] == 3.0 and history["seconds"] == 1.5


def test_a_runs_clock_sums_its_resumes_and_names_each_machine_once(monkeypatch):
    import model.training_state as ts
    from inspector.report import trained_on

    now = [100.0]
    monkeypatch.setattr(ts.time, "monotonic", lambda: now[0])
    history = {"seconds": "an hour", "machines": "a laptop"}  # what a damaged state might hold
    clock = ts.TrainingClock(history)
    assert history["seconds"] == 0.0 and len(history["machines"]) == 1
    now[0] += 30.0
    clock.lap()
    now[0] += 12.0
    clock.lap()
    assert history["seconds"] == 42.0
    now[0] += 86400.0  # a day away: not counted, the clock starts again with the resumed run
    resumed = ts.TrainingClock(history)  # the same machine
    now[0] += 3600.0
    resumed.lap()
    assert history["seconds"] == 42.0 + 3600.0 and len(history["machines"]) == 1
    other = dict(history["machines"][0], cpu="another CPU", threads=8)
    history["machines"].append(other)
    hours, machine = trained_on(history)
    assert hours == f"{3642 / 3600:.2f}" and machine.count("threads") == 2 and "another CPU, 1 x 8 threads" in machine
    assert trained_on({}) == ("-", "-")  # a checkpoint from before the clock
    assert ts.TrainingClock({"seconds": float("inf")}).history["seconds"] == 0.0
    assert trained_on({"seconds": 7200.0, "seconds_partial": True})[0] == ">= 2.00"  # a stage after one


def test_the_decoders_self_attention_is_the_torch_modules_bit_for_bit_with_padding_and_gradients():
    torch.manual_seed(0)
    attn = torch.nn.MultiheadAttention(32, 4, batch_first=True)
    for b, q, padded in ((1, 50, False), (3, 40, True)):
        x, values = torch.randn(b, q, 32, requires_grad=True), torch.randn(b, q, 32)
        padding = None
        if padded:
            padding = torch.zeros(b, q, dtype=torch.bool)
            padding[1, 25:] = padding[2, 3:] = True
        ours = self_attention(attn, x, values, padding)
        theirs = attn(x, x, values, key_padding_mask=padding, need_weights=False)[0]
        assert torch.equal(ours, theirs)
        upstream = torch.randn_like(ours)
        g_ours = torch.autograd.grad((ours * upstream).sum(), [x, attn.in_proj_weight], retain_graph=True)
        g_theirs = torch.autograd.grad((theirs * upstream).sum(), [x, attn.in_proj_weight])
        for a, c in zip(g_ours, g_theirs):
            assert torch.allclose(a, c, rtol=0, atol=1e-5)
    attn.eval()
    x = torch.randn(2, 30, 32)
    assert torch.equal(self_attention(attn, x, x, None), attn(x, x, x, need_weights=False)[0])
