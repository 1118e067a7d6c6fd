"""``priorlens train``, ``priorlens eval`` and ``priorlens cache``: the DETR3D decoder with 2D
priors, and the backbone's feature cache it trains on."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from model.detector.variants import DECODER_VARIANTS
from model.detector.zoo import SHIPPED
from model.errors import UserError


def add(sub: argparse._SubParsersAction) -> None:
    add_train(sub)
    add_eval(sub)
    add_cache(sub)


def add_precision(p: argparse.ArgumentParser, default: str) -> None:
    """``--backbone-precision``: the CNN in float32, in bfloat16, or ``auto`` (bfloat16 on CPUs with
    AMX, ``model.priors.sources.bfloat16_pays``); a cache keeps each precision in a folder of its own."""
    from model.priors.sources import PRECISIONS

    p.add_argument(
        "--backbone-precision", default=default, choices=PRECISIONS,
        help=f"the backbone's arithmetic (default {default}; auto: bfloat16 where the CPU has AMX)",
    )  # fmt: skip


def _priors_source(a: argparse.Namespace, logs, device: str = "cpu"):
    """The 2D priors of a frame: the backbone's, through the feature cache, or with ``--oracle``
    the ground-truth oracle's boxes, semantic and depth maps around the backbone's features."""
    from model.detector.training import distributed_context
    from model.priors.cache import FeatureCache
    from model.priors.oracle import OracleSource
    from model.priors.sources import BackboneSource

    cache = FeatureCache(a.cache, BackboneSource(a.backbone, precision=a.backbone_precision))
    rank, _ = distributed_context(device)
    if rank == 0:
        cache.build(logs)  # one pass of the backbone; later epochs read it back
    if not a.oracle:
        return cache
    oracle = OracleSource(cache.source.features)
    return lambda frame: oracle.with_features(frame, cache(frame).features)


def add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the DETR3D decoder with 2D priors, or the single-camera baseline")
    p.add_argument(
        "--model", choices=("decoder", "single-camera"), default="decoder",
        help="decoder (default): the DETR3D decoder with --priors; single-camera: the paper's Table 3 baseline",
    )  # fmt: skip
    p.add_argument(
        "--priors", default=None, help=f"the decoder's variant, one of {', '.join(DECODER_VARIANTS)} (--model decoder)"
    )
    p.add_argument("--logs", nargs="+", required=True, help="training logs (log folders or folders of logs)")
    p.add_argument("--out", required=True, help="run folder (resumed when it holds an unfinished run)")
    p.add_argument("--backbone", default=str(SHIPPED / "backbone"), help="frozen backbone checkpoint")
    p.add_argument("--cache", default="data/cache", help="feature cache folder")
    add_precision(p, "float32")
    p.add_argument("--epochs", type=int, default=12)
    p.add_argument("--lr", type=float, default=4e-4)
    p.add_argument("--batch-size", type=int, default=4, help="frames per optimizer step (and process)")
    p.add_argument("--oracle", action="store_true", help="ground-truth 2D priors (the decoder's upper bound)")
    p.add_argument("--device", default="cpu", help="cpu (default) or cuda: train on the GPU (nccl under torchrun)")
    p.add_argument("--max-frames", type=int, default=0, help="train on at most this many frames (0 = all)")
    p.add_argument(
        "--max-logs", type=int, default=0, help="train on the first this many logs, whole worlds (0 = all; data scale)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--max-rays", type=int, default=None, help="most 2D detections made rays per frame (default: the config's)"
    )
    p.add_argument(
        "--depth-points", type=int, default=None, help="points per ray of the depth prior (--priors with depth; 1-12)"
    )
    p.add_argument(
        "--spare-suppressed", action="store_true",
        help="the class loss spares unmatched queries the duplicate suppression would remove (--model decoder)",
    )  # fmt: skip
    p.add_argument(
        "--spare-around", choices=("target", "match"), default="target",
        help="--spare-suppressed measures the radius from the target (default) or from the query matched to it",
    )  # fmt: skip
    p.add_argument(
        "--spare-radius", default="", metavar="V,H",
        help="--spare-suppressed spares within these metres per class (default: the suppression's radii; "
        "2.0,0 spares around vehicles only)",
    )  # fmt: skip
    p.add_argument(
        "--init", default="", metavar="CHECKPOINT",
        help="start from this finished checkpoint's weights (same variant and configuration): a fine-tuning "
        "stage with a fresh optimizer and schedule, its learning history continued",
    )  # fmt: skip
    p.set_defaults(func=run_train)


def run_train(a: argparse.Namespace) -> int:
    from model.data.log import open_logs
    from model.detector.decoder import detector_config
    from model.detector.training import DetectorTrainConfig, distributed_context, train_detector, training_device

    if a.max_rays is not None and not 1 <= a.max_rays <= 4096:
        raise UserError(f"--max-rays: expected 1 to 4096 rays per frame, got {a.max_rays}")
    if (a.model == "decoder") != (a.priors is not None):
        raise UserError("--priors: expected with --model decoder (the default), and only with it")
    if a.spare_suppressed and a.model != "decoder":
        raise UserError("--spare-suppressed: only for --model decoder (the set loss)")
    if a.spare_radius and not a.spare_suppressed:
        raise UserError("--spare-radius: only with --spare-suppressed")
    try:
        if a.model == "decoder":
            fields = {} if a.max_rays is None else {"max_rays": a.max_rays}
            if a.depth_points is not None:
                if "depth" not in a.priors.split(","):
                    raise UserError("--depth-points: only for --priors with depth (the depth-guided rays)")
                fields["depth_points"] = a.depth_points
            config = detector_config(a.priors, **fields)
        else:
            from model.detector.single_camera import SingleCameraConfig

            config = SingleCameraConfig()
    except ValueError as e:
        raise UserError(str(e)) from None
    if a.spare_radius:
        from model.detector.training import spare_radii

        try:
            spare_radii(a.spare_radius, config.num_classes, ())
        except ValueError as e:
            raise UserError(f"--spare-radius: {e}") from None
    if a.epochs < 1 or a.lr <= 0:
        raise UserError(f"--epochs/--lr: expected epochs >= 1 and lr > 0, got {a.epochs} and {a.lr}")
    if not 1 <= a.batch_size <= 256:
        raise UserError(f"--batch-size: expected 1 to 256 frames per step, got {a.batch_size}")
    if a.max_logs < 0:
        raise UserError(f"--max-logs: expected 0 (all) or a number of logs, got {a.max_logs}")
    device = training_device(a.device)
    logs = open_logs(a.logs)
    if a.max_logs:
        logs = logs[: a.max_logs]
    priors_of = _priors_source(a, logs, device)
    if a.model == "single-camera":  # the head reads the backbone's levels at their width
        import dataclasses

        from model.priors.training import load_backbone

        width = load_backbone(a.backbone)[0].config.fpn_channels
        config = dataclasses.replace(config, feature_channels=width)
    rank, world = distributed_context(device)
    if world > 1:
        import torch.distributed as dist

        dist.barrier()  # rank 0 filled the cache
    source = "oracle" if a.oracle else "backbone"
    train = DetectorTrainConfig(
        epochs=a.epochs,
        lr=a.lr,
        batch_size=a.batch_size,
        max_frames=a.max_frames,
        seed=a.seed,
        priors_source=source,
        spare_suppressed=a.spare_suppressed,
        spare_around=a.spare_around,
        spare_radius=a.spare_radius,
        init=a.init,
    )
    if a.model == "decoder":
        path, _ = train_detector(logs, priors_of, Path(a.out), config, train, device=device)
    else:
        from model.detector.training import train_single_camera

        path, _ = train_single_camera(logs, priors_of, Path(a.out), config, train, device=device)
    if rank == 0:
        print(f"wrote {path}")
    return 0


def add_eval(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval", help="3D AP, smearing and reference coverage of a trained decoder, or AP of a results file"
    )
    p.add_argument("--checkpoint", default=None, help="detector checkpoint")
    p.add_argument("--results", default=None, help="a nuScenes results JSON instead of a checkpoint (docs/nuscenes.md)")
    p.add_argument("--logs", nargs="+", required=True, help="logs to evaluate")
    p.add_argument("--backbone", default=str(SHIPPED / "backbone"), help="backbone checkpoint")
    p.add_argument("--cache", default="data/cache", help="feature cache folder")
    add_precision(p, "float32")
    p.add_argument("--json", default=None, help="write the figures as JSON to this file")
    p.add_argument("--dump-predictions", default=None, help="write every frame's predictions and ground truth")
    p.add_argument("--results-out", default=None, help="write the predictions as a nuScenes results JSON")
    p.add_argument(
        "--dump-traces", default=None, help="write every frame's decoder trace as a trace file (docs/trace-format.md)"
    )
    p.add_argument("--oracle", action="store_true", help="ground-truth 2D priors instead of the backbone's")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.set_defaults(func=run_eval)


#: The files ``eval`` writes, by flag.
EVAL_OUTPUTS = ("json", "dump_predictions", "results_out", "dump_traces")


def check_outputs(a: argparse.Namespace, flags=EVAL_OUTPUTS) -> None:
    """Before any work: each output flag names a file (not a folder), no two the same, and none
    that exists unless ``--force`` (an evaluation never replaces a file by surprise)."""
    seen: dict[Path, str] = {}
    for flag in flags:
        value = getattr(a, flag, None)
        if not value:
            continue
        name, path = "--" + flag.replace("_", "-"), Path(value)
        if path.resolve() in seen:
            raise UserError(f"{name}: {path} is also {seen[path.resolve()]}'s file; each output needs its own")
        seen[path.resolve()] = name
        if path.is_dir():
            raise UserError(f"{name}: {path} is a folder; expected a file name")
        if path.exists() and not a.force:
            raise UserError(f"{name}: {path} exists; pass --force to overwrite")


def run_eval(a: argparse.Namespace) -> int:
    from model.atomic import atomic_write_json, atomic_write_text
    from model.data.log import open_logs
    from model.detector.evaluation import evaluate_detector
    from model.detector.loading import load_detector

    if (a.checkpoint is None) == (a.results is None):
        raise UserError("eval: expected --checkpoint or --results (one of them)")
    check_outputs(a)
    logs = open_logs(a.logs)
    if a.results:
        return _eval_results(a, logs)
    if a.dump_traces and len({tuple(log.rig.camera_names) for log in logs}) > 1:
        raise UserError("--dump-traces: the logs have different camera sets; a trace file holds one (one run each)")
    model, doc = load_detector(a.checkpoint)
    traces = []
    on_trace = (lambda frame, trace: traces.append((frame, trace))) if a.dump_traces else None
    figures = evaluate_detector(model, logs, _priors_source(a, logs), progress=True, on_trace=on_trace)
    dumps = figures.pop("predictions")
    print("AP within 50 m at BEV IoU 0.1 and at 4 m centre distance (V vehicle, H human); smear: smeared")
    print("confident predictions per true object; cov: median distance (m) from objects to reference points")
    print(DETECTOR_HEADER)
    print(format_detector_figures(model.variant, figures))
    if a.json:
        atomic_write_json(a.json, figures)
        print(f"wrote {a.json}")
    if a.dump_predictions:
        atomic_write_text(a.dump_predictions, json.dumps({"frames": dumps}) + "\n")
        print(f"wrote {a.dump_predictions}")
    if a.dump_traces:
        write_decoder_traces(a.dump_traces, logs, traces, f"priorlens {model.variant}")
        print(f"wrote {a.dump_traces} ({len(traces)} frames)")
    if a.results_out:
        from model.data.nuscenes.results import results_document

        by_folder = {Path(log.path).name: log for log in logs}  # the dumps name the log folder
        found = {
            (str(by_folder[d["log"]].frames[0].log_dir), d["frame"]): tuple(
                d["predictions"][k] for k in ("boxes", "scores", "classes")
            )
            for d in dumps
        }
        atomic_write_text(a.results_out, json.dumps(results_document(logs, found)) + "\n")
        print(f"wrote {a.results_out}")
    return 0


def write_decoder_traces(path: str, logs, traces: list, detector: str) -> None:
    """Our decoder's full traces ``[(frame, DecoderTrace)]`` as a trace file, frames named by
    sample token and by log and index."""
    from model.classes import CLASS_NAMES
    from model.data.nuscenes.results import sample_tokens
    from model.detector.trace_file import TraceHeader, frame_trace_of, write_traces

    tokens = {}
    for log in logs:
        for frame, token in zip(log.frames, sample_tokens(log)):
            tokens[(str(frame.log_dir), frame.index)] = (log.name, token)
    ids = []
    for frame, _ in traces:
        name, token = tokens[(str(frame.log_dir), frame.index)]
        ids.append({"sample_token": token, "log": name, "frame": frame.index})
    cameras = list(logs[0].rig.camera_names) if logs else []
    header = TraceHeader(classes=list(CLASS_NAMES), cameras=cameras, frames=ids, detector=detector)
    write_traces(path, header, [frame_trace_of(t) for _, t in traces])


def _eval_results(a: argparse.Namespace, logs) -> int:
    """The paper's two APs and nuScenes' of a results file's boxes on the frames of ``logs`` (the
    one evaluation, :func:`model.detector.evaluation.evaluate_frames`)."""
    from model.atomic import atomic_write_json
    from model.data.nuscenes.results import read_results
    from model.detector.evaluation import ap_figures, evaluate_frames, results_predictions

    found = read_results(a.results, logs)
    frames = [frame for log in logs for frame in log.frames]
    evaluation = evaluate_frames(frames, {"results": results_predictions(found)})["results"]
    per_class = ap_figures(evaluation.aps())
    figures = {"frames": len(evaluation.frames), "frames_with_results": len(found), **per_class}
    ap1, ap4 = per_class["ap_bev_iou_0.1"], per_class["ap_centre_4m"]
    print(f"AP within 50 m of {a.results} on {len(evaluation.frames)} frames ({len(found)} with results)")
    print(f"{'':<16} {'IoU0.1 V':>8} {'IoU0.1 H':>8}  {'4m V':>8} {'4m H':>8}  {'nuSc V':>8} {'nuSc H':>8}")
    name, nus = Path(a.results).stem, per_class["ap_nuscenes"]
    print(
        f"{name:<16} {ap1['vehicle']:>8.3f} {ap1['human']:>8.3f}  {ap4['vehicle']:>8.3f} {ap4['human']:>8.3f}"
        f"  {nus['vehicle']:>8.3f} {nus['human']:>8.3f}"
    )
    print("nuSc: nuScenes' AP (mean over 0.5, 1, 2, 4 m centre distance, 101 recall points, above 10 %)")
    if a.json:
        atomic_write_json(a.json, figures)
        print(f"wrote {a.json}")
    return 0


def format_detector_figures(name: str, f: dict) -> str:
    ap1, ap4 = f["ap_bev_iou_0.1"], f["ap_centre_4m"]
    cov = f["coverage_m"]
    return (
        f"{name:<16} {f['frames']:>6}  {ap1['vehicle']:>8.3f} {ap1['human']:>8.3f}  "
        f"{ap4['vehicle']:>8.3f} {ap4['human']:>8.3f}"
        f"  {f['smearing']['per_object']:>8.3f}  {cov['vehicle']['median']:>6.2f} {cov['human']['median']:>6.2f}"
    )


DETECTOR_HEADER = (
    f"{'variant':<16} {'frames':>6}  {'IoU0.1 V':>8} {'IoU0.1 H':>8}  {'4m V':>8} {'4m H':>8}  {'smear':>8}  "
    f"{'cov V':>6} {'cov H':>6}"
)


def add_cache(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("cache", help="run the backbone once over logs and keep its priors for training and eval")
    p.add_argument("--logs", nargs="+", required=True, help="log folders, or folders that contain logs")
    p.add_argument("--backbone", default=str(SHIPPED / "backbone"), help="backbone checkpoint")
    p.add_argument("--cache", default="data/cache", help="feature cache folder")
    add_precision(p, "float32")

    p.set_defaults(func=run_cache)


def run_cache(a: argparse.Namespace) -> int:
    from model.data.log import open_logs
    from model.priors.cache import FeatureCache
    from model.priors.sources import BackboneSource

    cache = FeatureCache(a.cache, BackboneSource(a.backbone, precision=a.backbone_precision))
    computed = cache.build(open_logs(a.logs))
    print(f"{cache.folder}: {computed} frames computed, the rest were cached")
    return 0
