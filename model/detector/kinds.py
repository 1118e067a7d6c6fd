"""The kinds of detector a user names by a file, one row each: a checkpoint, a nuScenes results
file, a trace file. The inspector (:func:`inspector.server.serve`) and the failure index
(:mod:`model.failure_index`) open every such file through this table, so a new kind is one more
row in :data:`KINDS` and no change to either.

The decoders of a checkpoint folder (the shipped zoo, ``--checkpoints``) are not a row: the
:class:`model.detector.inspection.Inspection` serves them as the variants; what this table opens
is shown beside them, by the name the user gave it, with the backbone's priors in its views.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from model.checkpoint import checkpoint_paths
from model.data.nuscenes.results import read_results
from model.detector.interface import Detector
from model.detector.loading import load_detector
from model.detector.results import ResultsDetector, TraceDetector
from model.detector.trace_file import read_trace_file
from model.errors import UserError

#: A failure index's and :class:`model.failure_index.DetectorSpec`'s kind for a variant of a
#: checkpoint folder (not a row of :data:`KINDS`: the Inspection serves those itself).
DECODERS = "decoder"


def _the_file(path: str) -> list[Path]:
    return [Path(path)]


@dataclass(frozen=True)
class DetectorKind:
    """One kind of detector file.

    ``name``: its key in :data:`KINDS` (and a :class:`model.failure_index.DetectorSpec`'s kind,
    hashed into an index's content keys); ``option``: the keyword and command-line option that
    name such files, NAME -> file (``results=``, ``--results NAME=FILE``); ``open(path, logs)``:
    the file as a :class:`Detector` over the opened logs; ``files(path)``: every file its output
    depends on (an index built from other bytes is stale); ``predictions(path, logs)``: for a
    file of final predictions (a results file), ``(log folder, frame index) -> (boxes [N, 7],
    scores [N], classes [N])`` as it holds them, which the failure index takes without a backbone
    or post-processing; None: the index runs ``open``'s detector as the inspector does.
    """

    name: str
    option: str
    open: Callable[[str, list], Detector]
    files: Callable[[str], list[Path]] = _the_file
    predictions: Callable[[str, list], dict] | None = None


def _open_checkpoint(path: str, logs: list) -> Detector:
    return load_detector(path)[0]


def _checkpoint_files(path: str) -> list[Path]:
    return list(checkpoint_paths(path))


def _open_results(path: str, logs: list) -> Detector:
    return ResultsDetector(read_results(path, logs))


def _open_trace(path: str, logs: list) -> Detector:
    return TraceDetector(read_trace_file(path), logs)


KINDS: dict[str, DetectorKind] = {
    k.name: k
    for k in (
        # a trained detector's checkpoint NAME (NAME.json and NAME.safetensors), of any variant
        DetectorKind("checkpoint", "decoders", _open_checkpoint, _checkpoint_files),
        # a nuScenes results JSON (docs/nuscenes.md)
        DetectorKind("results", "results", _open_results, predictions=read_results),
        # any DETR3D-family decoder's trace file (docs/trace-format.md)
        DetectorKind("trace", "traces", _open_trace),
    )
}


def files_by_kind(files: dict[str, dict[str, str]] | None = None, **by_option) -> dict[str, dict[str, str]]:
    """Kind name -> {NAME: file}: ``files`` (the same), with each keyword argument named by a
    kind's ``option`` (``results=``, ``traces=``: NAME -> file) added to that kind; kinds without
    files are left out. An unknown kind or option, or a NAME given twice, is a one-line error."""
    options = {k.option: k.name for k in KINDS.values()}
    out: dict[str, dict[str, str]] = {}
    given = [(kind, named) for kind, named in (files or {}).items()]
    for option, named in by_option.items():
        if option not in options:
            raise UserError(f"{option}: no kind of detector is named by it (options: {', '.join(options)})")
        given.append((options[option], named))
    seen: set[str] = set()
    for kind, named in given:
        if kind not in KINDS:
            raise UserError(f"{kind!r}: not a kind of detector (kinds: {', '.join(KINDS)})")
        for name, path in (named or {}).items():
            if name in seen:
                raise UserError(f"{name!r}: one name for two detectors")
            seen.add(name)
            out.setdefault(kind, {})[name] = str(path)
    return out


def open_files(files: dict[str, dict[str, str]], logs: list) -> dict[str, Detector]:
    """NAME -> :class:`Detector` of every file of :func:`files_by_kind`'s ``files``, each opened
    by its kind over the opened ``logs``."""
    return {name: KINDS[kind].open(path, logs) for kind, named in files.items() for name, path in named.items()}
