"""``priorlens train`` and ``priorlens eval``: thin shells over decoder training and evaluation."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from model.atomic import atomic_write_text
from model.data.log import open_logs
from model.detector.decoder import DetectorConfig, PriorConfig
from model.detector.evaluation import evaluate_detector
from model.detector.training import DetectorTrainConfig, distributed_context, load_detector, train_detector
from model.errors import UserError
from model.priors.cache import FeatureCache
from model.priors.oracle import OracleSource
from model.priors.sources import BackboneSource


def _priors_source(a: argparse.Namespace, logs):
    """The 2D priors of a frame: the backbone's, through the feature cache, or with ``--oracle``
    the ground-truth oracle's boxes, semantic and depth maps around the backbone's features."""
    cache = FeatureCache(a.cache, BackboneSource(a.backbone))
    rank, _ = distributed_context()
    if rank == 0:
        cache.build(logs)  # one pass of the backbone; later epochs read it back
    if not a.oracle:
        return cache
    oracle = OracleSource(cache.source.features)
    return lambda frame: oracle.with_features(frame, cache(frame).features)


def run_train(a: argparse.Namespace) -> int:
    try:
        priors = PriorConfig.parse(a.priors)
    except ValueError as e:
        raise UserError(str(e)) from None
    if a.epochs < 1 or a.lr <= 0:
        raise UserError(f"--epochs/--lr: expected epochs >= 1 and lr > 0, got {a.epochs} and {a.lr}")
    if not 1 <= a.batch_size <= 256:
        raise UserError(f"--batch-size: expected 1 to 256 frames per step, got {a.batch_size}")
    logs = open_logs(a.logs)
    priors_of = _priors_source(a, logs)
    rank, world = distributed_context()
    if world > 1:
        import torch.distributed as dist

        dist.barrier()  # rank 0 filled the cache
    config = DetectorConfig(priors=priors)
    source = "oracle" if a.oracle else "backbone"
    train = DetectorTrainConfig(
        epochs=a.epochs, lr=a.lr, batch_size=a.batch_size, max_frames=a.max_frames, seed=a.seed, priors_source=source
    )
    path, _ = train_detector(logs, priors_of, Path(a.out), config, train)
    if rank == 0:
        print(f"wrote {path}")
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


def run_eval(a: argparse.Namespace) -> int:
    model, doc = load_detector(a.checkpoint)
    logs = open_logs(a.logs)
    figures = evaluate_detector(model, logs, _priors_source(a, logs), progress=True)
    dumps = figures.pop("predictions")
    print("AP within 50 m at BEV IoU 0.1 and at 4 m centre distance (V vehicle, H human); smear: smeared")
    print("confident predictions per true object; cov: median distance (m) from objects to reference points")
    print(DETECTOR_HEADER)
    print(format_detector_figures(model.config.priors.name, figures))
    if a.json:
        atomic_write_text(a.json, json.dumps(figures, indent=1) + "\n")
        print(f"wrote {a.json}")
    if a.dump_predictions:
        atomic_write_text(a.dump_predictions, json.dumps({"frames": dumps}) + "\n")
        print(f"wrote {a.dump_predictions}")
    return 0
