"""The one owner of input text in the inspector's markdown: :func:`literal`.

viser renders a markdown element with react-markdown and raw HTML passed through unsanitized, so
any text from an input (a log's or a camera's name, a ``--results``/``--traces`` NAME, an error
that quotes a file) interpolated as it is could run script in the page, restyle it, or turn into
links, emphasis and table cells. Every panel puts such text through :func:`literal`; our own
markup around it (``**bold**``, tables) stays markdown.
"""

from __future__ import annotations

#: Shown in place of a character that has no glyph (control, format, unassigned).
REPLACEMENT = "\ufffd"


def _literal_char(c: str) -> str:
    if not c.isprintable():  # newline, tab, NUL, bidi overrides, ...: seen, never structure
        return "&#32;" if c.isspace() else REPLACEMENT
    if c.isascii() and not c.isalnum():  # ASCII punctuation and the space
        return f"&#{ord(c)};"
    return c


def literal(text: str) -> str:
    """Markdown that shows exactly ``text``, nothing of it read as markup.

    Every ASCII character that is neither a letter nor a digit (``<``, ``*``, ``[``, ``|``,
    ``{``, ``&``, the space, ...) becomes a numeric character reference, ``&#60;``: CommonMark
    decodes a reference to literal text after the structure is parsed, so no HTML tag, emphasis,
    link, autolink, code span, table cell, list or heading can form, wherever the result is placed
    (a space as ``&#32;`` cannot indent a code block or end a line with a break). A character
    without a glyph is replaced where it stands: whitespace (newline, tab) by a space, anything
    else (NUL, other controls, format characters) by U+FFFD, so a name cannot hide its text or
    break its line. Letters, digits and other printable non-ASCII characters stay as they are.
    """
    return "".join(_literal_char(c) for c in str(text))
