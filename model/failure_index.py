"""The failure index: where a detector fails across a set of logs, as tables in Parquet that
DuckDB (or Spark, Ray Data, pandas) reads as they are (docs/failures.md).

::

    INDEX/index.json                       what it was built from (logs, variants, content keys,
                                           one unit per variant and log) and the error breakdown
    INDEX/objects/<variant>/<log>.parquet  one row per ground-truth object, frame and variant
    INDEX/predictions/<variant>/<log>.parquet   one row per kept prediction
    INDEX/frames/<variant>/<log>.parquet   one row per frame and variant
    INDEX/matches/<variant>/<log>.parquet  the AP's matches under each fix: the breakdown's input
    INDEX/ap_lost/<variant>.parquet        each frame's share of the AP lost (over every log)

Each file under a variant's folder is one log under one variant, so a build can be spread over
processes (:func:`build_index`'s workers) or machines (shards, :func:`merge_indexes`) by log, and
a rebuild keeps the files whose content key is unchanged; what spans every log (the breakdown,
``ap_lost``) is computed from the files at the end. The rows are those of
:mod:`model.detector.failures` and :mod:`model.detector.error_breakdown`. Names from inputs
become folder and file names only through :func:`model.naming.safe_name`; the names themselves
are columns. An index is written in a scratch folder and moved into place whole.
"""

from __future__ import annotations

import hashlib
import json
import resource
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from model.atomic import replace_directory, scratch_folder
from model.checkpoint import checkpoint_paths
from model.classes import CLASS_NAMES
from model.data.log import Log
from model.detector.error_breakdown import breakdown_from_groups, frame_ap_gains
from model.detector.evaluation import FrameEvaluation, FramePredictions, evaluate_frames
from model.detector.failures import BANDS, FP_KINDS, MISSED, prior_rays
from model.detector.inspection import Inspection
from model.detector.kinds import DECODERS, KINDS, files_by_kind, open_files
from model.detector.what_ifs import WhatIf
from model.detector.zoo import detector_path
from model.errors import UserError
from model.files import read_json
from model.naming import unique_names

FORMAT = "priorlens-failure-index"
VERSION = 2
TABLES = ("objects", "predictions", "frames", "matches")
#: The tables a user queries; ``matches`` is the error breakdown's input (docs/failures.md).
QUERIED = TABLES[:3]
#: The frames' share of the AP lost, one file per variant over every log (computed with the
#: breakdown, again after a merge; joined onto ``frames`` at open).
SHARES = "ap_lost"
#: The errors a bad frame raises: the frame is skipped (for every variant) and named.
FRAME_ERRORS = (UserError, OSError, ValueError)

#: A detector as the index runs it: ``frame -> (predictions (boxes [N, 7], scores [N], classes
#: [N]), queries [N] or None, QueryOrigins or None[, its rays [R, 4] or None])``.
FrameDetector = Callable[[object], tuple[tuple, np.ndarray | None, object]]


def decoder_detector(inspection, variant: str, what=None) -> FrameDetector:
    """Our decoder ``variant`` of an :class:`model.detector.inspection.Inspection` as the index runs
    it, under the what-ifs ``what`` (a :class:`model.detector.inspection.WhatIf`; None: none):
    the kept predictions, their queries, the queries' origins and, for a variant with location
    priors, the rays it cast (:func:`model.detector.failures.prior_rays`)."""
    what = what or WhatIf()

    def detect(frame):
        r = inspection.run(frame, variant, what, remember=False)
        p = r.predictions
        pred = tuple(np.asarray(p[k]) for k in ("boxes", "scores", "classes"))
        rays = prior_rays(frame, r.priors.detections) if has_rays else None
        return pred, np.asarray(p["queries"]), r.trace.origins, rays

    # Our decoders with location priors cast rays through the 2D boxes; a plugged-in detector's
    # views show the backbone's boxes, which are not its own.
    has_rays = variant in inspection.checkpoints and "loc" in variant.split(",")

    return detect


def results_detector(found: dict) -> FrameDetector:
    """A results file's boxes (:func:`model.data.nuscenes.results.read_results`' dict, by log
    folder and frame index) as the index runs them: no queries."""
    empty = (np.zeros((0, 7)), np.zeros(0), np.zeros(0, np.int64))
    return lambda frame: (found.get((str(frame.log_dir), frame.index), empty), None, None)


