"""The failure index: where a detector fails across a set of logs, as three tables in Parquet that
DuckDB (or Spark, Ray Data, pandas) reads as they are (docs/failures.md).

::

    INDEX/index.json                       what it was built from (logs, variants, their hashes)
    INDEX/objects/<variant>/<log>.parquet  one row per ground-truth object, frame and variant
    INDEX/predictions/<variant>/<log>.parquet   one row per kept prediction
    INDEX/frames/<variant>/<log>.parquet   one row per frame and variant

Each file is one log under one variant, so a build can be spread over machines by log and the
files put together afterwards: the index is the union of its files. The rows are those of
:mod:`model.detector.failures`. Names from inputs become folder and file names only through
:func:`model.naming.safe_name`; the names themselves are columns. An index is written in a scratch
folder and moved into place whole (:func:`model.atomic.publishing`).
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from model.atomic import replace_directory, scratch_folder
from model.classes import CLASS_NAMES
from model.data.log import Log
from model.detector.error_breakdown import delta_aps
from model.detector.failures import BANDS, FP_KINDS, MISSED, frame_failures
from model.detector.scoring import frame_truth
from model.errors import UserError
from model.files import read_json
from model.naming import unique_names

FORMAT = "priorlens-failure-index"
VERSION = 1
TABLES = ("objects", "predictions", "frames")

#: A detector as the index runs it: ``frame -> (predictions (boxes [N, 7], scores [N], classes
#: [N]), queries [N] or None, QueryOrigins or None)``.
FrameDetector = Callable[[object], tuple[tuple, np.ndarray | None, object]]


def decoder_detector(inspection, variant: str) -> FrameDetector:
    """Our decoder ``variant`` of an :class:`model.detector.inspection.Inspection` as the index runs
    it: the kept predictions, their queries, the queries' origins."""

    def detect(frame):
        r = inspection.run(frame, variant, remember=False)
        p = r.predictions
        pred = tuple(np.asarray(p[k]) for k in ("boxes", "scores", "classes"))
        return pred, np.asarray(p["queries"]), r.trace.origins

    return detect


def results_detector(found: dict) -> FrameDetector:
    """A results file's boxes (:func:`model.data.nuscenes.results.read_results`' dict, by log
    folder and frame index) as the index runs them: no queries."""
    empty = (np.zeros((0, 7)), np.zeros(0), np.zeros(0, np.int64))
    return lambda frame: (found.get((str(frame.log_dir), frame.index), empty), None, None)


def log_hash(log: Log) -> str:
    """The content key of a log: its manifest's SHA-256 (files are named and checked by it)."""
    return hashlib.sha256((Path(log.path) / "manifest.json").read_bytes()).hexdigest()[:16]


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


def build_index(
    logs: list[Log], detectors: dict[str, FrameDetector], out: str | Path, progress: Callable[[], None] | None = None
) -> Path:
    """The index of ``detectors`` (variant name -> :data:`FrameDetector`) on every frame of
    ``logs``, written to ``out`` whole (built in a scratch folder beside it, then swapped in; the
    caller decides about ``--force``)."""
    out = Path(out)
    log_folders = unique_names([log.name for log in logs], "the logs' names (each is a file of the index)")
    variant_folders = unique_names(list(detectors), "the variants' names (each is a folder of the index)", "variant")
    root = scratch_folder(out)
    try:
        breakdown = {}
        for (variant, detect), vfolder in zip(detectors.items(), variant_folders):
            scored = []  # (frame, truth, predictions) of every frame: the error breakdown's input
            for log, lfolder in zip(logs, log_folders):
                tables = {t: [] for t in TABLES}
                for frame in log.frames:
                    keys = {"variant": variant, "log": log.name, "frame": int(frame.index)}
                    pred, queries, origins = detect(frame)
                    truth = frame_truth(frame)
                    scored.append((frame, truth, pred))
                    objects, predictions = frame_failures(frame, truth, pred, queries, origins)
                    tables["objects"].append(_columns(objects, keys))
                    tables["predictions"].append(_columns(predictions, keys))
                    tables["frames"].append(pa.Table.from_pylist([_frame_row(keys, objects, predictions)]))
                    if progress:
                        progress()
                for name, parts in tables.items():
                    folder = root / name / vfolder
                    folder.mkdir(parents=True, exist_ok=True)
                    pq.write_table(pa.concat_tables(parts, promote_options="permissive"), folder / f"{lfolder}.parquet")
            daps = delta_aps(scored)
            breakdown[variant] = {k: dict(zip(CLASS_NAMES, map(_number, v))) for k, v in daps.items()}
        manifest = {
            "format": FORMAT,
            "version": VERSION,
            "logs": [
                {"name": log.name, "file": f, "manifest_sha256": log_hash(log)} for log, f in zip(logs, log_folders)
            ],
            "variants": [{"name": v, "folder": f} for v, f in zip(detectors, variant_folders)],
            # AP at BEV IoU 0.1 and each error kind's dAP (model/detector/error_breakdown.py)
            "breakdown": breakdown,
        }
        (root / "index.json").write_text(json.dumps(manifest, indent=1) + "\n")
        replace_directory(root, out)
    except BaseException:
        shutil.rmtree(root, ignore_errors=True)
        raise
    return out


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
    def open(cls, path: str | Path, logs: list[Log] | None = None, in_memory: bool = True) -> FailureIndex:
        """Open ``path``; with ``logs``, refuse an index built from other contents of them (one
        line: stale or foreign)."""
        import duckdb

        path = Path(path)
        manifest = read_json(path / "index.json")
        if not isinstance(manifest, dict) or manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
            raise UserError(f"{path}/index.json: expected a priorlens failure index of version {VERSION}")
        db = duckdb.connect()
        for table in TABLES:
            files = sorted((path / table).glob("*/*.parquet"))
            if not files:
                raise UserError(f"{path}/{table}: no Parquet files (not an index, or a damaged one)")
            listed = ", ".join("'" + str(f).replace("'", "''") + "'" for f in files)
            try:
                kind = "TABLE" if in_memory else "VIEW"
                db.execute(f"CREATE {kind} {table} AS SELECT * FROM read_parquet([{listed}], union_by_name = true)")
                db.execute(f"SELECT count(*) FROM {table}").fetchone()
            except duckdb.Error as e:
                raise UserError(f"{path}/{table}: not a readable index ({str(e).splitlines()[0][:100]})") from None
        index = cls(path, manifest, db)
        if logs is not None:
            index.check(logs)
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


def iter_rows(index: FailureIndex, table: str) -> Iterator[dict]:
    """Every row of ``table`` (for exports to CSV and the like)."""
    yield from index.query(f"SELECT * FROM {table} ORDER BY variant, log, frame, row")
