"""``priorlens import``: datasets in other layouts as priorlens logs (nuScenes)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from tqdm import tqdm

from model.errors import UserError


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("import", help="import a dataset as priorlens logs (nuScenes)")
    kinds = p.add_subparsers(dest="kind", required=True)
    n = kinds.add_parser("nuscenes", help="a nuScenes dataroot: one log per scene (docs/log-format.md)")
    n.add_argument("dataroot", help="the folder that holds the version folder, samples/ and sweeps/")
    n.add_argument("--version", default="v1.0-mini", help="the version folder (default v1.0-mini)")
    n.add_argument("--scenes", nargs="+", default=None, help="scene names (default: every scene)")
    n.add_argument("--out", required=True, help="folder that receives one log per scene")
    n.set_defaults(func=run_nuscenes)


def run_nuscenes(a: argparse.Namespace) -> int:
    from model.data.nuscenes import Dataset, Index, import_scene

    out = Path(a.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out: {out} exists and is not a folder")
    ds = Dataset.open(a.dataroot, a.version)
    scenes = ds.scenes(a.scenes)
    index = Index(ds)
    total = sum(len(ds.samples(s)) for s in scenes)
    start = time.perf_counter()
    with tqdm(total=total, unit="frame", desc=f"import {a.version}") as bar:
        for scene in scenes:
            path = import_scene(ds, scene, out, index, progress=bar.update)
            bar.write(f"wrote {path}")
    seconds = time.perf_counter() - start
    print(
        f"imported {len(scenes)} scenes, {total} frames in {seconds:.1f} s ({total / max(seconds, 1e-9):.1f} frames/s)"
    )
    return 0
