"""Helpers more than one test module uses: hostile-input strategies and mutators, hand-made
nuScenes datasets, results and trace files, the real keyframe's paths, a stand-in backbone and a
tiny decoder, and the shipped samples. Test modules import them from here (or from
tests.conftest), never from one another."""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from model.data.nuscenes.results import sample_tokens
from model.data.nuscenes.tables import TABLES
from model.detector.decoder import DetectorConfig, PriorConfig
from model.detector.trace_file import FrameTrace, TraceHeader, write_traces
from model.detector.truth import seen_by_a_camera
from model.detector.zoo import SHIPPED  # noqa: F401 (the tests' shipped folder: its owner's)
from model.errors import UserError
from model.geometry import make_transform, quaternion_wxyz, rotation_z
from model.priors.interface import FEATURE_STRIDES
from tests.conftest import run_cli

#: The repository's root.
REPO = Path(__file__).resolve().parents[1]
#: One shipped sample log, relative to the repository's root (where the tests run; the shipped
#: checkpoints are ``SHIPPED``, imported above from their owner, ``model.detector.zoo``).
SAMPLE_LOG = "sample_logs/test-000001"
#: The real nuScenes keyframe in mmdetection3d's v1.x info format (in ../shared/data, not shipped).
DEMO = Path(__file__).resolve().parents[2] / "shared" / "data" / "nuscenes-demo"
INFO = DEMO / "n015-2018-07-24-11-22-45+0800.pkl"
#: Skips a test where the real keyframe is not there.
needs_demo = pytest.mark.skipif(not INFO.is_file(), reason="the real keyframe is not in ../shared/data")


# --- hostile input (property-based) --------------------------------------------------------------

#: ``make test`` runs 500 cases of every reader (issue: hostile input).
SETTINGS = settings(
    max_examples=500, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
)


def json_paths(obj, prefix=()):
    """Every (path, value) inside a JSON document."""
    yield prefix, obj
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from json_paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from json_paths(v, (*prefix, i))


BAD_VALUES = st.sampled_from(
    [
        None,
        "",
        "x",
        -1,
        0,
        1e308,
        -1e308,
        math.nan,
        math.inf,
        [],
        {},
        [1, 2],
        [[0.0] * 4] * 4,
        True,
        10**30,
        "../../etc",
    ]
)


def draw_place(data, doc, paths):
    """A place drawn among ``paths`` of ``doc``: (its parent container, its path)."""
    path = data.draw(st.sampled_from(paths))
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    return parent, path


#: JSON text that json.loads parses into something hostile or refuses with more than JSONDecodeError.
HOSTILE_JSON = st.one_of(
    st.sampled_from(["9" * 5000, "-" + "1" * 4400, "1" * 400, "1e999", '"\\ud800"', '"a\\u0000b"', '"\\udfff x"']),
    st.integers(20, 3000).map(lambda n: "[" * n + "]" * n),
    st.integers(20, 3000).map(lambda n: '{"a":' * n + "0" + "}" * n),
)


def nested_list(depth: int):
    """``0`` inside ``depth`` nested lists."""
    value = 0
    for _ in range(depth):
        value = [value]
    return value


#: Values a hostile file puts where a number, a string, a list or an object belongs: booleans,
#: numbers as text, nested or short lists, huge and tiny numbers, lone surrogates, line breaks,
#: long text, nesting past jsonio's limit.
HOSTILE_VALUES = st.one_of(
    BAD_VALUES,
    st.sampled_from([
        False, "0.9", "NaN", "Infinity", 2, -1e-9, 0.5, 10**400, 1e-300, [[1.0, 2.0, 3.0]], [1.0, [2.0], 3.0],
        [True, 0.0, 0.0], ["1", "2", "3"], [1e-300, 0.0, 0.0, 0.0], [None, None], "\ud800", {"\udc00": 1},
        "a\nb\u2028c", "x" * 5000, list(range(2000)),
    ]),
    st.integers(33, 60).map(nested_list),
)  # fmt: skip


