"""The failure index's tables as CSV (docs/failures.md): ``objects.csv``, ``predictions.csv`` and
``frames.csv``, a header row and every row, written by DuckDB's ``COPY`` and put in place
together (:func:`model.atomic.publishing`).

Names in the tables come from inputs (a log's name, a camera's), and a spreadsheet runs a cell
that starts like a formula: every text cell that starts with one of :data:`FORMULA_STARTS` gets a
single quote in front (OWASP, "CSV injection"), so it opens as the text it is. Numbers are left
as they are (a -1 is a number, not a formula).
"""

from __future__ import annotations

from pathlib import Path

from inspector.export.formats import FORMATS
from model.atomic import publishing

#: The tables written, each to ``<table>.csv``.
CSV_TABLES = ("objects", "predictions", "frames")
#: What a spreadsheet reads as the start of a formula.
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")
#: The columns the rows are ordered by, where a table has them.
ORDER = ("variant", "log", "frame", "row")


def csv_paths(out: Path) -> list[Path]:
    return [Path(out) / f"{table}{FORMATS['csv'].suffix}" for table in CSV_TABLES]


def _sql_text(text: str) -> str:
    """A SQL string literal of ``text``."""
    return "'" + text.replace("'", "''") + "'"


def _neutralised(column: str) -> str:
    """The SQL of text column ``column`` with a quote before a cell that starts like a formula."""
    starts = ", ".join(_sql_text(c) for c in FORMULA_STARTS)
    return f"CASE WHEN left({column}, 1) IN ({starts}) THEN '''' || {column} ELSE {column} END AS {column}"


def table_sql(db, table: str) -> str:
    """The ``SELECT`` of every row of ``table`` as CSV writes it: text cells neutralised, in the
    order of :data:`ORDER`."""
    columns = db.execute(f"DESCRIBE {table}").fetchall()  # (name, type, ...)
    cells = [_neutralised(f'"{name}"') if kind == "VARCHAR" else f'"{name}"' for name, kind, *_ in columns]
    order = [f'"{c}"' for c in ORDER if c in {name for name, *_ in columns}]
    return f"SELECT {', '.join(cells)} FROM {table}" + (f" ORDER BY {', '.join(order)}" if order else "")


def write_csv(index, out: Path) -> list[Path]:
    """``out/<table>.csv`` of each of :data:`CSV_TABLES` of ``index`` (a
    :class:`model.failure_index.FailureIndex`), all three or none (the caller decides about
    ``--force``); returns their paths."""
    with publishing(out) as staging:
        for table, path in zip(CSV_TABLES, csv_paths(staging)):
            index.db.execute(f"COPY ({table_sql(index.db, table)}) TO {_sql_text(str(path))} (FORMAT csv, HEADER)")
    return csv_paths(out)
