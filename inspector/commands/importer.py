"""``priorlens import``: datasets in other layouts as priorlens logs (nuScenes tables, mmdetection3d
info files)."""

from __future__ import annotations

import argparse
import time
from contextlib import contextmanager
from pathlib import Path

from tqdm import tqdm

from model.atomic import publishing
from model.errors import UserError
from model.naming import unique_names


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("import", help="import a dataset as priorlens logs (nuScenes, mmdetection3d info files)")
    kinds = p.add_subparsers(dest="kind", required=True)
    n = kinds.add_parser("nuscenes", help="a nuScenes dataroot: one log per scene (docs/log-format.md)")
    n.add_argument("dataroot", help="the folder that holds the version folder, samples/ and sweeps/")
    n.add_argument("--version", default="v1.0-mini", help="the version folder (default v1.0-mini)")
    n.add_argument("--scenes", nargs="+", default=None, help="scene names (default: every scene)")
    n.add_argument("--out", required=True, help="folder that receives one log per scene")
    n.add_argument("--force", action="store_true", help="replace logs of the same names in a non-empty --out")
    n.set_defaults(func=run_nuscenes)
    m = kinds.add_parser("mmdet3d", help="an mmdetection3d info .pkl (v1.x or 0.17): one log per scene")
    m.add_argument("info", help="the info file, e.g. nuscenes_infos_val.pkl (read without running any of it)")
    m.add_argument("--data-root", required=True, help="the folder its image and sweep paths are relative to")
    m.add_argument("--out", required=True, help="folder that receives the logs")
    m.add_argument("--force", action="store_true", help="replace logs of the same names in a non-empty --out")
    m.set_defaults(func=run_mmdet3d)


def check_out(out: Path, force: bool) -> None:
    """``--out`` of an import: a folder or nothing yet; a non-empty one only with ``--force``."""
    if out.exists() and not out.is_dir():
        raise UserError(f"--out: {out} exists and is not a folder")
    if out.is_dir() and any(not p.name.startswith(".") for p in out.iterdir()) and not force:
        raise UserError(f"--out: {out} is not empty; pass --force to replace the logs of the same names there")


@contextmanager
def _as_one_line(folder: Path, what: str):
    """A table record without a field the import reads, or with one of the wrong kind, as one
    line naming the version folder, the scene and the field (the log is not written)."""
    try:
        yield
    except KeyError as e:
        raise UserError(f"{folder}: {what}: a record has no field {e}") from None
    except (TypeError, ValueError, AttributeError, IndexError, OverflowError) as e:
        raise UserError(f"{folder}: {what}: a record has a field of the wrong kind ({e})") from None


def run_nuscenes(a: argparse.Namespace) -> int:
    from model.data.nuscenes.importer import import_scene
    from model.data.nuscenes.tables import Dataset, Index

    out = Path(a.out)
    check_out(out, a.force)
    ds = Dataset.open(a.dataroot, a.version)
    folder = Path(a.dataroot) / a.version
    with _as_one_line(folder, "the tables"):
        scenes = ds.scenes(a.scenes)
        folders = unique_names([s["name"] for s in scenes], f"{ds.table('scene')}: name")
        index = Index(ds)
        total = sum(len(ds.samples(s)) for s in scenes)
    start = time.perf_counter()
    with publishing(out) as staging, tqdm(total=total, unit="frame", desc=f"import {a.version}") as bar:
        for scene, name in zip(scenes, folders):
            with _as_one_line(folder, f"scene {scene.get('name')!r}"):
                import_scene(ds, scene, name, staging, index, progress=bar.update)
    for name in folders:
        print(f"wrote {out / name}")
    seconds = time.perf_counter() - start
    print(
        f"imported {len(scenes)} scenes, {total} frames in {seconds:.1f} s ({total / max(seconds, 1e-9):.1f} frames/s)"
    )
    return 0


def run_mmdet3d(a: argparse.Namespace) -> int:
    from model.data.mmdet3d import import_info, read_info

    out = Path(a.out)
    check_out(out, a.force)
    start = time.perf_counter()
    total = len(read_info(a.info)[1])
    with publishing(out) as staging, tqdm(total=total, unit="frame", desc="import mmdet3d") as bar:
        written = import_info(a.info, a.data_root, staging, progress=bar.update)
    for path in written:
        print(f"wrote {out / path.name}")
    seconds = time.perf_counter() - start
    print(f"imported {len(written)} logs, {total} frames in {seconds:.1f} s")
    return 0
