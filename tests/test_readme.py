"""README.md says what is so: its command lines run, its usage lines name real subcommands and
flags, and the figures of its Results section are those of docs/results.md.

Every command line of the README's code blocks is in :data:`COMMANDS`: run here, in a folder of
its own where the sample logs, the README's ``/data/nuscenes`` and the files the commands read are
made (so what they write lands in ``tmp_path``); or, where it serves the browser or takes minutes,
parsed by priorlens' own parser, with the reason; or, for ``make`` targets, skipped, with the
reason. A new command line fails the test until it has its row. A usage line (one with
placeholders: ``LOG``, ``DIR...``, ``[--flag]``, ``a|b``) needs no row: its subcommand and flags
are checked against the parser.
"""

from __future__ import annotations

import argparse
import glob
import json
import re
import shlex
import shutil
from dataclasses import dataclass
from pathlib import Path

from inspector.cli import build_parser
from model.data.log import read_log
from tests.conftest import run_cli
from tests.support import DEMO, INFO, REPO, truth_as_results, write_mini_nuscenes

README = REPO / "README.md"
RESULTS = REPO / "docs" / "results.md"

RUN, PARSE, SKIP = "run", "parse", "skip"


@dataclass(frozen=True)
class Row:
    """What the suite does with one README command line, and why it does no more."""

    action: str
    why: str = ""
    needs_keyframe: bool = False  # reads the real nuScenes keyframe: parsed only where it is missing


SERVES = "serves the inspector until it is stopped"
#: Every command line of README.md's code blocks, as the README writes it (continuations joined,
#: comments dropped), in the README's order; a run may read what a command above it wrote.
COMMANDS = {
    "make demo": Row(SKIP, SERVES),
    "make test": Row(SKIP, "is the whole suite, this test included"),
    "priorlens import nuscenes /data/nuscenes --version v1.0-mini --scenes scene-0061 --out logs/nuscenes": Row(RUN),
    "priorlens inspect logs/nuscenes --no-model": Row(PARSE, SERVES),
    "priorlens import mmdet3d /data/nuscenes/nuscenes_infos_val.pkl --data-root /data/nuscenes --out logs/val": Row(
        RUN, needs_keyframe=True
    ),
    "priorlens info logs/val/*": Row(RUN, needs_keyframe=True),
    "priorlens export sample_logs/test-000000 --format nuscenes --out build/nuscenes": Row(RUN),
    "make check-nuscenes": Row(SKIP, "installs the nuScenes devkit in a second environment, from the network"),
    "priorlens eval --results bevformer.json --logs logs/nuscenes": Row(RUN),
    "priorlens inspect logs/nuscenes --results bevformer=bevformer.json petr=petr.json": Row(PARSE, SERVES),
    "priorlens eval --checkpoint sample_logs/checkpoints/detector-feat-loc-query --logs sample_logs/test-000001 "
    "--dump-traces build/traces.safetensors": Row(
        PARSE,
        "runs the backbone over 30 frames, over a minute on 2 cores; tests/test_trace_file.py runs this eval "
        "--dump-traces of this log",
    ),
    "priorlens inspect sample_logs/test-000001 --traces mine=build/traces.safetensors": Row(PARSE, SERVES),
}
#: The README's paths of data that is not here, and where the test makes it (relative to the run's folder).
README_PATHS = {"/data/nuscenes": "data/nuscenes"}
#: Files the commands read that the test makes just before the first command that names them
#: (after the commands above it ran): any detector's results file, here the imported scene's
#: ground truth with score 1.
MADE_ON_FIRST_USE = {
    "bevformer.json": lambda: json.dumps(truth_as_results(read_log(next(Path("logs/nuscenes").iterdir())))),
}
#: A usage line has placeholders: upper-case names, optional parts, alternatives, repetition.
PLACEHOLDER = re.compile(r"\[|\||\.\.\.|\b[A-Z][A-Z_]+\b")


