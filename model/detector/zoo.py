"""The trained decoders as a set: one checkpoint per paper variant in one folder.

Training writes run folders (``runs/<variant>/detector``, variant spelled with dashes, and
``runs/overfit-<variant>`` for the overfitting runs of the paper's Sec. IV-D). Shipping copies the
five checkpoints into one folder as ``detector-<variant>.{safetensors,json}`` in float16 and keeps
only the learning history of the overfitting runs (``overfit-<variant>.json``); the report and the
inspector read that folder.
"""

from __future__ import annotations

import re
from pathlib import Path

from model.atomic import atomic_write_json
from model.checkpoint import checkpoint_paths, save_half_copy
from model.detector.variants import ALL_VARIANTS, BASELINES, EXTENSIONS, OVERFIT, SHOWN_VARIANTS, slug
from model.errors import UserError
from model.files import read_json

SHIPPED = Path("sample_logs/checkpoints")
#: The sample logs the inspector opens by default (``make demo``), in order: the synthetic ones
#: first (what the models were trained on), then the real nuScenes keyframe.
SAMPLE_LOGS = ("sample_logs/test-000000", "sample_logs/test-000001", "sample_logs/nuscenes-demo")


def run_folder(runs: str | Path, priors: str, overfit: bool = False) -> Path:
    """The training run folder of a variant (``priorlens train --out``)."""
    return Path(runs) / (("overfit-" if overfit else "") + slug(priors))


def numbered_runs(runs: str | Path, prefix: str, suffix: str = "") -> list[Path]:
    """The finished checkpoints (``detector`` NAMEs) of the run folders ``<prefix>N<suffix>`` under
    ``runs`` (N a number), in name order: the data-scale and depth-guided runs that are not shipped."""
    pattern = re.compile(rf"{re.escape(prefix)}\d+{re.escape(suffix)}")
    return [
        f / "detector"
        for f in sorted(Path(runs).glob(f"{prefix}*{suffix}"))
        if pattern.fullmatch(f.name) and checkpoint_paths(f / "detector")[1].is_file()
    ]


def detector_path(folder: str | Path, priors: str) -> Path:
    """The checkpoint NAME (without suffix) of a variant in a shipped folder."""
    return Path(folder) / f"detector-{slug(priors)}"


def overfit_history_path(folder: str | Path, priors: str) -> Path:
    return Path(folder) / f"overfit-{slug(priors)}.json"


def available(folder: str | Path) -> dict[str, Path]:
    """Variant name -> checkpoint NAME for every variant whose checkpoint is in ``folder``."""
    return {
        p: detector_path(folder, p) for p in SHOWN_VARIANTS if checkpoint_paths(detector_path(folder, p))[1].is_file()
    }


def overfit_history(folder: str | Path, priors: str) -> dict | None:
    """The learning history of a variant's overfitting run, or None when it is not there."""
    path = overfit_history_path(folder, priors)
    if not path.is_file():
        return None
    doc = read_json(path)
    if not isinstance(doc, dict) or not isinstance(doc.get("history"), dict):
        raise UserError(f"{path}: expected a JSON object with a 'history' of training losses")
    return doc["history"]


def ship(runs: str | Path, dest: str | Path) -> list[Path]:
    """Copy the finished runs under ``runs`` into ``dest``; returns the files written."""
    written = []
    for priors in ALL_VARIANTS:
        source = run_folder(runs, priors) / "detector"
        if not checkpoint_paths(source)[1].is_file():
            raise UserError(f"{source}.json: expected the finished run of --priors {priors}")
        written.append(save_half_copy(source, detector_path(dest, priors)))
    for extra in (*EXTENSIONS, *BASELINES):  # shipped when trained
        source = run_folder(runs, extra.name) / "detector"
        if checkpoint_paths(source)[1].is_file():
            written.append(save_half_copy(source, detector_path(dest, extra.name)))
    for priors in OVERFIT:
        meta = checkpoint_paths(run_folder(runs, priors, overfit=True) / "detector")[1]
        if not meta.is_file():
            raise UserError(f"{meta}: expected the finished overfitting run of --priors {priors}")
        doc = read_json(meta)
        if not isinstance(doc, dict) or not isinstance(doc.get("history"), dict):
            raise UserError(f"{meta}: expected a JSON object with a 'history' of training losses")
        out = overfit_history_path(dest, priors)
        atomic_write_json(out, {"priors": priors, "history": doc["history"]})
        written.append(out)
    return written