def hostile_text(doc, data, keys: list[str]) -> str:
    """The JSON text of ``doc`` changed one to three times: a value replaced by a hostile one,
    deleted or duplicated (in a list), a hostile value added to an object under one of ``keys``,
    or hostile JSON text (:data:`HOSTILE_JSON`: 5,000-digit integers, nesting 3,000 deep) spliced
    in where a value was."""
    doc, splice = copy.deepcopy(doc), None
    for _ in range(data.draw(st.integers(1, 3))):
        action = data.draw(st.sampled_from(["replace", "delete", "duplicate", "add", "splice"]))
        if action == "add":
            target = data.draw(st.sampled_from([v for _, v in json_paths(doc) if isinstance(v, dict)] or [{}]))
            target[data.draw(st.sampled_from(keys))] = copy.deepcopy(data.draw(HOSTILE_VALUES))
            continue
        places = [p for p, _ in json_paths(doc) if p]
        if not places:
            break
        parent, path = draw_place(data, doc, places)
        if action == "delete":
            del parent[path[-1]]
        elif action == "duplicate" and isinstance(parent, list):
            parent.append(copy.deepcopy(parent[path[-1]]))
        elif action == "splice":
            parent[path[-1]], splice = "@@HOSTILE@@", data.draw(HOSTILE_JSON)
        else:
            parent[path[-1]] = copy.deepcopy(data.draw(HOSTILE_VALUES))
    text = json.dumps(doc)
    return text if splice is None else text.replace('"@@HOSTILE@@"', splice)


def damaged(raw: bytes, data, focus: int | None = None) -> bytes:
    """``raw`` cut short, or with one to eight bytes flipped (half of them in the first ``focus``
    bytes, where a header is, when given)."""
    if data.draw(st.booleans()):
        return raw[: data.draw(st.integers(0, len(raw) - 1))]
    out = bytearray(raw)
    for _ in range(data.draw(st.integers(1, 8))):
        top = len(raw) if focus is None or data.draw(st.booleans()) else min(focus, len(raw))
        out[data.draw(st.integers(0, top - 1))] ^= data.draw(st.integers(1, 255))
    return bytes(out)


def assert_one_line(error: UserError, path) -> None:
    """``error``'s message is one line, and it begins with the name of the file ``path``."""
    message = str(error)
    assert message.startswith(str(path)) and len(message.splitlines()) == 1 and "\n" not in message, message


def mutate_json(doc, data, most: int) -> None:
    """Delete or replace (with a hostile value) one to ``most`` places of the JSON ``doc``."""
    for _ in range(data.draw(st.integers(1, most))):
        paths = [p for p, _ in json_paths(doc) if p]
        if not paths:
            return
        parent, path = draw_place(data, doc, paths)
        try:
            if data.draw(st.booleans()):
                del parent[path[-1]]
            else:
                parent[path[-1]] = copy.deepcopy(data.draw(BAD_VALUES))
        except (KeyError, IndexError, TypeError):
            continue  # an earlier mutation removed this place


# --- hand-made inputs ---------------------------------------------------------------------------


def truth_as_results(log, seen_only=True) -> dict:
    """The log's ground truth as a results file (global frame, size w, l, h), score 1."""
    out = {}
    for frame, token in zip(log.frames, sample_tokens(log)):
        keep = seen_by_a_camera(frame) if seen_only else np.ones(len(frame.boxes), bool)
        boxes = []
        for b, c in zip(frame.boxes[keep], frame.classes[keep]):
            T = frame.T_world_ego @ make_transform(rotation_z(b[6]), b[:3])
            boxes.append({
                "sample_token": token, "translation": T[:3, 3].tolist(), "size": [b[4], b[3], b[5]],
                "rotation": quaternion_wxyz(T[:3, :3]).tolist(), "velocity": [0.0, 0.0],
                "detection_name": "truck" if c == 0 else "pedestrian", "detection_score": 1.0, "attribute_name": "",
            })  # fmt: skip
        out[token] = boxes
    return {"meta": {"use_camera": True}, "results": out}


