"""What a tab draws while the user looks, so that the next likely change is a switch of
visibility: the results one prior's checkbox away staged into hidden scene slots, the blocks the
shown slot lacks, its score bands around the threshold shown, and the view images of the blocks
and thresholds next to the shown ones (drawn, not sent). It runs from the tab's tick, never waits
for the tab's lock, computes nothing (what the prefetcher cached is drawn) and stays out of the way
while the tab plays or any tab handles a user's action."""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING

from inspector.frame_view import SCORE_STEP, DrawOptions, block_drawables, highlighted, result_drawables, view_images
from inspector.scene_slots import SlotKey
from model.detector.inspection import FrameResult
from model.detector.variants import one_toggle_away

if TYPE_CHECKING:
    from inspector.app import ClientView

#: How long a tab must have been left alone before it stages results: the staged geometry makes
#: the page render for a while, which would hold back the response to a quick next click.
STAGE_AFTER_IDLE_S = 1.0
#: How long a tab must have been left alone before it draws the view images of the blocks next to
#: the shown one (on the server alone: nothing reaches the page until a change of block asks).
NEAR_BLOCKS_AFTER_S = 0.2


class IdleStaging:
    """The drawing ahead of one tab (``view``), from its tick."""

    def __init__(self, view: ClientView):
        self.view = view

    def draw_near_block_images(self) -> bool:
        """Once the tab has been left alone for :data:`NEAR_BLOCKS_AFTER_S`, draw the view images of
        the blocks next to the shown one and of the score thresholds a step either side (those the
        shown slot's score bands reach; nothing is sent), so that a change to one of them resends
        pictures already drawn. The drawing runs outside the tab's lock (a click meanwhile is not
        held up); returns whether it drew any."""
        view = self.view
        if not self._quiet_for(NEAR_BLOCKS_AFTER_S) or not view.shared.lock.acquire(blocking=False):
            return False
        try:
            held, jobs = self._near_block_images()
        finally:
            view.shared.lock.release()
        if not jobs:
            return False
        drawn = [(key, block, highlighted(view_images(*args), mark)) for key, block, args, mark in jobs]
        with view.shared.lock:
            for key, block, images in drawn:
                if held is view.slots.keys[view.slots.shown]:  # still the shown drawing
                    view.slot_images.put(view.slots.shown, key, block, images)
        return True

    def _near_block_images(self) -> tuple[SlotKey | None, list[tuple]]:
        """What :meth:`draw_near_block_images` draws, under the tab's lock: the shown slot's key,
        and ``(key at the images' threshold, block, view_images args)`` each."""
        view = self.view
        shown, held = view.slots.shown, view.slots.keys[view.slots.shown]
        frame = view.log.frames[view.state.frame]
        compare = (
            view.shared.inspection.peek(frame, view.state.compare, view.state.what) if view.state.compare else None
        )
        overlay, options = view.state.compare_mode == "overlay", view.options()
        result = self._shown_result(frame, compare, overlay, options)
        if result is None:
            return held, []
        blocks = len(result.trace.layers)
        layer = range(blocks)[view.state.layer]
        near = [(k, options) for k in (layer - 1, layer + 1) if 0 <= k < blocks]
        for step in (-SCORE_STEP, SCORE_STEP):
            threshold = round(options.min_score + step, 6)
            moved = dataclasses.replace(options, min_score=threshold)
            if 0.0 <= threshold <= 1.0 and view.key_here(result, compare, overlay, moved).reaches(held):
                near.append((layer, moved))
        keyed = [(view.key_here(result, compare, overlay, at), k, at) for k, at in near]
        missing = [(key, k, at) for key, k, at in keyed if not view.slot_images.holds(shown, key, k)]
        if not missing:
            return held, []
        images, bases = view.frame_images(gt=options.gt)
        jobs = []
        for key, k, at in missing:
            drawn = result_drawables(frame, result, at, compare if overlay else None)
            args = (frame, images, bases, block_drawables(drawn, k, at), at, compare, overlay)
            jobs.append((key, k, args, view.state.highlight))
        return held, jobs

    def _quiet_for(self, seconds: float) -> bool:
        """Whether the tab has been left alone for ``seconds`` and is not playing."""
        view = self.view
        if view.shared.inspection is None or not view.state.variant or view.playback.playing.value:
            return False
        return time.monotonic() - view.last_action >= seconds

    def stage_neighbours(self) -> bool:
        """Once the tab has been left alone for :data:`STAGE_AFTER_IDLE_S`, draw the results one
        prior's checkbox away from the shown one into hidden slots, those the prefetching has
        cached (nothing is computed here), and the blocks the shown slot lacks, all in one batch,
        so that a toggle to one of them or a change of block is a switch of visibility. Returns
        whether it drew any; it never waits for the lock, and does nothing while the tab plays or
        any tab handles a user's action."""
        view = self.view
        inspection = view.shared.inspection
        prefetch = view.shared.prefetch
        if not self._quiet_for(STAGE_AFTER_IDLE_S):
            return False
        if prefetch is not None and prefetch.busy():
            return False
        if not view.shared.lock.acquire(blocking=False):
            return False
        try:
            if view.slots.keys[view.slots.shown] is None:
                return False
            frame = view.log.frames[view.state.frame]
            compare = None
            if view.state.compare:
                compare = inspection.peek(frame, view.state.compare, view.state.what)
                if compare is None:
                    return False
            overlay = view.state.compare_mode == "overlay"
            options = dataclasses.replace(view.options(), query=-1)  # a toggle clears the selected query
            staged = 0
            with view.client.atomic():
                staged += self._reband_shown(frame, compare, overlay)
                staged += self._fill_shown_blocks(frame, compare, overlay)  # left out while playing
                for variant in one_toggle_away(view.state.variant, inspection.variants):
                    result = inspection.peek(frame, variant, view.state.what)
                    if result is None:
                        continue
                    key = view.key_here(result, compare, overlay, options)
                    if view.slots.holding(key) is not None:
                        continue
                    slot = view.slots.choose(key, view.near_variants(), keep=view.slots.shown)
                    if slot is None:
                        break
                    drawn = result_drawables(frame, result, options, compare if overlay else None)
                    # The shown block alone (the others follow when it is shown), and its view
                    # images, so that the toggle only sends what is ready.
                    blocks = [drawn if k == drawn.layer else None for k in range(len(result.trace.layers))]
                    view.scene.stage(slot, drawn, options, blocks)
                    view.slots.keys[slot] = key
                    images = view.drawn_view_images(frame, drawn, options, compare, overlay)
                    view.slot_images.put(slot, key, drawn.layer, images)
                    result.outcomes(frame, options.min_score, options.nms)  # the panels' counts, kept
                    staged += 1
            if staged:
                view.client.flush()
            return staged > 0
        finally:
            view.shared.lock.release()

    def _reband_shown(self, frame, compare: FrameResult | None, overlay: bool) -> bool:
        """Draw the shown slot's score bands again around the threshold shown, when they were drawn
        around another (a change of threshold within them leaves them where they were), so that a
        step on from there is a switch of visibility too; whether it did."""
        view = self.view
        shown, held, options = view.slots.shown, view.slots.keys[view.slots.shown], view.options()
        if held is None or round(held.options.min_score, 6) == round(options.min_score, 6):
            return False
        result = self._shown_result(frame, compare, overlay, options)
        if result is None:
            return False
        drawn = result_drawables(frame, result, options, compare if overlay else None)
        count = len(result.trace.layers)
        held_blocks = [k for k in range(count) if k not in view.scene.missing_blocks(shown, count)]
        view.scene.reband(shown, {k: block_drawables(drawn, k, options) for k in held_blocks}, options)
        view.slots.keys[shown] = view.key_here(result, compare, overlay, options)
        return True

    def _fill_shown_blocks(self, frame, compare: FrameResult | None, overlay: bool) -> bool:
        """Draw the blocks the shown slot lacks (a redraw during playback sends the shown block
        alone), hidden, from the cached result; whether there were any."""
        view = self.view
        shown, options = view.slots.shown, view.options()
        result = self._shown_result(frame, compare, overlay, options)
        missing = view.scene.missing_blocks(shown, len(result.trace.layers)) if result is not None else []
        if not missing:
            return False
        drawn = result_drawables(frame, result, options, compare if overlay else None)
        view.scene.fill_blocks(shown, {k: block_drawables(drawn, k, options) for k in missing}, options)
        return True

    def _shown_result(self, frame, compare, overlay: bool, options: DrawOptions) -> FrameResult | None:
        """The tab's result on ``frame`` (cached; nothing is computed) while the shown slot holds the
        tab's current drawing of it, else None."""
        view = self.view
        key = view.slots.keys[view.slots.shown]
        result = view.shared.inspection.peek(frame, view.state.variant, view.state.what)
        if key is None or result is None or not view.key_here(result, compare, overlay, options).reaches(key):
            return None
        return result
