"""Names are never paths, in every writer: a log, camera or scene name from an input (``.``, ``..``,
``../../x``, ``/etc/x``, empty, NUL, newlines, leading dots, 255+ characters, any Unicode) only
ever becomes a file name through ``model.naming.safe_name``. Each writer is driven with hostile
names; nothing may appear or change outside ``--out``, nothing already in ``--out`` is touched,
and each run ends in exit 0 (with outputs inside ``--out``) or exit 2 with one line."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from inspector.export.formats import FORMATS, INDEX
from model.data.log import read_log
from tests.conftest import run_cli as run
from tests.conftest import write_tiny_log
from tests.support import tree_snapshot, write_mini_nuscenes

#: The names the issue lists, and a few that have broken other tools.
HOSTILE = [
    ".", "..", "../../x", "/etc/x", "a/b", "x" * 300, "nul\x00name", "new\nline", ".hidden", "...", "-rf",
    "~", "C:\\x", "con", " ", "<b>x</b>", "ščř 名字", "\u202eevil", "tab\tname", "a" * 121 + "/../..",
]  # fmt: skip
NAMES = st.one_of(st.sampled_from(HOSTILE), st.text(min_size=1, max_size=300))
EXPORTS = tuple(f.name for f in FORMATS.values() if f.reads != INDEX)  # every format of the logs


def rename_log(log: Path, name: str, cameras: dict[str, str]) -> None:
    """Give the log in ``log`` the manifest name ``name`` and rename its cameras (old -> new) in
    the rig and in every frame's per-camera tables (the files stay where they are)."""
    manifest = log / "manifest.json"
    doc = json.loads(manifest.read_text())
    doc["name"] = name
    for cam in doc["rig"]["cameras"]:
        cam["name"] = cameras.get(cam["name"], cam["name"])
    for frame in doc["frames"]:
        for key in ("images", "depth", "instances", "boxes_2d"):
            if key in frame:
                frame[key] = {cameras.get(k, k): v for k, v in frame[key].items()}
    manifest.write_text(json.dumps(doc))


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    return write_tiny_log(tmp_path_factory.mktemp("pristine") / "tiny", frames=1, dense=False)


def check_export(root: Path, pristine: Path, fmt: str, name: str, camera: str) -> None:
    """One export of a log named ``name`` whose front camera is named ``camera``, into ``root/out``
    that already holds a file of the user's; the whole of ``root`` outside ``out`` is watched."""
    shutil.rmtree(root, ignore_errors=True)
    log = root / "logs" / "tiny"
    shutil.copytree(pristine, log)
    rename_log(log, name, {"CAM_FRONT": camera})
    out = root / "out"
    out.mkdir()
    keep = out / "keep.txt"
    keep.write_text("the user's")
    (root / "beside.txt").write_text("the user's too")
    before = tree_snapshot(root, skip=out)
    rc, errors, said = run(["export", str(log), "--format", fmt, "--variants", "--out", str(out)])
    if fmt == "nuscenes":  # a dataroot: a non-empty --out is refused without --force
        assert rc == 2 and len(errors) == 1 and "--force" in errors[0], errors
        keep.unlink()
        rc, errors, said = run(["export", str(log), "--format", fmt, "--variants", "--out", str(out)])
    assert rc in (0, 2), (rc, errors)
    assert rc == 0 or len(errors) == 1, errors
    assert tree_snapshot(root, skip=out) == before  # nothing outside --out appeared, changed or went
    if fmt != "nuscenes":
        assert keep.read_text() == "the user's"
    if rc == 0:
        for line in said.splitlines():
            if line.startswith("wrote "):
                written = Path(line[len("wrote ") :].split(" (")[0])
                assert out == written or out in written.parents, line
        for path in out.rglob("*"):  # every name written is a plain one
            assert path.name.isascii() and path.name.isprintable() and not path.name.startswith(".."), path


@pytest.mark.parametrize("fmt", EXPORTS)
@pytest.mark.parametrize("name", HOSTILE[:10])
def test_every_export_keeps_a_hostile_log_name_inside_out(tmp_path, pristine, fmt, name):
    check_export(tmp_path, pristine, fmt, name, name if name else "CAM_FRONT")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fmt=st.sampled_from(EXPORTS), name=NAMES, camera=NAMES)
def test_any_log_and_camera_name_stays_inside_out_in_any_export(tmp_path_factory, pristine, fmt, name, camera):
    check_export(tmp_path_factory.mktemp("hx"), pristine, fmt, name, camera)


def _prefixed(record: dict, prefix: str) -> dict:
    """A table record with every token it holds or names prefixed (a copy of a scene)."""

    def token_field(key: str) -> bool:
        return key in ("token", "prev", "next") or key.endswith("_token") and key != "visibility_token"

    return {k: f"{prefix}{v}" if token_field(k) and isinstance(v, str) and v else v for k, v in record.items()}