@dataclass(frozen=True)
class DetectorSpec:
    """A detector named by its files, so that a worker process opens it itself and a rebuild knows
    what changed: ``kind`` ``decoder`` (:data:`model.detector.kinds.DECODERS`: the variant
    ``variant`` of the decoders in the folder ``path``) or a kind of
    :data:`model.detector.kinds.KINDS` (the file ``path``: ``results``, ``trace``, ...).
    ``backbone``: the backbone checkpoint NAME (path without suffix) whose priors it runs on and
    its views show (None for a kind whose predictions the index takes as they are); ``what``: a
    decoder's what-ifs (a :class:`WhatIf`)."""

    kind: str
    path: str
    variant: str | None = None
    backbone: str | None = None
    what: object = None

    def key(self) -> str:
        """The content key: a hash of every file the detector's output depends on, and of the
        what-ifs (an index built with another key is stale)."""
        h = hashlib.sha256(f"{self.kind}\0{self.variant}\0{self.what!r}".encode())
        if self.kind == DECODERS:
            files = list(checkpoint_paths(detector_path(self.path, self.variant)))
        else:
            files = KINDS[self.kind].files(self.path)
        if self.backbone is not None:
            files += list(checkpoint_paths(self.backbone))
        for f in files:
            h.update(_file_sha256(f).encode())
        return h.hexdigest()[:16]


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def open_detectors(specs: dict[str, DetectorSpec], logs: list[Log]) -> dict[str, FrameDetector]:
    """The :data:`FrameDetector` of each spec; the decoders and files of one backbone share one
    :class:`model.detector.inspection.Inspection` (the backbone runs once per frame); a file of
    final predictions (a kind with ``predictions``) is indexed as it holds them."""
    as_is = {n for n, s in specs.items() if s.kind != DECODERS and KINDS[s.kind].predictions is not None}
    inspections = {}
    for backbone in dict.fromkeys(s.backbone for n, s in specs.items() if n not in as_is):
        mine = {n: s for n, s in specs.items() if n not in as_is and s.backbone == backbone}
        files = {}
        for name, spec in mine.items():
            if spec.kind != DECODERS:
                files.setdefault(spec.kind, {})[name] = spec.path
        folder = next((s.path for s in mine.values() if s.kind == DECODERS), None)
        inspections[backbone] = Inspection(backbone, folder if folder is not None else {}, open_files(files, logs))
    out = {}
    for name, spec in specs.items():
        if name in as_is:
            out[name] = results_detector(KINDS[spec.kind].predictions(spec.path, logs))
        elif spec.kind == DECODERS:
            out[name] = decoder_detector(inspections[spec.backbone], spec.variant, spec.what)
        else:
            out[name] = decoder_detector(inspections[spec.backbone], name)
    return out


def log_hash(log: Log) -> str:
    """The content key of a log: its manifest's SHA-256 (files are named and checked by it)."""
    return hashlib.sha256((Path(log.path) / "manifest.json").read_bytes()).hexdigest()[:16]


def unit_key(detector_key: str | None, log_key: str) -> str | None:
    """The key of one log (its :func:`log_hash`) under one variant: what its four files were
    computed from."""
    if detector_key is None:
        return None
    return hashlib.sha256(f"{VERSION}\0{detector_key}\0{log_key}".encode()).hexdigest()[:16]


def detector_specs(
    checkpoints: str | Path | None,
    variants: list[str],
    results: dict[str, str] | None = None,
    traces: dict[str, str] | None = None,
    backbone: str | Path | None = None,
    what=None,
    files: dict[str, dict[str, str]] | None = None,
) -> dict[str, DetectorSpec]:
    """The specs of a run as ``mine`` and ``inspect`` name it: the decoder ``variants`` of
    ``checkpoints`` (under the what-ifs ``what``) and the detectors of files, kind -> NAME -> file
    (``files``, with the results files ``results`` and trace files ``traces``:
    :func:`model.detector.kinds.files_by_kind`); the backbone is ``backbone``, else
    CHECKPOINTS/backbone."""
    backbone = str(backbone or Path(checkpoints) / "backbone") if checkpoints is not None else None
    specs = {v: DetectorSpec(DECODERS, str(checkpoints), v, backbone, what) for v in variants}
    for kind, named in files_by_kind(files, traces=traces, results=results).items():
        alone = KINDS[kind].predictions is not None  # taken as they are: no backbone
        specs |= {n: DetectorSpec(kind, p, backbone=None if alone else backbone) for n, p in named.items()}
    return specs


def _columns(rows: dict, keys: dict) -> pa.Table:
    """A table of the row columns plus the key columns (repeated), with class and band names."""
    n = len(next(iter(rows.values()))) if rows else 0
    data = {k: pa.array([v] * n) for k, v in keys.items()}
    for name, column in rows.items():
        if name == "class":
            data["class"] = pa.array([CLASS_NAMES[int(c)] for c in column], pa.string())
        elif name == "band":
            data["band"] = pa.array([BANDS[int(b)] for b in column], pa.string())
        elif column.dtype == object:
            data[name] = pa.array([str(v) for v in column], pa.string())
        else:
            data[name] = pa.array(column)
    return pa.table(data)


