"""Names from inputs as names of outputs: the one function that makes a name from a file (a log's
name, a scene's, a camera's, a variant's from a flag) safe as one file-name component. Every
writer builds its output names through :func:`safe_name`, so no name ever becomes a path."""

from __future__ import annotations

import re

from model.errors import UserError

#: Longest file-name stem we write (bytes of ASCII); file systems allow 255 with the suffix.
MAX_STEM = 120


def safe_name(text: str, fallback: str = "log") -> str:
    """``text`` (data from an input) as one file-name component: every character outside
    ``A-Z a-z 0-9 . _ -`` (separators, NUL, newlines, anything else) becomes ``_``, leading dots
    go (no ``.``, ``..`` or hidden files), and it is cut to :data:`MAX_STEM`; an empty result is
    ``fallback``."""
    name = re.sub(r"[^A-Za-z0-9._-]", "_", str(text)).lstrip(".")[:MAX_STEM]
    return name or fallback


def unique_names(names: list[str], what: str, fallback: str = "log") -> list[str]:
    """:func:`safe_name` of each of ``names``; a one-line ``UserError`` naming ``what`` when two
    of them give the same file name (one output would replace the other)."""
    out: dict[str, str] = {}
    for name in names:
        safe = safe_name(name, fallback)
        if safe in out:
            first = out[safe]
            same = "are the same name" if first == name else f"both become {safe!r} as file names"
            raise UserError(f"{what}: {first!r} and {name!r} {same}; each needs a name of its own")
        out[safe] = name
    return list(out)
