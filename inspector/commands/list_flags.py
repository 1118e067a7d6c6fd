"""The one syntax of the list flags: values separated by spaces, as the shell splits them
(``--logs A B``, ``--results A=a.json B=b.json``, ``--variants none feat,loc,query``), since a
variant's name holds commas and a run's is ``NAME=PATH``. ``--variants`` is parsed here once for
``export``, ``mine`` and ``diagnose``, and ``--results``/``--traces NAME=FILE`` for ``inspect``,
``mine`` and ``export``.
"""

from __future__ import annotations

import argparse

from model.detector.variants import SHOWN_VARIANTS, name_of, prior_names
from model.errors import UserError

ALL = "all"


def add_variants(p: argparse.ArgumentParser, alone: str | None = None) -> None:
    """``--variants all`` (the default) or ``--variants NAME ...``; with ``alone``, what
    ``--variants`` given no names means (else it needs one)."""
    p.add_argument(
        "--variants", nargs="*" if alone else "+", default=[ALL], metavar="VARIANT",
        help="'all' (default: every decoder under --checkpoints) or names separated by spaces, like "
        "none feat,loc,query" + (f"; --variants alone: {alone}" if alone else ""),
    )  # fmt: skip


def variants_of(names: list[str], found) -> list[str]:
    """The variants ``--variants`` names, each in the table's spelling (``loc,feat`` is
    ``feat,loc``), among ``found`` (those under ``--checkpoints``); one line for a bad name."""
    found = list(found)
    if names == [ALL]:
        return found
    chosen = []
    for text in names:
        if text == ALL:
            raise UserError(f"--variants: '{ALL}' stands alone; got {' '.join(names)}")
        if text == "" or ";" in text:
            raise UserError(f"--variants: names are separated by spaces (--variants none feat,loc); got {text!r}")
        name = text if text in SHOWN_VARIANTS else _table_name(text)
        if name not in found:
            raise UserError(f"--variants: no checkpoint for {name}; available: {', '.join(found) or 'none'}")
        if name not in chosen:
            chosen.append(name)
    return chosen


def _table_name(text: str) -> str:
    try:
        return name_of(prior_names(text))
    except ValueError as e:
        raise UserError(str(e).replace("--priors", "--variants")) from None


def named_runs(results: list[str], traces: list[str]) -> tuple[dict[str, str], dict[str, str]]:
    """``--results NAME=FILE ...`` and ``--traces NAME=FILE ...`` as name -> file, each name one
    run's own (not one of our variants', not another run's)."""
    named = {}
    for flag, items, suffix in (("--results", results, "json"), ("--traces", traces, "safetensors")):
        for item in items:
            name, sep, path = item.partition("=")
            if not sep or not name or not path:
                raise UserError(f"{flag}: expected NAME=FILE.{suffix}, got {item!r}")
            if name in named or name in SHOWN_VARIANTS:
                raise UserError(f"{flag}: the name {name!r} is taken; give each run its own name")
            named[name] = (flag, path)
    pick = lambda which: {n: p for n, (flag, p) in named.items() if flag == which}  # noqa: E731
    return pick("--results"), pick("--traces")