def _frame_row(keys: dict, objects: dict, predictions: dict) -> dict:
    """Counts of one frame: objects in range, found, missed; false positives by kind; and its
    failure score (misses plus the scores of its false positives: what a user fixes first)."""
    in_range = objects["in_range"]
    fp = ~predictions["tp"] & predictions["in_range"]
    row = dict(keys)
    row |= {
        "objects": int(in_range.sum()),
        "found": int((objects["found_iou"] & in_range).sum()),
        "missed": int((~objects["found_iou"] & in_range).sum()),
        "predictions": int(predictions["in_range"].sum()),
        "tp": int((predictions["tp"] & predictions["in_range"]).sum()),
    }
    for kind in FP_KINDS:
        row[f"fp_{kind}"] = int((fp & (predictions["fp_kind"] == kind)).sum())
    row["failure_score"] = float(row["missed"] + predictions["score"][fp].sum())
    return row


@dataclass
class _Unit:
    """Where one log's files go: the scratch root, the log's file name, each variant's folder."""

    root: Path
    log_file: str
    folders: dict[str, str]


def _index_log(log: Log, detectors: dict[str, FrameDetector], unit: _Unit, progress=None) -> list[dict]:
    """Write the four tables of ``log`` under each of ``detectors``: the rows of the one evaluation
    (:func:`model.detector.evaluation.evaluate_frames`: frame after frame, every variant on a
    frame before the next, so the backbone runs once per frame). A frame that raises one of
    :data:`FRAME_ERRORS` is skipped for every variant; returns those, ``{frame, error}``."""
    tables = {(v, t): [] for v in detectors for t in TABLES}
    skipped = []

    def add_rows(scored: dict[str, FrameEvaluation]) -> None:
        rows = []  # every variant's, before any is kept: a frame is all in or all out
        for variant, found in scored.items():
            (objects, predictions), frame = found.outcomes, found.frame
            keys = {"variant": variant, "log": log.name, "frame": int(frame.index)}
            rows += [
                ((variant, "objects"), _columns(objects, keys)),
                ((variant, "predictions"), _columns(predictions, keys)),
                ((variant, "frames"), pa.Table.from_pylist([_frame_row(keys, objects, predictions)])),
                ((variant, "matches"), _columns(found.matches, keys | {"position": found.position})),
            ]
        for key, table in rows:
            tables[key].append(table)

    def skip(frame, e: Exception) -> None:
        skipped.append({"frame": int(frame.index), "error": str(e).splitlines()[0][:300] if str(e) else repr(e)})

    def step(done: int, total: int) -> None:
        for _ in detectors:
            progress()

    predict = {variant: _frame_predictions(detect) for variant, detect in detectors.items()}
    # The rows are taken frame by frame: no frame's evaluation is kept past its rows.
    evaluate_frames(log.frames, predict, add_rows, step if progress else None, FRAME_ERRORS, skip, keep=False)
    for (variant, name), parts in tables.items():
        if parts:
            folder = unit.root / name / unit.folders[variant]
            folder.mkdir(parents=True, exist_ok=True)
            table = pa.concat_tables(parts, promote_options="permissive")
            pq.write_table(table, folder / f"{unit.log_file}.parquet")
    return skipped


def _frame_predictions(detect: FrameDetector):
    """A :data:`FrameDetector` as the evaluation runs it: ``predict(frame) -> FramePredictions``."""

    def predict(frame) -> FramePredictions:
        pred, queries, origins, *rays = detect(frame)
        return FramePredictions(*pred, queries=queries, origins=origins, rays=rays[0] if rays else None)

    return predict


#: A worker process's opened logs and detectors, by what it was asked to open (one per process).
_WORKER: dict = {}


def _worker_log(specs: dict[str, DetectorSpec], log_paths: list[str], k: int, names: list[str], unit: _Unit):
    """One log in a worker process: open the logs and ``specs`` once per process, index log ``k``
    under the variants ``names``."""
    import torch

    from model.data.log import read_log

    torch.set_num_threads(1)
    key = (tuple(sorted(specs.items(), key=lambda kv: kv[0])), tuple(log_paths))
    if key not in _WORKER:
        _WORKER.clear()
        logs = [read_log(p) for p in log_paths]
        _WORKER[key] = (logs, open_detectors(specs, logs))
    logs, detectors = _WORKER[key]
    skipped = _index_log(logs[k], {n: detectors[n] for n in names}, unit)
    return skipped, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # and this worker's peak RSS, MB


def read_manifest(path: str | Path) -> dict:
    """``path``/index.json of an index of this version, or a one-line error."""
    path = Path(path)
    manifest = read_json(path / "index.json")
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
        raise UserError(f"{path}/index.json: expected a priorlens failure index of version {VERSION}")
    return manifest


