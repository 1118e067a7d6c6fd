"""Input text in the inspector's markdown: :func:`inspector.markup.literal` leaves nothing that
markdown or HTML could read as structure, and decodes to exactly the text (pure, no browser)."""

from __future__ import annotations

import html
import re

from hypothesis import given
from hypothesis import strategies as st

from inspector.markup import REPLACEMENT, literal
from inspector.panels import ap_table

REFERENCE = re.compile(r"&#\d+;")
HOSTILE = [
    "<svg><script>alert(3)</script></svg>",
    "<iframe srcdoc='<script>parent.alert(8)</script>'></iframe>",
    "<style>body{display:none}</style>",
    "<img src=x onerror=alert(1)>",
    "[x](javascript:alert(1)) *em* __strong__ `code` ~~del~~ | a | b |",
    "{alert(1)} &lt; &#60; \\<b> www.example.com http://example.com a@b.co",
    "# heading",
    "1. item",
    "    indented code",
]


def outside_references(markdown: str) -> str:
    return REFERENCE.sub("", markdown)


@given(st.text())
def test_no_markup_character_is_left_outside_a_reference(text):
    out = literal(text)
    rest = outside_references(out)
    assert not set(rest) & set("<>*_[]`|{}&\\~#!()") and "&" not in rest
    assert all(c.isalnum() or not c.isascii() for c in rest)  # letters, digits, non-ASCII only
    assert out.isprintable()  # no newline, tab or NUL: nothing can end a line or a block


@given(st.text(st.characters().filter(str.isprintable)))
def test_printable_text_decodes_back_to_itself(text):
    assert html.unescape(literal(text)) == text


def test_hostile_strings_decode_to_themselves_and_keep_no_tag():
    for text in HOSTILE:
        out = literal(text)
        assert html.unescape(out) == text
        assert "<" not in out and ">" not in out and "javascript:" not in out


def test_control_characters_show_as_a_space_or_the_replacement_character():
    assert html.unescape(literal("a\nb\tc\r\nd")) == "a b c  d"
    assert html.unescape(literal("nul\x00bell\x07rlo\u202e")) == f"nul{REPLACEMENT}bell{REPLACEMENT}rlo{REPLACEMENT}"
    assert literal("CAM_FRONT é 車") == "CAM&#95;FRONT&#32;é&#32;車"


def test_the_ap_table_shows_hostile_log_and_variant_names_as_text():
    ap = {"ap": [0.5, 0.25]}
    row = {"ap_bev_iou_0.1": ap, "ap_centre_4m": ap, "ap_nuscenes": ap}
    table = ap_table({HOSTILE[0]: row, HOSTILE[4]: row}, HOSTILE[1])
    assert "<" not in table and "javascript:" not in table
    body = table.splitlines()[4:]
    assert [line.count("|") for line in body] == [8, 8]  # a name's "|" splits no cell
    assert html.unescape(table.splitlines()[0]).startswith(f"**{HOSTILE[1]}**: AP")