def write_scenes(nus: Path, scene_names: list[str]) -> None:
    """The mini dataset with one copy of its scene per name (all tokens of copy k prefixed)."""
    write_mini_nuscenes(nus)
    folder = nus / "v1.0-test"
    for table in folder.glob("*.json"):
        rows = json.loads(table.read_text())
        copies = [_prefixed(r, f"{k}:" if k else "") for k in range(len(scene_names)) for r in rows]
        if table.name == "scene.json":
            for row, name in zip(copies, scene_names):
                row["name"] = name
        table.write_text(json.dumps(copies))


def check_import(root: Path, scene_names: list[str]) -> None:
    """An import of a dataset whose scenes are named ``scene_names`` into a non-empty ``--out``
    (``--force``): the user's file there stays, nothing outside ``--out`` changes, and every log
    lands in a folder of its own directly under ``--out``, or the import fails in one line."""
    shutil.rmtree(root, ignore_errors=True)
    nus = root / "nus"
    write_scenes(nus, scene_names)
    out = root / "out"
    out.mkdir()
    (out / "keep.txt").write_text("the user's")
    before = tree_snapshot(root, skip=out)
    rc, errors, said = run(["import", "nuscenes", str(nus), "--version", "v1.0-test", "--out", str(out), "--force"])
    assert rc in (0, 2) and (rc == 0 or len(errors) == 1), (rc, errors)
    assert tree_snapshot(root, skip=out) == before
    assert (out / "keep.txt").read_text() == "the user's"
    logs = [p for p in out.iterdir() if p.name != "keep.txt"]
    if rc == 2:
        assert not logs, logs  # all or nothing
        return
    assert len(logs) == len(scene_names)
    for log in logs:
        assert log.parent == out and not log.name.startswith(".") and log.name.isascii()
        assert read_log(log).name in scene_names  # the name stays data in the manifest


@pytest.mark.parametrize("name", HOSTILE)
def test_the_nuscenes_import_keeps_a_hostile_scene_name_inside_out(tmp_path, name):
    check_import(tmp_path, [name])


@pytest.mark.parametrize("names", [[".", ".."], ["a/b", "a_b"], ["x" * 300, "x" * 301], ["same", "same"]])
def test_two_scenes_that_would_share_a_folder_are_refused_and_nothing_is_written(tmp_path, names):
    check_import(tmp_path, names)
    assert not (tmp_path / "out" / "log").exists()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(names=st.lists(NAMES, min_size=1, max_size=3))
def test_any_scene_names_import_inside_out_or_fail_in_one_line(tmp_path_factory, names):
    check_import(tmp_path_factory.mktemp("hi"), names)


def test_an_import_into_a_non_empty_out_needs_force(tmp_path):
    write_mini_nuscenes(tmp_path / "nus")
    out = tmp_path / "out"
    argv = ["import", "nuscenes", str(tmp_path / "nus"), "--version", "v1.0-test", "--out", str(out)]
    assert run(argv)[0] == 0
    log = out / "scene-0001" / "manifest.json"
    stamp = log.stat().st_mtime_ns
    rc, errors, _ = run(argv)
    assert rc == 2 and len(errors) == 1 and "--force" in errors[0] and log.stat().st_mtime_ns == stamp
    assert run([*argv, "--force"])[0] == 0 and read_log(out / "scene-0001").name == "scene-0001"


def test_eval_never_replaces_an_output_file_without_force(tmp_path, pristine):
    from tests.support import truth_as_results

    results = tmp_path / "results.json"
    results.write_text(json.dumps(truth_as_results(read_log(pristine))))
    figures = tmp_path / "figures.json"
    figures.write_text("the user's")
    argv = ["eval", "--results", str(results), "--logs", str(pristine), "--json", str(figures)]
    rc, errors, _ = run(argv)
    assert rc == 2 and len(errors) == 1 and "--force" in errors[0] and figures.read_text() == "the user's"
    rc, errors, _ = run([*argv, "--results-out", str(figures), "--force"])
    assert rc == 2 and "also" in errors[0]  # two outputs on one path
    assert run([*argv, "--force"])[0] == 0 and "ap_bev_iou_0.1" in json.loads(figures.read_text())


@pytest.mark.parametrize("name", HOSTILE[:10])
def test_the_failure_index_keeps_hostile_log_and_run_names_inside_out(tmp_path, pristine, name):
    from model.failure_index import FailureIndex
    from tests.support import truth_as_results

    log = tmp_path / "logs" / "tiny"
    shutil.copytree(pristine, log)
    rename_log(log, name, {})
    results = tmp_path / "r.json"
    results.write_text(json.dumps(truth_as_results(read_log(log))))
    out = tmp_path / "out"
    before = tree_snapshot(tmp_path, skip=out)
    run_name = name.replace("=", "_") or "x"  # NAME=FILE splits at the first '='
    rc, errors, _ = run(["mine", "--logs", str(log), "--results", f"{run_name}={results}", "--out", str(out)])
    assert rc == 0, errors
    assert tree_snapshot(tmp_path, skip=out) == before
    for path in out.rglob("*"):
        assert out in path.parents and path.name.isascii() and not path.name.startswith(".."), path
    index = FailureIndex.open(out, [read_log(log)])
    assert {r["log"] for r in index.query("SELECT DISTINCT log FROM objects")} == {name}  # names stay data