def _place(source: Path, target: Path) -> None:
    """``target`` as a copy of ``source`` (a hard link where the file system allows)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        target.hardlink_to(source)
    except OSError:
        shutil.copyfile(source, target)


def build_index(
    logs: list[Log],
    detectors: dict[str, FrameDetector | DetectorSpec],
    out: str | Path,
    progress: Callable[[], None] | None = None,
    workers: int = 1,
    reuse: str | Path | None = None,
    ordinals: list[int] | None = None,
    keys: dict[str, str] | None = None,
) -> dict:
    """The index of ``detectors`` (variant name -> :data:`FrameDetector`, or a
    :class:`DetectorSpec` that can be cached and run in worker processes) on every frame of
    ``logs``, written to ``out`` whole (built in a scratch folder beside it, then swapped in; the
    caller decides about ``--force``). ``progress()`` is called once per frame and variant.

    ``workers`` > 1 (every detector a spec): the logs are indexed in that many processes, one log
    at a time each. ``reuse``: an earlier index whose files of a (variant, log) with the same
    content key are taken as they are. ``ordinals``: the logs' places in a larger build of which
    this is a shard (:func:`merge_indexes`). ``keys``: the content keys of detectors given as
    callables, where the caller knows them (the inspector's own build). Returns the manifest, with ``reused`` and
    ``computed`` counts of (variant, log) units and ``worker_peak_rss_mb`` (the largest worker's
    peak RSS, MB; None without workers)."""
    out = Path(out)
    specs = {n: d for n, d in detectors.items() if isinstance(d, DetectorSpec)}
    if workers > 1 and len(specs) < len(detectors):
        raise ValueError("workers > 1 needs every detector as a DetectorSpec (a worker opens its own)")
    log_files = unique_names([log.name for log in logs], "the logs' names (each is a file of the index)")
    variant_folders = unique_names(list(detectors), "the variants' names (each is a folder of the index)", "variant")
    folders = dict(zip(detectors, variant_folders))
    keys = {n: specs[n].key() if n in specs else (keys or {}).get(n) for n in detectors}
    ordinals = list(range(len(logs))) if ordinals is None else list(ordinals)
    previous = _reusable(reuse)
    root = scratch_folder(out)
    try:
        units, jobs, reused = [], [], 0
        log_keys = [log_hash(log) for log in logs]
        for k, (log, log_file) in enumerate(zip(logs, log_files)):
            todo = []
            for name in detectors:
                entry = {"variant": name, "log": log.name, "key": unit_key(keys[name], log_keys[k])}
                old = previous.get((name, log.name))
                if entry["key"] is not None and old is not None and old[0]["key"] == entry["key"]:
                    for table in TABLES:
                        source = old[1] / table / old[0]["folder"] / f"{old[0]['file']}.parquet"
                        if source.is_file():
                            _place(source, root / table / folders[name] / f"{log_file}.parquet")
                    entry["skipped"] = old[0].get("skipped", [])
                    reused += 1
                    for _ in range(len(log) if progress else 0):
                        progress()
                else:
                    todo.append(name)
                units.append(entry | {"folder": folders[name], "file": log_file})
            if todo:
                jobs.append((k, todo, _Unit(root, log_file, folders)))
        skipped = _run_jobs(logs, detectors, specs, jobs, workers, progress)
        worker_peak = skipped.pop("peak_rss_mb")
        for entry in units:
            found = skipped.get((entry["variant"], entry["log"]))
            if found is not None:
                entry["skipped"] = found
        entries = [
            {"name": log.name, "file": f, "manifest_sha256": h, "ordinal": o}
            for log, f, h, o in zip(logs, log_files, log_keys, ordinals)
        ]
        variants = [{"name": v, "folder": folders[v], "key": keys[v]} for v in detectors]
        manifest = _publish(root, out, entries, variants, units)
    except BaseException:
        shutil.rmtree(root, ignore_errors=True)
        raise
    return manifest | {"reused": reused, "computed": len(units) - reused, "worker_peak_rss_mb": worker_peak}


def _publish(root: Path, out: Path, logs: list[dict], variants: list[dict], units: list[dict]) -> dict:
    """Finish the index in the scratch folder ``root``: its manifest (the ``logs``, ``variants``
    and ``units`` entries, the breakdown computed from the files), then move it to ``out``."""
    manifest = {"format": FORMAT, "version": VERSION, "logs": logs, "variants": variants, "units": units}
    manifest["breakdown"] = compute_breakdown(root, manifest)
    (root / "index.json").write_text(json.dumps(manifest, indent=1) + "\n")
    replace_directory(root, out)
    return manifest


def _reusable(reuse) -> dict:
    """(variant, log) -> (unit entry, index folder) of an earlier index (none when it is not one)."""
    if reuse is None or not (Path(reuse) / "index.json").is_file():
        return {}
    try:
        manifest = read_manifest(reuse)
    except UserError:
        return {}
    units = [u for u in manifest.get("units", []) if isinstance(u, dict) and isinstance(u.get("key"), str)]
    return {(u.get("variant"), u.get("log")): (u, Path(reuse)) for u in units if isinstance(u.get("folder"), str)}


def _run_jobs(logs, detectors, specs, jobs, workers: int, progress) -> dict:
    """Index each job's log (in this process, or in ``workers`` processes); (variant, log name) ->
    its skipped frames, and ``peak_rss_mb`` the largest worker's peak RSS (None: no workers)."""
    skipped = {"peak_rss_mb": None}

    def record(k, names, found):
        for name in names:
            skipped[name, logs[k].name] = found

    if workers <= 1 or len(jobs) <= 1:
        opened = {n: d for n, d in detectors.items() if not isinstance(d, DetectorSpec)}
        if len(opened) < len(detectors) and jobs:
            opened |= open_detectors(specs, logs)
        for k, names, unit in jobs:
            record(k, names, _index_log(logs[k], {n: opened[n] for n in names}, unit, progress))
        return skipped
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    paths = [str(log.path) for log in logs]
    context = multiprocessing.get_context("spawn")  # torch and threads: never fork
    with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=context) as pool:
        futures = {pool.submit(_worker_log, specs, paths, k, names, unit): (k, names) for k, names, unit in jobs}
        for future in as_completed(futures):
            k, names = futures[future]
            found, peak = future.result()
            record(k, names, found)
            skipped["peak_rss_mb"] = max(skipped["peak_rss_mb"] or 0.0, peak)
            for _ in range(len(logs[k]) * len(names) if progress else 0):
                progress()
    return skipped


