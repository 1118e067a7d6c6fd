"""The variants table: names, labels, slugs and which priors combine."""

from __future__ import annotations

import pytest

from model.detector.decoder import PriorConfig
from model.detector.variants import ALL_VARIANTS, PRIORS, TABLE, label, name_of, one_toggle_away, prior_names, slug


def test_every_variant_round_trips_through_its_priors_and_the_decoder_config():
    for name in ALL_VARIANTS:
        assert name_of(prior_names(name)) == name
        assert PriorConfig.parse(name).name == name
    assert name_of({"query", "feat", "loc"}) == "feat,loc,query"  # the table's order, not the caller's
    assert name_of(set()) == "none"


def test_labels_and_slugs_are_unique_and_unknown_names_keep_their_own():
    assert len({v.label for v in TABLE}) == len({v.slug for v in TABLE}) == len(TABLE)
    assert label("none") == "vanilla" and label("feat,loc") == "+feat +loc" and label("other") == "other"
    assert slug("feat,loc,query") == "feat-loc-query"
    assert [p.name for p in PRIORS] == ["feat", "loc", "depth", "query", "lidar"]


@pytest.mark.parametrize(
    "text, message",
    [
        ("feat,query", "query priors need loc"),
        ("loc,lidar", "pick one"),
        ("feat,depth", "depth places the location priors' points; it needs loc"),
        ("feat,dpeth", "expected none or a comma"),
    ],
)
def test_impossible_combinations_are_named(text, message):
    with pytest.raises(ValueError, match=message):
        prior_names(text)
    with pytest.raises(ValueError, match=message):
        PriorConfig.parse(text)


def test_one_toggle_away_lists_the_variants_a_single_checkbox_reaches():
    shipped = list(ALL_VARIANTS)
    assert one_toggle_away("feat,loc,query", shipped) == ["feat,loc"]  # feat or loc off would leave query alone
    assert one_toggle_away("feat", shipped) == ["none", "feat,loc", "feat,lidar"]
    assert one_toggle_away("feat,loc", shipped) == ["feat", "feat,loc,query"]
    assert one_toggle_away("feat", ["feat", "none"]) == ["none"]  # only what has a checkpoint


def _run_lines(name: str) -> list[list[str]]:
    from pathlib import Path

    text = (Path(__file__).parent.parent / "scripts" / name).read_text()
    return [line.split() for line in text.splitlines() if line.strip()]


def test_the_retrain_schedule_parses_and_ships_every_variant_from_its_sparing_stage():
    from inspector.cli import build_parser
    from model.detector.variants import ALL_VARIANTS, EXTENSIONS, OVERFIT
    from model.detector.zoo import run_folder

    parser = build_parser()
    stage1 = [parser.parse_args(["train", "--logs", "data/train", *line]) for line in _run_lines("decoder_runs.txt")]
    stage2 = [parser.parse_args(["train", "--logs", "data/train", *line]) for line in _run_lines("finetune_runs.txt")]
    first = {a.out: a for a in stage1}
    shipped = {a.out: a for a in stage2}
    # Every decoder the zoo ships (and the depth-guided extension) comes out of the sparing stage...
    for priors in (*ALL_VARIANTS, *(v.name for v in EXTENSIONS)):
        assert str(run_folder("runs", priors)) in shipped, priors
    for priors in OVERFIT:
        assert str(run_folder("runs", priors, overfit=True)) in first, priors
    # ...which starts from a stage-1 run of the same variant and configuration, trained plain.
    for a in stage2:
        assert a.spare_suppressed and a.epochs == 1
        source = first[a.init.removesuffix("/detector")]
        assert not source.spare_suppressed and not source.init
        same = ("priors", "depth_points", "max_rays", "max_logs", "max_frames")
        assert [getattr(source, k) for k in same] == [getattr(a, k) for k in same]
