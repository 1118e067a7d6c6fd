"""The command line's conventions: one syntax for list flags, the variants table in its help, one
owner of the shipped folder."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from inspector.cli import build_parser
from inspector.commands.list_flags import variants_of
from model.detector.variants import DECODER_VARIANTS
from model.detector.zoo import SHIPPED
from model.errors import UserError
from tests.conftest import run_cli

REPO = Path(__file__).resolve().parents[1]


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices


def _action(command: str, dest: str) -> argparse.Action:
    return next(a for a in _subcommands()[command]._actions if a.dest == dest)


@pytest.mark.parametrize(
    "argv",
    [
        ["export", "LOG", "--format", "rrd", "--out", "OUT"],
        ["mine", "LOG", "--out", "OUT"],
        ["diagnose"],
    ],
)
def test_variants_are_names_separated_by_spaces_in_every_command(argv):
    parser = build_parser()
    assert parser.parse_args(argv).variants == ["all"]  # the default
    assert parser.parse_args([*argv, "--variants", "none", "feat,loc,query"]).variants == ["none", "feat,loc,query"]


def test_variants_alone_means_no_decoder_where_a_command_has_a_use_for_it():
    parser = build_parser()
    assert parser.parse_args(["export", "LOG", "--format", "rrd", "--out", "O", "--variants"]).variants == []
    assert parser.parse_args(["mine", "LOG", "--out", "O", "--variants"]).variants == []
    with pytest.raises(SystemExit):  # nothing to diagnose
        parser.parse_args(["diagnose", "--variants"])


def test_variants_of_spells_each_name_as_the_table_does_among_those_found():
    found = ["none", "feat,loc", "feat,loc,query", "single-camera"]
    assert variants_of(["all"], found) == found
    assert variants_of([], found) == []
    assert variants_of(["loc,feat", "none", "feat,loc"], found) == ["feat,loc", "none"]
    assert variants_of(["single-camera"], found) == ["single-camera"]  # a baseline, named by no priors


@pytest.mark.parametrize(
    "names, message",
    [
        (["none;feat,loc"], "names are separated by spaces"),
        ([""], "names are separated by spaces"),
        (["all", "none"], "'all' stands alone"),
        (["feat,dpeth"], "--variants: expected none or a comma list"),
        (["feat"], "--variants: no checkpoint for feat; available: none, feat,loc"),
    ],
)
def test_a_bad_variant_is_named_in_one_line(names, message):
    with pytest.raises(UserError, match=message):
        variants_of(names, ["none", "feat,loc"])


def test_the_old_semicolon_list_is_one_line_in_every_command(tiny_log, tmp_path):
    old = ["--variants", "none;feat,loc"]
    for argv in (
        ["export", str(tiny_log), "--format", "rrd", "--out", str(tmp_path / "out"), "--checkpoints", str(tmp_path)],
        ["mine", str(tiny_log), "--checkpoints", str(tmp_path), "--out", str(tmp_path / "index")],
        ["diagnose", "--checkpoints", str(tmp_path), "--out", str(tmp_path / "diagnosis.md")],
    ):
        rc, errors, _ = run_cli([*argv, *old])
        said = "--variants: names are separated by spaces (--variants none feat,loc); got 'none;feat,loc'"
        assert rc == 2 and errors == [f"priorlens: error: {said}"], (argv, errors)


def test_the_priors_help_lists_every_decoder_variant_of_the_table():
    help_text = _action("train", "priors").help
    assert help_text.split("one of ")[1].split(" (")[0].split(", ") == list(DECODER_VARIANTS)
    assert "feat,loc,depth,query" in DECODER_VARIANTS


def test_every_checkpoint_default_is_the_shipped_folder():
    defaults = {
        (name, a.dest): a.default
        for name, sub in _subcommands().items()
        for a in sub._actions
        if a.dest in ("checkpoints", "backbone") and a.default is not None
    }
    assert defaults and set(defaults.values()) <= {str(SHIPPED), str(SHIPPED / "backbone")}, defaults
    typed = [
        str(path.relative_to(REPO))
        for folder in ("inspector", "model", "bench", "scripts")
        for path in (REPO / folder).rglob("*.py")
        if str(SHIPPED) in path.read_text()
    ]
    assert typed == ["model/detector/zoo.py"]  # its one owner
