"""A hostile nuScenes dataroot: the import stays inside it, never hangs, never reads a device to the
end, and ends in exit 0 with logs that ``info`` accepts or in exit 2 with one line, writing
nothing (property-based, 500 cases in ``make test``, each case one or two attacks at once)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from model.data.log import read_log
from tests.conftest import run_cli
from tests.support import SETTINGS, tree_snapshot, write_mini_nuscenes

VERSION = "v1.0-test"
#: A case that takes longer than this hangs.
LIMIT_S = 30


def _table(root: Path, name: str) -> list:
    return json.loads((root / VERSION / f"{name}.json").read_text())


def _write(root: Path, name: str, rows) -> None:
    (root / VERSION / f"{name}.json").write_text(json.dumps(rows))


def _edit(root: Path, name: str, fn) -> None:
    """``fn(rows)`` on a table, unless an earlier attack left it no list of records to edit."""
    path = root / VERSION / f"{name}.json"
    if not _plain(path):
        return
    try:
        rows = _table(root, name)
        if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
            return
    except (ValueError, RecursionError):
        return
    fn(rows)
    _write(root, name, rows)


def _plain(path: Path) -> bool:
    """A regular file, not a link: what an attack may still read or write without blocking."""
    return path.is_file() and not path.is_symlink()


def _sample_file(root: Path, draw) -> Path:
    """One of the sample files (a fresh one, should an earlier attack have renamed its record)."""
    files = sorted(p for p in (root / "samples").rglob("*") if p.is_file() and not p.is_symlink())
    return files[draw(st.integers(0, len(files) - 1))] if files else root / "samples" / "gone.jpg"


def _replace_with_link(path: Path, target: str) -> None:
    path.unlink(missing_ok=True)
    path.symlink_to(target)


def _fifo(path: Path) -> None:
    path.unlink(missing_ok=True)
    os.mkfifo(path)


def _secret(root: Path) -> Path:
    """A file outside the dataroot that must never be read into a log."""
    secret = root.parent / "secret.bin"
    secret.write_bytes(b"\xff\xd8secret" * 40)
    return secret


def attack_filename(root, draw):
    secret = _secret(root)
    names = [str(secret), "../secret.bin", "samples/../../secret.bin", "/dev/zero", "", "samples/CAM_FRONT/",
             "samples//CAM_FRONT/0.jpg", "samples/./x", 3, None]  # fmt: skip
    value = draw(st.sampled_from(names))
    k = draw(st.integers(0, 5))
    _edit(root, "sample_data", lambda rows: rows[k % len(rows)].__setitem__("filename", value))  # a table cut short
    return True  # always refused


def attack_link(root, draw):
    target = draw(st.sampled_from(["/dev/zero", "/dev/urandom", "/etc/hostname", "secret", "loop", "dangling"]))
    path = _sample_file(root, draw)
    if target == "secret":
        target = str(_secret(root))
    elif target == "loop":
        target = path.name  # a link to itself
    elif target == "dangling":
        target = str(root / "nothing-here")
    _replace_with_link(path, target)
    return True  # always refused


def attack_special(root, draw):
    path = _sample_file(root, draw) if draw(st.booleans()) else root / VERSION / f"{draw(st.sampled_from(TABLES))}.json"
    if draw(st.booleans()):
        _fifo(path)
    else:
        _replace_with_link(path, draw(st.sampled_from(["/dev/zero", "/dev/urandom", "/dev/null"])))
    return True  # always refused


def attack_cycle(root, draw):
    def cycle(rows):
        rows[-1]["next"] = rows[draw(st.integers(0, len(rows) - 1))]["token"]

    _edit(root, "sample", cycle)
    return True  # always refused


def attack_duplicate_channel(root, draw):
    def twice(rows):
        k = draw(st.integers(0, len(rows) - 1))
        rows.append({**rows[k], "token": "sd-copy"})

    _edit(root, "sample_data", twice)
    return True  # always refused


def attack_duplicate_token(root, draw):
    name = draw(st.sampled_from(TABLES))
    _edit(root, name, lambda rows: rows.append(dict(rows[draw(st.integers(0, len(rows) - 1))])))
    return True  # always refused


def attack_dangling(root, draw):
    table, field = draw(st.sampled_from(REFERENCES))
    value = draw(st.sampled_from(["nope", "", None, 7, ["sa-0"], {"token": "sa-0"}]))
    _edit(root, table, lambda rows: rows[draw(st.integers(0, len(rows) - 1))].__setitem__(field, value))
    return not (field == "next" and value == "")  # the last sample's next may be empty


def attack_deep(root, draw):
    depth = draw(st.sampled_from([40, 2_000, 20_000]))
    text = "[" * depth + "]" * depth
    name = draw(st.sampled_from(TABLES))
    if not _plain(root / VERSION / f"{name}.json"):
        return False  # an earlier attack made it a FIFO or a link (writing one would block the test)
    (root / VERSION / f"{name}.json").write_text(
        text if draw(st.booleans()) else f'[{{"token": "x", "v": {text}}}]'
    )  # fmt: skip
    return True  # always refused


def attack_bytes(root, draw):
    path = root / VERSION / f"{draw(st.sampled_from(TABLES))}.json"
    if not _plain(path):
        return False
    data = path.read_bytes()
    cut = draw(st.integers(0, len(data)))
    tail = draw(st.sampled_from([b"", b"\xff\xfe", b"\x00", b'"\\ud800"', b"9" * 5000]))
    path.write_bytes(data[:cut] + tail)


def attack_scene(root, draw):
    def rename(rows):
        rows[0]["name"] = draw(st.one_of(st.sampled_from([".", "..", "", "a/b", "x" * 300, "\n", ".x"]), st.text()))
        if draw(st.booleans()):
            rows.append({**rows[0], "token": "scene-copy"})  # a second scene of the same name

    _edit(root, "scene", rename)


#: Number fields the import reads, and the records it reads them of (the cameras' own ego poses,
#: the lidar's intrinsics and the barrier's box are not read).
NUMBER_FIELDS = (
    ("ego_pose", "rotation", "ep-l"), ("ego_pose", "translation", "ep-l"), ("calibrated_sensor", "rotation", "c-"),
    ("calibrated_sensor", "camera_intrinsic", "c-f"), ("sample_annotation", "size", "a-car"),
    ("sample_annotation", "rotation", "a-ped"), ("sample", "timestamp", "sa-"), ("sample_data", "width", "sd-f"),
)  # fmt: skip
BAD_NUMBERS = [[1e-300, 0, 0, 0], [0, 0, 0, 0], ["1", 0, 0, 0], [True, 0, 0], [[1, 2, 3]], 1e400,
               [1e308, 1e308, 1e308], "NaN", -1, 2**70, [[1, 0, 0], [0, 1, 0]]]  # fmt: skip


def attack_numbers(root, draw):
    table, field, used = draw(st.sampled_from(NUMBER_FIELDS))
    value = draw(st.sampled_from(BAD_NUMBERS))

    def edit(rows):
        rows = [r for r in rows if str(r.get("token", "")).startswith(used)] or rows
        rows[draw(st.integers(0, len(rows) - 1))][field] = value

    _edit(root, table, edit)
    return True  # always refused


TABLES = ("category", "instance", "sensor", "calibrated_sensor", "ego_pose", "scene", "sample", "sample_data",
          "sample_annotation")  # fmt: skip
REFERENCES = (("calibrated_sensor", "sensor_token"), ("sample_data", "calibrated_sensor_token"),
              ("sample_data", "sample_token"), ("sample_data", "ego_pose_token"), ("sample", "scene_token"),
              ("sample_annotation", "sample_token"), ("sample_annotation", "instance_token"),
              ("instance", "category_token"), ("scene", "first_sample_token"), ("sample", "next"))  # fmt: skip
ATTACKS = (
    attack_filename, attack_link, attack_special, attack_cycle, attack_duplicate_channel, attack_duplicate_token,
    attack_dangling, attack_deep, attack_bytes, attack_scene, attack_numbers,
)  # fmt: skip


@contextlib.contextmanager
def deadline(seconds: int):
    """Fail the test (instead of hanging the suite) when the block runs past ``seconds``."""

    def expired(*_):
        raise AssertionError(f"the import ran past {seconds} s (a hang)")

    assert threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def import_hostile(top: Path, attacks: list) -> None:
    """The attacks, the import and its checks, all under one deadline (a hang anywhere fails)."""
    with deadline(LIMIT_S):
        _import_hostile(top, attacks)


def _import_hostile(top: Path, attacks: list) -> None:
    root = top / "nus"
    write_mini_nuscenes(root, VERSION)
    refused = False
    for attack, draw in attacks:
        refused |= bool(attack(root, draw))
    out = top / "out"
    before = tree_snapshot(top, skip=out)
    rc, lines, _ = run_cli(["import", "nuscenes", str(root), "--version", VERSION, "--out", str(out)])
    assert rc == 0 or (rc == 2 and len(lines) == 1), lines
    text = "\n".join(lines)
    assert "secret" not in text or "secret.bin" in text  # a file outside may be named, never read out
    assert tree_snapshot(top, skip=out) == before  # nothing outside --out written or changed
    logs = [p for p in out.iterdir()] if out.exists() else []
    if rc == 2:
        assert not logs, logs  # all or nothing
        return
    assert not refused, f"imported a dataroot that must be refused: {[a.__name__ for a, _ in attacks]}"
    secret = (top / "secret.bin").read_bytes() if (top / "secret.bin").exists() else None
    for log in logs:
        read_log(log).validate_files()  # what the import writes is a log that `info` accepts
        if secret:
            assert all(secret not in p.read_bytes() for p in log.rglob("*") if p.is_file())


@SETTINGS
@given(data=st.data())
def test_a_hostile_dataroot_imports_or_fails_in_one_line_and_stays_inside(tmp_path_factory, data):
    chosen = data.draw(st.lists(st.sampled_from(ATTACKS), min_size=1, max_size=2))
    import_hostile(tmp_path_factory.mktemp("nus"), [(a, data.draw) for a in chosen])


@pytest.mark.parametrize("attack", ATTACKS, ids=lambda a: a.__name__)
def test_each_attack_alone_is_refused_or_harmless(tmp_path, attack):
    """Every attack, with the simplest choice of each of its draws, once (readable failures)."""
    import_hostile(tmp_path, [(attack, _first)])


def _first(strategy):
    """The simplest value of ``strategy`` (hypothesis' own shrinking order)."""
    from hypothesis import find

    return find(strategy, lambda _: True)