def compute_breakdown(root: Path, manifest: dict) -> dict:
    """The error breakdown of every variant from the ``matches`` files under ``root``: ``{variant:
    {split: {"ap" or kind: {class: AP or dAP}}}}`` (:mod:`model.detector.error_breakdown`), the
    predictions ranked as :func:`model.detector.metrics3d.ap_3d` ranks them across the logs (by
    score, ties in the logs' order, then the frames', then within the frame)."""
    import duckdb

    order = [(e["name"], e["ordinal"]) for e in manifest["logs"]]
    db = duckdb.connect()
    db.execute("CREATE TABLE ordinal (log VARCHAR, ordinal BIGINT)")
    if order:
        db.executemany("INSERT INTO ordinal VALUES (?, ?)", order)
    out = {}
    for v in manifest["variants"]:
        files = sorted((root / "matches" / v["folder"]).glob("*.parquet"))
        if not files:
            out[v["name"]] = None
            continue
        sql = (
            "SELECT m.fix, m.split, m.class, "
            "list(m.tp ORDER BY m.score DESC, o.ordinal, m.position, m.seq) FILTER (WHERE m.seq >= 0), "
            "sum(m.num_gt) FROM read_parquet(?) m JOIN ordinal o ON m.log = o.log GROUP BY m.fix, m.split, m.class"
        )
        rows = db.execute(sql, [[str(f) for f in files]]).fetchall()
        groups = [(f, s, CLASS_NAMES.index(c), np.array(tp or [], bool), int(n)) for f, s, c, tp, n in rows]
        figures = breakdown_from_groups(groups)
        _write_frame_gains(db, files, figures["all"]["ap"], root / SHARES / f"{v['folder']}.parquet", v["name"])
        out[v["name"]] = {
            split: {k: dict(zip(CLASS_NAMES, map(_number, values))) for k, values in by_kind.items()}
            for split, by_kind in figures.items()
        }
    return out


