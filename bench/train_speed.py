"""Training throughput of the decoder (frames per second) on this machine, per variant: the recipe
the shipped decoders were trained with beside the levers that make training faster, in one run.

usage: python bench/train_speed.py [--variants none feat,loc,query ...] [--steps N] [--rounds R]
                                   [--threads T] [--ddp] [--compile] [--json OUT]

Every configuration trains the same frames (the sample logs, priors from the shipped backbone
through the feature cache) at the default model size. The configurations of a variant take turns,
``--rounds`` times ``--steps`` steps each, so that a slower or busier spell of the machine falls on
all of them alike; the figure is the median over rounds. ``--ddp`` adds the chosen recipe in two
DistributedDataParallel processes (gloo) of one thread each, against one process of two threads
(``make retrain`` trains two runs side by side with one thread each, the same use of the cores).
The shipped row is the recipe of the decoders shipped before batching (one frame per step,
dropout 0.1 on the residuals, the FFN and the attention weights, 8 heads of 16 dimensions).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import time
from dataclasses import dataclass, replace
from pathlib import Path

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from model.data.log import open_logs
from model.detector import zoo
from model.detector.decoder import DetectorConfig, PriorConfig, PriorDETR3D
from model.detector.losses import SetCriterion
from model.detector.targets import frame_targets
from model.detector.training import batch_inputs, training_step
from model.detector.variants import ALL_VARIANTS
from model.priors.cache import FeatureCache
from model.priors.sources import BackboneSource


@dataclass(frozen=True)
class Recipe:
    name: str
    dropout: float
    batch: int
    heads: int = 8
    bf16: bool = False
    compile: bool = False


SHIPPED = Recipe("shipped: 1 frame/step, dropout 0.1, 8 heads", 0.1, 1)
CHOSEN = Recipe("dropout 0, 4 frames/step, 4 heads (new default)", 0.0, 4, heads=4)
LEVERS = [
    SHIPPED,
    Recipe("dropout 0", 0.0, 1),
    Recipe("dropout 0.1, 4 frames/step", 0.1, 4),
    Recipe("dropout 0, 4 frames/step", 0.0, 4),
    Recipe("dropout 0, 8 frames/step", 0.0, 8),
    CHOSEN,
    Recipe("dropout 0, 4 frames/step, 4 heads, bf16", 0.0, 4, heads=4, bf16=True),
]


class Trainer:
    """A model, optimizer and criterion of one recipe, stepping through the frames in turn."""

    def __init__(self, variant: str, recipe: Recipe, frames, cache):
        torch.manual_seed(0)
        self.recipe = recipe
        self.config = DetectorConfig(priors=PriorConfig.parse(variant), dropout=recipe.dropout, num_heads=recipe.heads)
        self.model = PriorDETR3D(self.config).train()
        self.step_model = torch.compile(self.model, dynamic=True) if recipe.compile else self.model
        self.optimizer = torch.optim.AdamW(self.model.parameters(), lr=2e-4, weight_decay=1e-5)
        self.criterion = SetCriterion()
        self.frames, self.cache, self.cameras, self.next = frames, cache, {}, 0

    def steps(self, n: int) -> float:
        """Run ``n`` steps; returns frames per second."""
        t = time.perf_counter()
        for _ in range(n):
            batch = [self.frames[(self.next + i) % len(self.frames)] for i in range(self.recipe.batch)]
            self.next += self.recipe.batch
            inputs = batch_inputs(batch, self.cache, self.config.priors.lidar, self.cameras)
            targets = [frame_targets(f, 60.0) for f in batch]
            training_step(self.step_model, self.criterion, self.optimizer, inputs, targets, self.recipe.bf16)
        return n * self.recipe.batch / (time.perf_counter() - t)


def _ddp_worker(rank: int, port: int, variant: str, recipe: Recipe, steps: int, log_dirs, result: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE="2", RANK=str(rank))
    torch.set_num_threads(1)
    dist.init_process_group("gloo", rank=rank, world_size=2)
    logs = open_logs(log_dirs)
    cache = FeatureCache("data/cache", BackboneSource(zoo.SHIPPED / "backbone"))
    frames = [f for log in logs for f in log.frames][rank::2]
    trainer = Trainer(variant, recipe, frames, cache)
    trainer.step_model = torch.nn.parallel.DistributedDataParallel(trainer.model, find_unused_parameters=True)
    trainer.steps(2)  # warm-up
    dist.barrier()
    fps = trainer.steps(steps)
    total = torch.tensor([fps])
    dist.all_reduce(total)  # frames per second of both processes together
    if rank == 0:
        Path(result).write_text(json.dumps(float(total)))
    dist.destroy_process_group()


def ddp_fps(variant: str, recipe: Recipe, steps: int, log_dirs) -> float:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    result = Path("data/cache") / f"ddp-{os.getpid()}.json"
    mp.spawn(_ddp_worker, args=(port, variant, recipe, steps, log_dirs, str(result)), nprocs=2)
    fps = json.loads(result.read_text())
    result.unlink()
    return fps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="+", default=list(ALL_VARIANTS), help="e.g. none feat,loc,query")
    ap.add_argument("--logs", nargs="+", default=["sample_logs/test-000000", "sample_logs/test-000001"])
    ap.add_argument("--steps", type=int, default=4, help="steps per configuration and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--ddp", action="store_true", help="also time two DDP processes of one thread")
    ap.add_argument("--compile", action="store_true", help="also time the chosen recipe under torch.compile")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    logs = open_logs(a.logs)
    cache = FeatureCache("data/cache", BackboneSource(zoo.SHIPPED / "backbone"))
    cache.build(logs)
    frames = [f for log in logs for f in log.frames]
    recipes = LEVERS + ([replace(CHOSEN, name=CHOSEN.name + ", torch.compile", compile=True)] if a.compile else [])
    print(f"decoder training throughput: {len(frames)} frames of {', '.join(a.logs)}; {a.threads} threads, "
          f"{os.cpu_count()} cores; median of {a.rounds} rounds of {a.steps} steps")  # fmt: skip
    figures: dict = {}
    for variant in a.variants:
        trainers = [Trainer(variant, r, frames, cache) for r in recipes]
        for t in trainers:
            t.steps(1)  # warm-up (and compilation)
        rates = {r.name: [] for r in recipes}
        for _ in range(a.rounds):
            for r, t in zip(recipes, trainers):
                rates[r.name].append(t.steps(a.steps))
        fig = {name: statistics.median(v) for name, v in rates.items()}
        if a.ddp:
            fig[f"{CHOSEN.name}, 2 DDP processes x 1 thread"] = ddp_fps(variant, CHOSEN, a.steps * a.rounds, a.logs)
        base = fig[SHIPPED.name]
        print(f"\n{variant}")
        for name, fps in fig.items():
            print(f"  {name:<72} {fps:6.2f} frames/s  {fps / base:5.2f}x")
        figures[variant] = {"frames_per_s": fig, "speedup_chosen": fig[CHOSEN.name] / base}
        if a.ddp:  # how make retrain uses the two cores
            figures[variant]["speedup_ddp"] = fig[f"{CHOSEN.name}, 2 DDP processes x 1 thread"] / base
    if a.json:
        Path(a.json).write_text(json.dumps(figures, indent=1) + "\n")


if __name__ == "__main__":
    main()