R_FRONT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # camera axes in the ego frame
R_BACK = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
K_FRONT = [[40.0, 0.0, 31.5], [0.0, 40.0, 23.5], [0.0, 0.0, 1.0]]
K_BACK = [[50.0, 0.0, 39.5], [0.0, 50.0, 19.5], [0.0, 0.0, 1.0]]
EGO = [(100.0, 50.0), (100.0, 55.0)]  # global x, y of the ego at each sample; heading +y (yaw 90 deg)


def _rot(R) -> list:
    return [float(v) for v in quaternion_wxyz(np.asarray(R))]


def _global(x, y, z, yaw, sample):
    """A pose given in the ego frame of ``sample`` as nuScenes' global translation, rotation."""
    T = make_transform(rotation_z(np.pi / 2), np.array([*EGO[sample], 0.0])) @ make_transform(
        rotation_z(yaw), np.array([x, y, z])
    )
    return [float(v) for v in T[:3, 3]], _rot(T[:3, :3])


def write_mini_nuscenes(root, version="v1.0-test") -> dict:
    """One scene of two samples: CAM_FRONT (64x48), CAM_BACK (80x40), LIDAR_TOP; a car ahead, a
    pedestrian behind and a barrier (not one of our classes). Returns the image bytes by file."""
    t: dict[str, list] = {name: [] for name in TABLES}
    t["sensor"] = [
        {"token": "s-f", "channel": "CAM_FRONT", "modality": "camera"},
        {"token": "s-b", "channel": "CAM_BACK", "modality": "camera"},
        {"token": "s-l", "channel": "LIDAR_TOP", "modality": "lidar"},
    ]
    t["calibrated_sensor"] = [
        {"token": "c-f", "sensor_token": "s-f", "translation": [1.5, 0.0, 1.6], "rotation": _rot(R_FRONT),
         "camera_intrinsic": K_FRONT},
        {"token": "c-b", "sensor_token": "s-b", "translation": [-1.0, 0.0, 1.6], "rotation": _rot(R_BACK),
         "camera_intrinsic": K_BACK},
        {"token": "c-l", "sensor_token": "s-l", "translation": [0.9, 0.0, 1.8],
         "rotation": _rot(rotation_z(-np.pi / 2)), "camera_intrinsic": []},
    ]  # fmt: skip
    t["category"] = [
        {"token": "k-car", "name": "vehicle.car"},
        {"token": "k-ped", "name": "human.pedestrian.adult"},
        {"token": "k-bar", "name": "movable_object.barrier"},
    ]
    t["instance"] = [
        {"token": "i-car", "category_token": "k-car", "nbr_annotations": 2},
        {"token": "i-ped", "category_token": "k-ped", "nbr_annotations": 1},
        {"token": "i-bar", "category_token": "k-bar", "nbr_annotations": 1},
    ]
    t["visibility"] = [
        {"token": str(i), "level": lv} for i, lv in enumerate(["v0-40", "v40-60", "v60-80", "v80-100"], 1)
    ]
    t["log"] = [{"token": "log", "location": "test", "logfile": "", "vehicle": "", "date_captured": ""}]
    t["map"] = [{"token": "map", "log_tokens": ["log"], "category": "semantic_prior", "filename": "maps/m.png"}]
    t["scene"] = [{"token": "scene", "name": "scene-0001", "log_token": "log", "nbr_samples": 2,
                   "first_sample_token": "sa-0", "last_sample_token": "sa-1", "description": ""}]  # fmt: skip
    files = {}
    for k in range(2):
        t["sample"].append({"token": f"sa-{k}", "timestamp": 1_000_000 + 500_000 * k, "scene_token": "scene",
                            "prev": f"sa-{k - 1}" if k else "", "next": "sa-1" if k == 0 else ""})  # fmt: skip
        for sensor, size in (("f", (64, 48)), ("b", (80, 40)), ("l", (0, 0))):
            token = f"sd-{sensor}-{k}"
            # The cameras' own ego poses are 0.3 m off: the frame takes the lidar sweep's.
            offset = 0.0 if sensor == "l" else 0.3
            t["ego_pose"].append({"token": f"ep-{sensor}-{k}", "translation": [EGO[k][0] + offset, EGO[k][1], 0.0],
                                  "rotation": _rot(rotation_z(np.pi / 2)), "timestamp": 0})  # fmt: skip
            if sensor == "l":
                name = f"samples/LIDAR_TOP/{k}.pcd.bin"
                points = np.array([[0.0, 10.0, 0.0, 255.0, 0.0], [1.0, 0.0, -1.0, 51.0, 1.0]], np.float32)
                data = points.tobytes()
            else:
                name = f"samples/CAM_{'FRONT' if sensor == 'f' else 'BACK'}/{k}.jpg"
                data = cv2.imencode(".jpg", np.full((size[1], size[0], 3), 40 * k, np.uint8))[1].tobytes()
            path = root / name
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
            files[name] = data
            record = {"token": token, "sample_token": f"sa-{k}", "ego_pose_token": f"ep-{sensor}-{k}",
                      "calibrated_sensor_token": f"c-{sensor}", "filename": name, "width": size[0],
                      "height": size[1], "timestamp": 0, "is_key_frame": True, "prev": "", "next": ""}  # fmt: skip
            t["sample_data"].append(record)
    boxes = [("a-car-0", 0, "i-car", (10.0, 0.0, 0.8), [1.8, 4.5, 1.5], "4"),
             ("a-car-1", 1, "i-car", (7.0, 0.0, 0.8), [1.8, 4.5, 1.5], "4"),
             ("a-ped-0", 0, "i-ped", (-6.0, 1.0, 0.9), [0.6, 0.6, 1.7], "2"),
             ("a-bar-0", 0, "i-bar", (5.0, 3.0, 0.5), [0.5, 2.0, 1.0], "4")]  # fmt: skip
    for token, k, instance, xyz, size, vis in boxes:
        translation, rotation = _global(*xyz, 0.3, k)
        t["sample_annotation"].append({"token": token, "sample_token": f"sa-{k}", "instance_token": instance,
                                       "translation": translation, "size": size, "rotation": rotation,
                                       "num_lidar_pts": 12, "num_radar_pts": 0, "visibility_token": vis,
                                       "attribute_tokens": [], "prev": "", "next": ""})  # fmt: skip
    (root / version).mkdir(parents=True)
    for name, rows in t.items():
        (root / version / f"{name}.json").write_text(json.dumps(rows))
    return files