def _write_frame_gains(db, files: list[Path], ap: np.ndarray, out: Path, variant: str) -> None:
    """The frames' share of the AP lost (:func:`model.detector.error_breakdown.frame_ap_gains`)
    of one variant, per class, as one Parquet file: ``ap_gain_<class>`` the AP gained when the
    frame's errors are all fixed, ``ap_lost_share_<class>`` that gain over 1 - AP."""
    sql = (
        "SELECT m.fix, m.score, m.tp, m.seq, m.num_gt, o.ordinal, m.position, m.log, m.frame "
        "FROM read_parquet(?) m JOIN ordinal o ON m.log = o.log "
        "WHERE m.split = 'all' AND m.class = ? AND m.fix IN ('none', 'all') "
        "ORDER BY m.score DESC, o.ordinal, m.position, m.seq"
    )
    columns, names = {}, {}
    for c, name in enumerate(CLASS_NAMES):
        got = db.execute(sql, [[str(f) for f in files], name]).fetchnumpy()
        key = (got["ordinal"].astype(np.int64) << 32) | got["position"].astype(np.int64)
        for k, log, frame in zip(key, got["log"], got["frame"]):
            names[int(k)] = (str(log), int(frame))
        parts = {}
        for fix in ("none", "all"):
            mine, is_gt = got["fix"] == fix, got["seq"] < 0
            p, g = mine & ~is_gt, mine & is_gt
            parts[fix] = {
                "frame": key[p], "score": got["score"][p].astype(np.float64), "seq": got["seq"][p],
                "tp": got["tp"][p].astype(bool), "gt_frame": key[g], "gt_count": got["num_gt"][g],
            }  # fmt: skip
        gains = frame_ap_gains(parts["none"], parts["all"])
        lost = 1.0 - ap[c] if np.isfinite(ap[c]) else np.nan
        columns[name] = {k: (g, g / lost if lost > 0 else np.nan) for k, g in gains.items()}
    keys = sorted(names)
    table = {
        "variant": [variant] * len(keys),
        "log": [names[k][0] for k in keys],
        "frame": [names[k][1] for k in keys],
    }
    for name in CLASS_NAMES:
        table[f"ap_gain_{name}"] = [columns[name].get(k, (np.nan, np.nan))[0] for k in keys]
        table[f"ap_lost_share_{name}"] = [columns[name].get(k, (np.nan, np.nan))[1] for k in keys]
    out.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(table), out)


def merge_indexes(parts: list[str | Path], out: str | Path) -> dict:
    """One index of the shards ``parts`` (built apart with the same variants and content keys, on
    disjoint logs: ``priorlens mine --shard``), written to ``out`` whole; the breakdown is
    computed again over the union. A part of other variants or keys, or a log in two parts, is a
    one-line error."""
    out = Path(out)
    manifests = [read_manifest(p) for p in parts]
    if not manifests:
        raise UserError("--merge: expected at least one index")
    variants = [(v.get("name"), v.get("key")) for v in manifests[0]["variants"]]
    for part, m in zip(parts[1:], manifests[1:]):
        if [(v.get("name"), v.get("key")) for v in m["variants"]] != variants:
            raise UserError(f"{part}: other variants or checkpoints than {parts[0]}; merge one build's shards")
    logs = sorted(
        ((e, Path(p)) for p, m in zip(parts, manifests) for e in m["logs"]), key=lambda item: item[0]["ordinal"]
    )
    names = [e["name"] for e, _ in logs]
    twice = next((n for n in names if names.count(n) > 1), None)
    if twice is not None:
        raise UserError(f"--merge: log {twice!r} is in two of the indexes; shards hold disjoint logs")
    files = unique_names(names, "the logs' names (each is a file of the index)")
    folders = {v["name"]: v["folder"] for v in manifests[0]["variants"]}
    units = {(u["variant"], u["log"]): u for m in manifests for u in m.get("units", [])}
    root = scratch_folder(out)
    try:
        manifest_units = []
        for (entry, part), file in zip(logs, files):
            for name, _key in variants:
                unit = units.get((name, entry["name"]))
                if unit is None:
                    continue
                for table in TABLES:
                    source = part / table / unit["folder"] / f"{unit['file']}.parquet"
                    if source.is_file():
                        _place(source, root / table / folders[name] / f"{file}.parquet")
                manifest_units.append(unit | {"folder": folders[name], "file": file})
        entries = [entry | {"file": file} for (entry, _), file in zip(logs, files)]
        manifest = _publish(root, out, entries, manifests[0]["variants"], manifest_units)
    except BaseException:
        shutil.rmtree(root, ignore_errors=True)
        raise
    return manifest


def _number(value) -> float | None:
    """A figure for JSON: NaN (a class without ground truth) as null."""
    return None if not np.isfinite(value) else round(float(value), 6)


