"""The bookkeeping of a tab's scene slots: which result each holds, and where the next one goes."""

from __future__ import annotations

from inspector.frame_view import DrawOptions
from inspector.scene_slots import SlotImages, SlotKey, SlotTable


def _key(trace, variant: str, frame: int = 0, min_score: float = 0.3, paths: bool = False) -> SlotKey:
    return SlotKey(trace, variant, None, True, DrawOptions(min_score=min_score, paths=paths), (0, frame, None))


def test_a_slot_is_found_again_by_its_trace_and_state_not_by_equal_looking_traces():
    table = SlotTable(3)
    trace = object()
    table.keys[1] = _key(trace, "feat,loc")
    assert table.holding(_key(trace, "feat,loc")) == 1
    assert table.holding(_key(object(), "feat,loc")) is None  # another run's trace
    assert table.holding(_key(trace, "feat,loc", min_score=0.5)) is None  # beyond the slot's score bands
    assert table.holding(None) is None


def test_the_next_result_goes_to_an_empty_slot_then_a_stale_one_then_one_no_checkbox_reaches():
    table = SlotTable(3)
    table.keys[0] = _key(object(), "feat,loc,query")
    assert table.choose(_key(object(), "feat,loc"), near={"feat,loc"}, keep=0) == 1  # empty first
    table.keys[1] = _key(object(), "feat,loc", frame=0)
    table.keys[2] = _key(object(), "feat,loc,depth,query", frame=7)  # another frame: stale
    assert table.choose(_key(object(), "feat,loc,depth,query"), near={"feat,loc", "feat,loc,depth,query"}, keep=0) == 2
    table.keys[2] = _key(object(), "none", frame=0)  # same state, but vanilla is far from all priors
    assert table.choose(_key(object(), "feat,loc,depth,query"), near={"feat,loc", "feat,loc,depth,query"}, keep=0) == 2
    table.keys[2] = _key(object(), "feat,loc,depth,query", frame=0)  # every other slot holds a near one
    assert table.choose(_key(object(), "feat"), near={"feat,loc", "feat,loc,depth,query"}, keep=0) is None


def test_view_images_are_kept_per_block_for_the_drawing_a_slot_holds_the_least_used_going_first():
    images = SlotImages(blocks=2)
    trace = object()
    key = _key(trace, "feat,loc")
    images.put(1, key, 5, "block 6")
    assert images.get(1, _key(trace, "feat,loc"), 5) == "block 6"  # an equal key finds them
    assert images.get(1, key, 4) is None and images.get(0, key, 5) is None and images.get(1, None, 5) is None
    assert images.get(1, _key(trace, "feat,loc", min_score=0.5), 5) is None  # drawn at another threshold
    images.put(1, key, 4, "block 5")
    assert images.get(1, key, 5) == "block 6"  # used: block 5 is now the least recently used
    images.put(1, key, 3, "block 4")
    assert images.get(1, key, 4) is None and images.get(1, key, 5) == "block 6" and images.get(1, key, 3) == "block 4"
    images.put(1, _key(object(), "feat,loc"), 5, "another result")  # the slot holds another drawing now
    assert images.get(1, key, 5) is None and images.get(1, key, 3) is None


def test_checking_for_view_images_leaves_their_order_of_use_alone():
    images = SlotImages(blocks=2)
    key = _key(object(), "feat,loc")
    images.put(1, key, 4, "block 5")
    images.put(1, key, 5, "block 6")
    assert images.holds(1, key, 4) and not images.holds(1, key, 3) and not images.holds(0, key, 4)
    assert not images.holds(1, None, 4) and not images.holds(1, _key(object(), "feat,loc"), 4)
    images.put(1, key, 3, "block 4")  # block 5 was only checked for: still the least recently used
    assert images.get(1, key, 4) is None and images.get(1, key, 5) == "block 6"


def test_a_threshold_the_score_bands_show_reaches_the_slot_unless_the_query_paths_follow_it():
    table = SlotTable(3)
    trace = object()
    table.keys[2] = _key(trace, "feat,loc", min_score=0.3)
    for threshold in (0.2, 0.25, 0.3, 0.35, 0.4):  # two steps (0.05) either side
        assert table.holding(_key(trace, "feat,loc", min_score=threshold)) == 2, threshold
    for threshold in (0.15, 0.45, 0.33):  # beyond the bands, or between two steps
        assert table.holding(_key(trace, "feat,loc", min_score=threshold)) is None, threshold
    table.keys[2] = _key(trace, "feat,loc", min_score=0.3, paths=True)
    assert table.holding(_key(trace, "feat,loc", min_score=0.3, paths=True)) == 2
    assert table.holding(_key(trace, "feat,loc", min_score=0.35, paths=True)) is None
    # A slot drawn at the threshold itself comes first.
    table.keys[0] = _key(trace, "feat,loc", min_score=0.35)
    table.keys[1] = _key(trace, "feat,loc", min_score=0.4)
    assert table.holding(_key(trace, "feat,loc", min_score=0.4)) == 1
    # A staged neighbour drawn at the threshold before stays a sibling, not a stale slot.
    table.keys = [_key(object(), "feat,loc,query"), _key(object(), "feat", min_score=0.3), None]
    table.keys[2] = _key(object(), "none", frame=3)
    assert table.choose(_key(object(), "feat,loc", min_score=0.35), near={"feat", "feat,loc"}, keep=0) == 2


def test_view_images_are_kept_per_threshold_beside_each_other_for_the_same_drawing():
    images = SlotImages(blocks=3)
    trace = object()
    at = {t: _key(trace, "feat,loc", min_score=t) for t in (0.3, 0.35, 0.75)}
    for t, key in at.items():
        images.put(0, key, 5, f"block 6 at {t}")
    assert [images.get(0, key, 5) for key in at.values()] == ["block 6 at 0.3", "block 6 at 0.35", "block 6 at 0.75"]
    assert images.get(0, _key(trace, "feat,loc", min_score=0.4), 5) is None
    images.put(0, _key(object(), "feat,loc", min_score=0.35), 5, "another result")
    assert images.get(0, at[0.3], 5) is None and images.get(0, at[0.35], 5) is None