def write_tiny_trace(path: Path, log, layers: int = 2, queries: int = 3, **header) -> Path:
    """A trace file at ``path`` of random boxes and scores, ``layers`` x ``queries`` a frame, for
    every frame of ``log`` (``header``: fields of the :class:`TraceHeader` to set otherwise)."""
    rng = np.random.default_rng(0)
    traces = []
    for _ in log.frames:
        boxes = np.concatenate([rng.normal(0, 10, (layers, queries, 3)), np.full((layers, queries, 3), 2.0),
                                rng.uniform(-3, 3, (layers, queries, 1))], axis=-1)  # fmt: skip
        traces.append(FrameTrace(boxes[..., :3].copy(), boxes, rng.uniform(0, 1, (layers, queries, 2))))
    ids = [{"log": log.name, "frame": f.index} for f in log.frames]
    fields = {"classes": ["car", "pedestrian"], "cameras": list(log.rig.camera_names), "frames": ids} | header
    return write_traces(path, TraceHeader(**fields), traces)


def write_ray_trace(path: Path, log, moved=(0.0, 0.0, 0.0), **header) -> tuple[Path, list[FrameTrace]]:
    """A trace file at ``path`` of two layers of four queries on one ray of the log's first camera
    (its optical axis, 5 to 20 m), the second layer's references ``moved``, for every frame of
    ``log``; and the traces (``header``: fields of the :class:`TraceHeader` to set otherwise)."""
    cam = log.rig.cameras[0]
    centre, ahead = cam.T_ego_cam[:3, 3], cam.T_ego_cam[:3, 2]  # the optical axis in the ego frame
    traces = []
    for _ in log.frames:
        ref = np.stack([centre + d * ahead for d in (5.0, 10.0, 15.0, 20.0)])  # (4, 3)
        boxes = np.concatenate([ref, np.tile([4.0, 2.0, 1.5, 0.0], (4, 1))], axis=1)
        scores = np.array([[0.1, 0.0], [0.9, 0.0], [0.2, 0.0], [0.05, 0.0]])
        traces.append(
            FrameTrace(
                np.stack([ref, ref + moved]), np.stack([boxes, boxes]), np.stack([scores, scores]),
                origin_kind=np.ones(4, np.int64), origin_camera=np.zeros(4, np.int64),
                origin_source=np.zeros(4, np.int64), origin_step=np.arange(4),
            )
        )  # fmt: skip
    ids = [{"log": log.name, "frame": f.index} for f in log.frames]
    fields = {"classes": ["vehicle", "human"], "cameras": [cam.name], "frames": ids} | header
    return write_traces(path, TraceHeader(**fields), traces), traces


