"""Reading JSON that came from someone else: a log's manifest, a checkpoint's config, a history.

``json.loads`` raises more than ``JSONDecodeError`` on hostile text (``ValueError`` for an
integer of more than 4,300 digits, ``RecursionError`` for deep nesting), and accepts strings that
cannot be printed or encoded (lone surrogates). :func:`parse_json` turns all of them into one
:class:`UserError` line that names the file and, where it can, the field.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from model.errors import UserError, shown

#: Deepest nesting of arrays and objects a priorlens JSON file may have (a manifest needs 6).
MAX_DEPTH = 32


def parse_json(data: bytes | str, file: str | Path, error: type[UserError] = UserError) -> Any:
    """The JSON document in ``data`` (read from ``file``); raises ``error`` with one line when it
    is not UTF-8 JSON, nests deeper than :data:`MAX_DEPTH`, or holds a string that is not valid
    Unicode text (a lone surrogate)."""
    try:
        text = data.decode("utf-8") if isinstance(data, bytes) else data
        doc = json.loads(text)
    except UnicodeDecodeError as e:
        raise error(f"{file}: not UTF-8 text (byte {e.start})") from None
    except json.JSONDecodeError as e:
        raise error(f"{file}: not valid JSON ({e})") from None
    except RecursionError:
        raise error(f"{file}: not valid JSON (nested deeper than {MAX_DEPTH} levels)") from None
    except ValueError as e:  # an integer beyond Python's digit limit
        raise error(f"{file}: not valid JSON ({str(e).split(';')[0][:100]})") from None
    _check_tree(doc, file, error)
    return doc


def _check_tree(doc: Any, file: str | Path, error: type[UserError]) -> None:
    """Depth and string checks, iteratively (a recursive walk could itself overflow)."""
    stack: list[tuple[Any, str, int]] = [(doc, "", 0)]
    while stack:
        value, where, depth = stack.pop()
        if isinstance(value, dict | list):
            if depth >= MAX_DEPTH:
                raise error(f"{file}: {where or '(top level)'}: nested deeper than {MAX_DEPTH} levels")
            items = value.items() if isinstance(value, dict) else enumerate(value)
            for key, child in items:
                if isinstance(key, str):
                    _check_text(key, where or "(top level)", file, error)
                stack.append((child, f"{where}.{key}" if where else str(key), depth + 1))
        elif isinstance(value, str):
            _check_text(value, where or "(top level)", file, error)


def _check_text(text: str, where: str, file: str | Path, error: type[UserError]) -> None:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        shown = "".join(c if c.isprintable() and not "\ud800" <= c <= "\udfff" else "?" for c in where[:80])
        raise error(f"{file}: {shown}: not valid Unicode text (a lone surrogate)") from None


def numbers(value: Any, n: int, bound: float, where: str, nulls: bool = False) -> list:
    """``value`` from a JSON document as ``n`` floats: a flat list of ``n`` JSON numbers within
    +-``bound`` (``None`` too where ``nulls``); no booleans, no strings such as ``"1.0"``, no
    nested lists, no NaN or infinity. The comparison runs before any conversion, so a 4,000-digit
    integer is refused, not overflowed. A one-line error naming ``where`` otherwise."""

    def ok(v) -> bool:
        if v is None:
            return nulls
        return isinstance(v, int | float) and not isinstance(v, bool) and abs(v) <= bound  # NaN compares False

    if not isinstance(value, list) or len(value) != n or not all(ok(v) for v in value):
        got = shown(value[0] if n == 1 and isinstance(value, list) and value else value)
        kind = f"a list of {n} numbers" + (" or nulls" if nulls else "") if n > 1 else "a number"
        raise UserError(f"{where}: expected {kind} within +-{bound:g}, got {got}")
    return [None if v is None else float(v) for v in value]
