"""Backbone inference time per frame (6 cameras) on this machine: JPEG decoding, the CNN forward
pass and the decoding of its heads into priors, in float32 and, where the CPU has AMX, in
bfloat16 (the two alternate frame by frame). ``total_ms`` is the precision the inspector and the
exports take by default (``--backbone-precision auto``).

usage: python bench/backbone_speed.py [--checkpoint CKPT] [--frames N] [--threads T]
Without a checkpoint (or when the shipped one is absent) a freshly initialised network of the
default configuration is timed: the cost does not depend on the weights.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from model.data.log import read_log
from model.detector.zoo import SHIPPED
from model.priors.backbone import MultiTaskBackbone, for_inference
from model.priors.sources import backbone_priors, resolve_precision
from model.priors.training import frame_images, load_backbone


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=str(SHIPPED / "backbone"))
    ap.add_argument("--log", default="sample_logs/test-000000")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (default: all cores)")
    ap.add_argument("--json", default=None, help="also write the figures to this file")
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    if Path(a.checkpoint + ".json").is_file():
        model, _ = load_backbone(a.checkpoint)
        what = a.checkpoint
    else:
        model, what = MultiTaskBackbone().eval(), "untrained network, default configuration"
    model = for_inference(model)  # as the inspector, the exports and the feature cache run it
    log = read_log(a.log)
    frames = [log.frames[i % len(log)] for i in range(a.frames)]
    cams = log.rig.camera_names
    h, w = log.rig.cameras[0].height, log.rig.cameras[0].width
    print(
        f"backbone: {what}; {len(cams)} cameras at {w}x{h}; {torch.get_num_threads()} threads, {os.cpu_count()} cores"
    )
    default = resolve_precision("auto")
    precisions = ["float32"] + (["bfloat16"] if default == "bfloat16" else [])
    for precision in precisions:  # warm-up
        backbone_priors(model, frame_images(frames[0], cams), precision=precision)
    decode, infer = [], {p: [] for p in precisions}
    for frame in frames:
        t0 = time.perf_counter()
        images = frame_images(frame, cams)
        decode.append(time.perf_counter() - t0)
        for precision in precisions:
            t1 = time.perf_counter()
            backbone_priors(model, images, precision=precision)
            infer[precision].append(time.perf_counter() - t1)
    ms = lambda xs: 1000 * float(np.median(xs))  # noqa: E731
    print(f"  JPEG decoding:            {ms(decode):6.1f} ms per frame (p50)")
    for precision, times in infer.items():
        print(f"  CNN + heads, {precision:<9}:  {ms(times):6.1f} ms per frame (p50), {1000 * max(times):.1f} ms max")
    total = ms(decode) + ms(infer[default])
    print(f"  total, {default} (the inspector's default here): {total:6.1f} ms per frame (p50)")
    if a.json:
        figures = {"decode_ms": ms(decode), "infer_ms": ms(infer[default]), "total_ms": total, "precision": default}
        figures |= {f"infer_ms_{p}": ms(t) for p, t in infer.items()}
        Path(a.json).write_text(json.dumps(figures, indent=1) + "\n")


if __name__ == "__main__":
    main()