class PickledCall:
    """Pickles as a call of ``fn(*args)`` (what a hostile info file does)."""

    def __init__(self, fn, *args):
        self.fn, self.args = fn, args

    def __reduce__(self):
        return self.fn, self.args


def import_info(info: Path, root: Path, out: Path) -> tuple[int, list[str]]:
    """``priorlens import mmdet3d INFO --data-root ROOT --out OUT`` in this process: its exit
    status and its error lines."""
    rc, errors, _ = run_cli(["import", "mmdet3d", str(info), "--data-root", str(root), "--out", str(out)])
    return rc, errors


def tree_snapshot(root: Path, skip: Path | None = None) -> dict[str, str]:
    """Every entry under ``root`` (not following links), except ``skip`` and what lies under it:
    relative path -> kind and content hash."""
    out = {}
    for folder, dirs, files in os.walk(root):
        here = Path(folder)
        if skip is not None and (here == skip or skip in here.parents):
            dirs[:] = []
            continue
        for name in dirs + files:
            path = here / name
            if skip is not None and path == skip:
                continue
            if path.is_symlink():
                out[str(path.relative_to(root))] = "link " + os.readlink(path)
            elif path.is_file():
                out[str(path.relative_to(root))] = hashlib.sha256(path.read_bytes()).hexdigest()
            elif path.is_dir():
                out[str(path.relative_to(root))] = "folder"
    return out


# --- stand-in models and servers ----------------------------------------------------------------


def stand_in_features(images: torch.Tensor) -> list[torch.Tensor]:
    """Deterministic 'backbone' features: pooled images, 4 channels, at each feature stride."""
    x = torch.cat([images, images.mean(1, keepdim=True)], dim=1)
    return [F.avg_pool2d(x, s, ceil_mode=True) for s in FEATURE_STRIDES]


def tiny_detector_config(priors: str) -> DetectorConfig:
    """A small decoder on :func:`stand_in_features` (4 channels), no dropout: the training tests'."""
    return DetectorConfig(
        priors=PriorConfig.parse(priors), embed_dim=32, num_heads=4, num_layers=2, ffn_dim=64,
        num_queries=30, feature_channels=4, dropout=0.0, max_rays=10, lidar_queries=40,
    )  # fmt: skip


def server_client(server) -> SimpleNamespace:
    """The server's own scene and GUI in place of a browser tab's."""
    return SimpleNamespace(
        scene=server.scene, gui=server.gui, atomic=server.atomic, flush=server.flush,
        camera=SimpleNamespace(), client_id=-1,
    )  # fmt: skip


def callbacks_handled(handle):
    """A function giving how many of the user's changes of ``handle`` its update callbacks have
    finished handling. Whatever a callback sets off at once (the widgets it sets, whose callbacks
    viser runs before the setter returns) is done by then: a test that waits on this count asserts
    that something did not happen with no fixed wait."""
    callbacks = handle._impl.update_cb
    done = [0]

    def counted(callback):
        def run(event):
            try:
                return callback(event)
            finally:
                done[0] += 1

        return run

    callbacks[:] = [counted(c) for c in callbacks]
    return lambda: done[0] // len(callbacks)