@dataclass
class FailureIndex:
    """An index opened for queries: DuckDB tables ``objects``, ``predictions`` and ``frames``
    of its Parquet files, read into DuckDB's memory once (a filter-and-sort over a million objects
    then takes about 13 ms, against about 100 ms straight from 200 files: bench/failure_query.py),
    or, with ``in_memory=False``, views that read the files at each query."""

    path: Path
    manifest: dict
    db: object  # duckdb connection

    @classmethod
    def open(
        cls,
        path: str | Path,
        logs: list[Log] | None = None,
        in_memory: bool = True,
        keys: dict[str, str] | None = None,
    ) -> FailureIndex:
        """Open ``path``; with ``logs``, refuse an index built from other contents of them, and
        with ``keys`` (variant -> :meth:`DetectorSpec.key`), one built from other checkpoints or
        files of those variants (one line: stale or foreign). ``matches`` is always a view."""
        import duckdb

        path = Path(path)
        manifest = read_manifest(path)
        db = duckdb.connect()
        for table in TABLES:
            files = sorted((path / table).glob("*/*.parquet"))
            if not files:
                raise UserError(f"{path}/{table}: no Parquet files (not an index, or a damaged one)")
            listed = ", ".join("'" + str(f).replace("'", "''") + "'" for f in files)
            try:
                kind = "TABLE" if in_memory and table in QUERIED else "VIEW"
                db.execute(f"CREATE {kind} {table} AS SELECT * FROM read_parquet([{listed}], union_by_name = true)")
                db.execute(f"SELECT count(*) FROM {table}").fetchone()
            except duckdb.Error as e:
                raise UserError(f"{path}/{table}: not a readable index ({str(e).splitlines()[0][:100]})") from None
        shares = sorted((path / SHARES).glob("*.parquet"))
        if shares and in_memory:
            listed = ", ".join("'" + str(f).replace("'", "''") + "'" for f in shares)
            try:
                db.execute(
                    "CREATE TABLE frames_ AS SELECT f.*, "
                    + ", ".join(f"s.ap_gain_{c}, s.ap_lost_share_{c}" for c in CLASS_NAMES)
                    + f" FROM frames f LEFT JOIN read_parquet([{listed}]) s USING (variant, log, frame)"
                )
                db.execute("DROP TABLE frames")
                db.execute("ALTER TABLE frames_ RENAME TO frames")
            except duckdb.Error as e:
                raise UserError(f"{path}/{SHARES}: not a readable index ({str(e).splitlines()[0][:100]})") from None
        index = cls(path, manifest, db)
        if logs is not None:
            index.check(logs)
        if keys is not None:
            index.check_keys(keys)
        return index

    def check(self, logs: list[Log]) -> None:
        """One line unless the index was built from these logs as they are now (a log it does not
        hold: foreign; a log whose manifest changed since: stale)."""
        built = {e.get("name"): e.get("manifest_sha256") for e in self.manifest.get("logs", []) if isinstance(e, dict)}
        for log in logs:
            if log.name not in built:
                raise UserError(f"{self.path}: the index was not built from log {log.name!r} (rebuild: priorlens mine)")
            if built[log.name] != log_hash(log):
                raise UserError(f"{self.path}: stale: log {log.name!r} changed since the index was built")

    def check_keys(self, keys: dict[str, str]) -> None:
        """One line when a variant of ``keys`` that the index holds was built from other files
        (a retrained checkpoint, another results file): stale. A variant built from a detector
        in process (the inspector's own build, :func:`build_index` with callables) has no key."""
        built = {v.get("name"): v.get("key") for v in self.manifest.get("variants", []) if isinstance(v, dict)}
        for name, key in keys.items():
            if built.get(name) is not None and built[name] != key:  # None: built in process, no key kept
                raise UserError(
                    f"{self.path}: stale: variant {name!r} was built from other checkpoints or files "
                    "(rebuild: priorlens mine)"
                )

    def log_names(self) -> list[str]:
        return [e.get("name") for e in self.manifest.get("logs", []) if isinstance(e, dict)]

    def query(self, sql: str, params: list | None = None) -> list[dict]:
        """Rows of a SQL query over the three views, as dicts."""
        cursor = self.db.execute(sql, params or [])
        names = [d[0] for d in cursor.description]
        return [dict(zip(names, row)) for row in cursor.fetchall()]

    def worst_objects(self, where: str = "TRUE", params: list | None = None, limit: int = 50) -> list[dict]:
        """The objects in range that were missed (at IoU 0.1), nearest first within the worst
        kind (no prediction of their class within 4 m, then those whose best near score is low)."""
        return self.query(
            f"SELECT * FROM objects WHERE in_range AND NOT found_iou AND ({where}) "
            "ORDER BY best_score_4m ASC, distance ASC, log, frame, row LIMIT ?",
            [*(params or []), limit],
        )

    def worst_failures(
        self,
        variant: str,
        kind: str = MISSED,
        logs: list[str] | None = None,
        filters: dict[str, str] | None = None,
        limit: int = 100,
    ) -> list[dict]:
        """The failures of ``variant`` in the order docs/failures.md defines (the Failures tab's list,
        the failure reels): ``kind`` :data:`MISSED` gives the missed objects in range (no box of
        their class within 4 m first, then by the best score near them, nearest first); a kind of
        :data:`FP_KINDS` gives those false positives in range, highest score first. ``logs``
        restricts to those log names; ``filters`` maps ``class``, ``band`` or ``camera`` to a
        value (a camera: one of the object's cameras, or a ray query's camera)."""
        where, params = ["variant = ?"], [variant]
        if logs is not None:
            where.append(f"log IN ({', '.join('?' * len(logs))})" if logs else "FALSE")
            params += list(logs)
        for column, value in (filters or {}).items():
            if column == "camera":
                where.append("list_contains(string_split(cameras, ','), ?)" if kind == MISSED else "origin_camera = ?")
            elif column in ("class", "band"):
                where.append(f"{column} = ?")
            else:
                raise ValueError(f"filters: no column {column!r} (class, band, camera)")
            params.append(value)
        if kind == MISSED:
            return self.worst_objects(" AND ".join(where), params, limit=limit)
        if kind not in FP_KINDS:
            raise ValueError(f"kind: expected {MISSED!r} or one of {FP_KINDS}, not {kind!r}")
        where.append("fp_kind = ?")
        params.append(kind)
        sql = (
            f"SELECT * FROM predictions WHERE in_range AND NOT tp AND {' AND '.join(where)} "
            "ORDER BY score DESC, log, frame, row LIMIT ?"
        )
        return self.query(sql, [*params, limit])

    def worst_frames(
        self, variant: str, logs: list[str] | None = None, cls: str | None = None, limit: int = 100
    ) -> list[dict]:
        """The frames of ``variant`` that lose the most AP, in the order docs/failures.md defines:
        by their share of the AP lost (of class ``cls``; None: the two classes' shares summed),
        then by failure score (misses plus false positives' scores)."""
        columns = {r["column_name"] for r in self.query("SELECT column_name FROM (DESCRIBE frames)")}
        classes = [cls] if cls is not None else list(CLASS_NAMES)
        if cls is not None and cls not in CLASS_NAMES:
            raise ValueError(f"cls: expected one of {CLASS_NAMES}, not {cls!r}")
        shares = [f"coalesce(ap_lost_share_{c}, 0)" for c in classes if f"ap_lost_share_{c}" in columns]
        where, params = ["variant = ?"], [variant]
        if logs is not None:
            where.append(f"log IN ({', '.join('?' * len(logs))})" if logs else "FALSE")
            params += list(logs)
        share = " + ".join(shares) if shares else "0"
        sql = (
            f"SELECT *, {share} AS ap_lost_share FROM frames WHERE {' AND '.join(where)} "
            "ORDER BY ap_lost_share DESC, failure_score DESC, log, frame LIMIT ?"
        )
        return self.query(sql, [*params, limit])

    def breakdown(self) -> list[dict]:
        """Per variant and class: objects, found and missed at IoU 0.1 and at 4 m, and false
        positives by kind."""
        fp = ", ".join(f"sum(CASE WHEN fp_kind = '{k}' THEN 1 ELSE 0 END) AS fp_{k}" for k in FP_KINDS)
        objects = self.query(
            "SELECT variant, class, count(*) AS objects, sum(found_iou::INT) AS found_iou, "
            "sum(found_4m::INT) AS found_4m FROM objects WHERE in_range GROUP BY variant, class ORDER BY variant, class"
        )
        fps = {
            (r["variant"], r["class"]): r
            for r in self.query(
                f"SELECT variant, class, {fp} FROM predictions WHERE in_range AND NOT tp GROUP BY variant, class"
            )
        }
        for r in objects:
            r |= {k: v for k, v in fps.get((r["variant"], r["class"]), {}).items() if k.startswith("fp_")}
        return objects

    def compare(self, a: str, b: str, min_score: float = 0.0) -> dict[str, list[dict]]:
        """What variant ``b`` fixed and what it broke against ``a``, object by object over the
        whole index: ``fixed`` the objects ``a`` missed and ``b`` found (at BEV IoU 0.1, by a
        prediction of score >= ``min_score``), ``broke`` those ``a`` found and ``b`` missed. The
        matching is greedy by score, so an object's match at a threshold is the one it has at 0
        when its score reaches the threshold: exact, not an approximation."""
        found = "({v}.found_iou AND {v}.prediction_score >= ?)"
        fa, fb = found.format(v="a"), found.format(v="b")
        params = [a, b, min_score, min_score]
        return {
            "fixed": self.query(_compare_sql(f"NOT {fa} AND {fb}"), params),
            "broke": self.query(_compare_sql(f"{fa} AND NOT {fb}"), params),
        }


def _compare_sql(found: str) -> str:
    return (
        "SELECT a.log, a.frame, a.row, a.class, a.band, a.distance, a.cameras FROM objects a JOIN objects b "
        "ON a.log = b.log AND a.frame = b.frame AND a.row = b.row "
        f"WHERE a.variant = ? AND b.variant = ? AND a.in_range AND {found} ORDER BY a.log, a.frame, a.row"
    )
