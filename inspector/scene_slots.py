"""Which decoder result each of a tab's scene slots holds (``SceneNodes(..., slots=N)``), and
which slot the next one goes into: the bookkeeping that makes a change of block, a toggle back to
the result shown before, or a toggle to a staged result a switch of visibility."""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from dataclasses import dataclass

from inspector.frame_view import DrawOptions
from inspector.scene_nodes import Visible
from model.detector.inspection import FrameResult


@dataclass(frozen=True, eq=False)
class SlotKey:
    """What a slot's drawing of a result depends on, but the block shown: the trace (by identity:
    the frame, the variant's decoder and the what-ifs), the variant, the compared variant's trace
    (by identity, None without), the compare mode, the options (block 0 for all) and the layers
    on, and the tab's ``place`` it was drawn for (log, frame position, what-ifs)."""

    trace: object
    variant: str
    compared: object
    overlay: bool
    options: DrawOptions
    visible: Visible
    place: tuple

    def siblings(self, other: SlotKey) -> bool:
        """Whether ``other`` was drawn in the same place and state, for this or another variant."""
        return self.compared is other.compared and (self.overlay, self.options, self.visible, self.place) == (
            other.overlay,
            other.options,
            other.visible,
            other.place,
        )

    def same(self, other: SlotKey | None) -> bool:
        """Whether ``other`` describes the same drawing."""
        if other is None or self.trace is not other.trace:
            return False
        return self.variant == other.variant and self.siblings(other)


def slot_key(
    result: FrameResult, compare: FrameResult | None, overlay: bool, options: DrawOptions, visible: Visible, place
) -> SlotKey:
    """The :class:`SlotKey` of ``result`` drawn under ``options`` (any block) beside ``compare``."""
    compared = compare.trace if compare is not None else None
    any_block = dataclasses.replace(options, layer=0)
    return SlotKey(result.trace, result.variant, compared, overlay, any_block, visible, place)


class SlotTable:
    """The key of what each of ``size`` slots holds (None: nothing yet), and the shown slot."""

    def __init__(self, size: int):
        self.keys: list[SlotKey | None] = [None] * size
        self.shown = 0

    def holding(self, key: SlotKey | None) -> int | None:
        """The slot that holds the drawing ``key`` describes, if any."""
        if key is None:
            return None
        return next((s for s, held in enumerate(self.keys) if key.same(held)), None)

    def choose(self, key: SlotKey | None, near: set[str], keep: int | None = None) -> int | None:
        """The slot to draw ``key``'s result into, any but ``keep``: an empty one, else one drawn
        for another place or state, else one holding a variant outside ``near`` (those one
        checkbox away from the tab's); None when every other slot holds one of ``near``."""
        slots = [s for s in range(len(self.keys)) if s != keep]
        empty = [s for s in slots if self.keys[s] is None]
        if empty or key is None:
            return (empty or slots)[0] if slots else None
        stale = [s for s in slots if not key.siblings(self.keys[s])]
        if stale:
            return stale[0]
        far = [s for s in slots if self.keys[s].variant not in near]
        return far[0] if far else None


class SlotImages:
    """The view images (camera mosaic, BEV) drawn for what each slot holds, per decoder block, so
    that showing a slot's result again, or another block of it, resends pictures already drawn:
    at most ``blocks`` blocks a slot (the least recently used go first), only for the key the
    slot holds."""

    def __init__(self, blocks: int = 4):
        self.blocks = blocks
        self._held: dict[int, tuple[SlotKey, OrderedDict]] = {}

    def get(self, slot: int | None, key: SlotKey | None, block: int):
        """The images of ``block`` of ``key``'s drawing in ``slot``, or None."""
        held = self._held.get(slot)
        if key is None or held is None or not key.same(held[0]) or block not in held[1]:
            return None
        held[1].move_to_end(block)
        return held[1][block]

    def put(self, slot: int, key: SlotKey, block: int, images) -> None:
        """Keep ``images`` for ``block`` of ``key``'s drawing in ``slot`` (another key's go)."""
        held = self._held.get(slot)
        if held is None or not key.same(held[0]):
            held = self._held[slot] = (key, OrderedDict())
        held[1][block] = images
        held[1].move_to_end(block)
        while len(held[1]) > self.blocks:
            held[1].popitem(last=False)