def command_lines(text: str) -> list[str]:
    """Every command line of the shell code blocks of a markdown ``text``: continuation lines
    joined, comments dropped, ``;`` splitting a line in two, white space collapsed."""
    lines = []
    for block in re.findall(r"^```(?:sh|bash|shell)?\n(.*?)^```", text, re.M | re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = re.sub(r"(^|\s)#.*$", "", line)
            lines += [" ".join(part.split()) for part in line.split(";") if part.strip()]
    return lines


def is_usage(line: str) -> bool:
    return line.startswith("priorlens ") and bool(PLACEHOLDER.search(line))


def make_workspace(root: Path) -> None:
    """The sample logs (a link to the repository's), and at ``data/nuscenes`` a dataroot of one
    hand-made scene named as the README names it, with the real keyframe's info file and files
    beside it where ../shared/data has them."""
    (root / "sample_logs").symlink_to(REPO / "sample_logs")
    dataroot = root / README_PATHS["/data/nuscenes"]
    write_mini_nuscenes(dataroot, version="v1.0-mini")
    scenes = dataroot / "v1.0-mini" / "scene.json"
    scenes.write_text(json.dumps([{**s, "name": "scene-0061"} for s in json.loads(scenes.read_text())]))
    if INFO.is_file():
        for f in DEMO.iterdir():
            if f.suffix in (".jpg", ".bin"):
                shutil.copy(f, dataroot / f.name)
        shutil.copy(INFO, dataroot / "nuscenes_infos_val.pkl")


def argv_of(line: str) -> list[str]:
    """The arguments of ``priorlens ...`` as a shell gives them, with the README's data paths
    moved to where the test made them."""
    words = shlex.split(line)
    assert words[0] == "priorlens", line
    out = []
    for word in words[1:]:
        for readme, here in README_PATHS.items():
            if word == readme or word.startswith(readme + "/"):
                word = here + word[len(readme) :]
        if "*" in word:  # as the shell expands it
            out += sorted(glob.glob(word)) or [word]
        else:
            out.append(word)
    return out


def parse_error(argv: list[str]) -> str | None:
    """What priorlens' parser says of ``argv``, or None when it takes it."""
    try:
        build_parser().parse_args(argv)
    except SystemExit as e:
        return f"the parser exits with {e.code}"
    return None


def test_every_readme_command_line_runs_or_is_classified(tmp_path, monkeypatch, capsys):
    lines = [line for line in command_lines(README.read_text()) if not is_usage(line)]
    assert not [line for line in lines if line not in COMMANDS], (
        "README.md command lines this test does not know; give each a row in COMMANDS",
        [line for line in lines if line not in COMMANDS],
    )
    assert not [c for c in COMMANDS if c not in lines], ("rows of commands README.md no longer has", COMMANDS)
    make_workspace(tmp_path)
    monkeypatch.chdir(tmp_path)
    failed = []
    for line in lines:
        row = COMMANDS[line]
        if row.action == SKIP:
            assert line.startswith("make ") and row.why, line
            continue
        argv = argv_of(line)
        error = parse_error(argv)
        if error:
            failed.append((line, error, capsys.readouterr().err))
            continue
        if row.action == PARSE or (row.needs_keyframe and not INFO.is_file()):
            assert row.why or row.needs_keyframe, line
            shipped = [w for w in argv if w.startswith("sample_logs/") and not glob.glob(w + "*")]
            if shipped:
                failed.append((line, f"no such shipped file: {shipped}"))
            continue
        for name, make in MADE_ON_FIRST_USE.items():
            if any(w == name or w.endswith("=" + name) for w in argv) and not Path(name).exists():
                Path(name).write_text(make())
        rc, errors, _ = run_cli(argv)
        if rc != 0 or errors:
            failed.append((line, f"exit status {rc}", errors))
    assert not failed, failed


def subparser(parser: argparse.ArgumentParser, words: list[str]) -> tuple[argparse.ArgumentParser, int]:
    """The parser of the subcommand ``words`` start with, and how many words name it."""
    depth = 0
    for word in words:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or word not in subs[0].choices:
            break
        parser, depth = subs[0].choices[word], depth + 1
    return parser, depth


def test_readme_usage_lines_name_real_subcommands_and_flags():
    usage = [line for line in command_lines(README.read_text()) if is_usage(line)]
    assert len(usage) > 10, usage
    wrong = []
    for line in usage:
        words = line.split()[1:]
        parser, depth = subparser(build_parser(), words)
        if depth == 0:
            wrong.append((line, f"no subcommand {words[0]!r}"))
            continue
        flags = set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", line))
        unknown = sorted(flags - set(parser._option_string_actions))
        if unknown:
            wrong.append((line, f"{' '.join(words[:depth])} has no {', '.join(unknown)}"))
    assert not wrong, wrong


#: A figure as the docs write one: a decimal (0.700, +42.5), a percentage or milliseconds.
FIGURE = re.compile(r"(?<![\w.])(\d+\.\d+|\d+(?:\.\d+)? ?%|\d+(?:\.\d+)? ?ms\b)")


def figures(text: str) -> list[str]:
    return [f.replace(" ", "") for f in FIGURE.findall(text)]


def readme_results() -> str:
    """The README's Results section: its heading to the next one."""
    text = README.read_text()
    found = re.search(r"^## Results\n(.*?)(?=^## )", text, re.M | re.S)
    assert found, "README.md has no '## Results' section"
    return found.group(1)


def test_every_figure_of_the_readme_results_is_in_docs_results():
    quoted = figures(readme_results())
    assert len(quoted) >= 10, quoted
    known = set(figures(RESULTS.read_text()))
    missing = [f for f in quoted if f not in known]
    assert not missing, f"README.md's Results quote figures that docs/results.md does not have: {missing}"
