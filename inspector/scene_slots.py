"""Which decoder result each of a tab's scene slots holds (``SceneNodes(..., slots=N)``), and
which slot the next one goes into: the bookkeeping that makes a change of block or of score
threshold (within the slot's score bands), a toggle back to the result shown before, or a toggle
to a staged result a switch of visibility."""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from dataclasses import dataclass

from inspector.frame_view import DrawOptions, band_offset
from model.detector.inspection import FrameResult


@dataclass(frozen=True, eq=False)
class SlotKey:
    """What a slot's drawing of a result depends on, but the block shown: the trace (by identity:
    the frame, the variant's decoder and the what-ifs), the variant, the compared variant's trace
    (by identity, None without), the compare mode, the options (block 0 for all; the layers on
    among them), and the tab's ``place`` it was drawn for (log, frame position, what-ifs).

    A slot's key is that of its drawing at the threshold its score bands are drawn around; a key
    at another threshold the bands show (:func:`frame_view.band_offset`) *reaches* it
    (:meth:`reaches`), unless the query paths are on (they follow the shown predictions)."""

    trace: object
    variant: str
    compared: object
    overlay: bool
    options: DrawOptions
    place: tuple

    def siblings(self, other: SlotKey, threshold: str = "same") -> bool:
        """Whether ``other`` was drawn in the same place and state, for this or another variant;
        ``threshold``: "same" (the same score threshold too), "bands" (``other``'s score bands
        show this one's, :meth:`reaches`) or "any"."""
        options = self.options
        if threshold == "any" or (threshold == "bands" and self._in_bands(other)):
            options = dataclasses.replace(options, min_score=other.options.min_score)
        return self.compared is other.compared and (self.overlay, options, self.place) == (
            other.overlay,
            other.options,
            other.place,
        )

    def _in_bands(self, other: SlotKey) -> bool:
        offset = band_offset(other.options.min_score, self.options.min_score)
        return offset is not None and (offset == 0 or not self.options.paths)

    def same(self, other: SlotKey | None, threshold: str = "same") -> bool:
        """Whether ``other`` describes the same drawing (``threshold``: as :meth:`siblings`)."""
        if other is None or self.trace is not other.trace:
            return False
        return self.variant == other.variant and self.siblings(other, threshold)

    def reaches(self, other: SlotKey | None) -> bool:
        """Whether the drawing ``other`` describes shows this one by a switch of visibility: the
        same, or the same at another score threshold whose bands hold this one's."""
        return self.same(other, "bands")


def slot_key(result: FrameResult, compare: FrameResult | None, overlay: bool, options: DrawOptions, place) -> SlotKey:
    """The :class:`SlotKey` of ``result`` drawn under ``options`` (any block) beside ``compare``."""
    compared = compare.trace if compare is not None else None
    any_block = dataclasses.replace(options, layer=0)
    return SlotKey(result.trace, result.variant, compared, overlay, any_block, place)


class SlotTable:
    """The key of what each of ``size`` slots holds (None: nothing yet), and the shown slot."""

    def __init__(self, size: int):
        self.keys: list[SlotKey | None] = [None] * size
        self.shown = 0

    def holding(self, key: SlotKey | None) -> int | None:
        """The slot that holds the drawing ``key`` describes, if any: one drawn at its threshold
        first, else one whose score bands reach it (:meth:`SlotKey.reaches`)."""
        if key is None:
            return None
        exact = next((s for s, held in enumerate(self.keys) if key.same(held)), None)
        return exact if exact is not None else next((s for s, held in enumerate(self.keys) if key.reaches(held)), None)

    def choose(self, key: SlotKey | None, near: set[str], keep: int | None = None) -> int | None:
        """The slot to draw ``key``'s result into, any but ``keep``: an empty one, else one drawn
        for another place or state, else one holding a variant outside ``near`` (those one
        checkbox away from the tab's); None when every other slot holds one of ``near``."""
        slots = [s for s in range(len(self.keys)) if s != keep]
        empty = [s for s in slots if self.keys[s] is None]
        if empty or key is None:
            return (empty or slots)[0] if slots else None
        stale = [s for s in slots if not key.siblings(self.keys[s], "bands")]
        if stale:
            return stale[0]
        far = [s for s in slots if self.keys[s].variant not in near]
        return far[0] if far else None


class SlotImages:
    """The view images (camera mosaic, BEV) drawn for what each slot holds, per decoder block and
    score threshold, so that showing a slot's result again, another block of it or another
    threshold resends pictures already drawn: at most ``blocks`` of them a slot (the least
    recently used go first), only for the drawing the slot holds (at any threshold)."""

    def __init__(self, blocks: int = 6):
        self.blocks = blocks
        self._held: dict[int, tuple[SlotKey, OrderedDict]] = {}

    def get(self, slot: int | None, key: SlotKey | None, block: int):
        """The images of ``block`` of ``key``'s drawing (at its threshold) in ``slot``, or None;
        they become the most recently used."""
        kept = self._kept(slot, key)
        index = (block, _threshold(key))
        if kept is None or index not in kept:
            return None
        kept.move_to_end(index)
        return kept[index]

    def holds(self, slot: int | None, key: SlotKey | None, block: int) -> bool:
        """Whether :meth:`get` would find the images, leaving the order of use as it is (a check
        for what to draw ahead must not keep old pictures from going first)."""
        kept = self._kept(slot, key)
        return kept is not None and (block, _threshold(key)) in kept

    def _kept(self, slot: int | None, key: SlotKey | None) -> OrderedDict | None:
        held = self._held.get(slot)
        return None if key is None or held is None or not key.same(held[0], "any") else held[1]

    def put(self, slot: int, key: SlotKey, block: int, images) -> None:
        """Keep ``images`` for ``block`` of ``key``'s drawing in ``slot`` (another drawing's go)."""
        held = self._held.get(slot)
        if held is None or not key.same(held[0], "any"):
            held = self._held[slot] = (key, OrderedDict())
        index = (block, _threshold(key))
        held[1][index] = images
        held[1].move_to_end(index)
        while len(held[1]) > self.blocks:
            held[1].popitem(last=False)


def _threshold(key: SlotKey | None) -> float | None:
    return None if key is None else round(key.options.min_score, 6)
