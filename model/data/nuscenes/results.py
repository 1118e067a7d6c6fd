"""nuScenes results files in and out: the detection benchmark's predictions per sample token."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from model.classes import CLASS_NAMES
from model.data.nuscenes.tables import stable_token
from model.errors import UserError, shown, shown_name
from model.files import read_json
from model.geometry import (
    invert_transform,
    make_transform,
    quaternion_wxyz,
    rotation_from_wxyz,
    rotation_z,
    yaw_of_rotation,
)
from model.jsonio import numbers

#: The detection benchmark's class names and the class each becomes (the others are left out).
RESULT_CLASSES = {
    "car": "vehicle", "truck": "vehicle", "bus": "vehicle", "trailer": "vehicle", "construction_vehicle": "vehicle",
    "pedestrian": "human",
    "motorcycle": None, "bicycle": None, "traffic_cone": None, "barrier": None,
}  # fmt: skip
#: The benchmark's limit of boxes per sample.
MAX_RESULT_BOXES = 500
#: Most bytes a results file may hold: the benchmark's most, 500 boxes on each of nuScenes' 6,019
#: validation samples, is about 1.1 GB of JSON.
MAX_RESULTS_BYTES = 2 << 30
#: Bounds of a box's numbers (global frame, metres; sizes metres; m/s), far beyond any map or
#: object, so that nothing computed from them overflows.
MAX_POSITION, MAX_SIZE, MAX_SPEED = 1e7, 1000.0, 1e4
#: A rotation quaternion's norm must lie in this range (it is normalised before use).
QUATERNION_NORM = (1e-6, 1e6)


def sample_tokens(log) -> list[str]:
    """The nuScenes sample token of each frame of ``log``: the imported sample's, or for our own
    logs the token :func:`export_logs` gives it."""
    tokens = log.source.get("sample_tokens") if isinstance(log.source, dict) else None
    if isinstance(tokens, list) and len(tokens) == len(log.frames):
        return [str(t) for t in tokens]
    return [stable_token(log.name, "sample", f.index) for f in log.frames]


def frames_by_token(logs: list) -> dict:
    """Sample token -> ``(log, frame)`` for every frame of ``logs`` (:func:`sample_tokens`)."""
    return {token: (log, frame) for log in logs for frame, token in zip(log.frames, sample_tokens(log))}


def read_results(path: str | Path, logs: list) -> dict[tuple[str, int], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """A nuScenes results file's boxes for the frames of ``logs``, in each frame's ego frame:
    ``(str(frame.log_dir), frame index) -> (boxes [N, 7], scores [N], class ids [N])``; frames the file
    has no entry for get none. One-line errors name the file and the field."""
    from model.classes import CLASS_IDS

    path = Path(path)
    doc = read_json(path, MAX_RESULTS_BYTES)
    if not isinstance(doc, dict):
        raise UserError(f"{path}: expected an object with meta and results")
    meta = doc.get("meta", {})
    if not isinstance(meta, dict) or not all(isinstance(v, bool) for v in meta.values()):
        raise UserError(f"{path}: meta: expected an object of booleans (use_camera, use_lidar, ...)")
    results = doc.get("results")
    if not isinstance(results, dict):
        raise UserError(f"{path}: results: expected an object of sample token -> list of boxes")
    frames = frames_by_token(logs)
    unknown = [t for t in results if t not in frames]
    if unknown:
        raise UserError(
            f"{path}: results.{shown_name(unknown[0])}: a sample token of none of the logs ({len(unknown)} such)"
        )
    out = {}
    for token, boxes in results.items():
        log, frame = frames[token]
        where = f"{path}: results.{shown_name(token)}"
        if not isinstance(boxes, list):
            raise UserError(f"{where}: expected a list of boxes")
        if len(boxes) > MAX_RESULT_BOXES:
            raise UserError(f"{where}: {len(boxes)} boxes, the benchmark allows at most {MAX_RESULT_BOXES}")
        T_ego_world = invert_transform(frame.T_world_ego)
        rows, scores, classes = [], [], []
        for i, box in enumerate(boxes):
            name, t, (w, l, h), q, score = _box(box, token, f"{where}[{i}]")
            if RESULT_CLASSES[name] is None:
                continue
            T = T_ego_world @ make_transform(rotation_from_wxyz(q), t)
            rows.append([*T[:3, 3], l, w, h, float(yaw_of_rotation(T[:3, :3]))])
            scores.append(score)
            classes.append(CLASS_IDS[RESULT_CLASSES[name]])
        out[(str(frame.log_dir), frame.index)] = (
            np.asarray(rows, float).reshape(-1, 7),
            np.asarray(scores, float),
            np.asarray(classes, np.int64),
        )
    return out


def _box(box, token: str, where: str) -> tuple[str, np.ndarray, list[float], np.ndarray, float]:
    """``(detection_name, translation [3], size [w, l, h], rotation (w, x, y, z) [4], score)`` of one
    box of a results file, each checked as the benchmark states it (numbers are JSON numbers:
    no booleans, no strings, no nested lists); a one-line error naming ``where`` and the field."""
    if not isinstance(box, dict):
        raise UserError(f"{where}: expected an object (a box), got {shown(box)}")
    name = box.get("detection_name")
    if not isinstance(name, str) or name not in RESULT_CLASSES:
        raise UserError(f"{where}.detection_name: expected one of {', '.join(RESULT_CLASSES)}, got {shown(name)}")
    if "sample_token" in box and box["sample_token"] != token:
        got = shown(box["sample_token"])
        raise UserError(f"{where}.sample_token: expected the token the box is listed under, got {got}")
    if not isinstance(box.get("attribute_name", ""), str):
        raise UserError(f"{where}.attribute_name: expected a string, got {shown(box['attribute_name'])}")
    t = numbers(box.get("translation"), 3, MAX_POSITION, f"{where}.translation")
    size = numbers(box.get("size"), 3, MAX_SIZE, f"{where}.size")
    if min(size) <= 0:
        raise UserError(f"{where}.size: expected sizes w, l, h of more than 0 m, got {shown(size)}")
    q = numbers(box.get("rotation"), 4, 1e6, f"{where}.rotation")
    low, high = QUATERNION_NORM
    if not low <= math.hypot(*q) <= high:  # math.hypot neither overflows nor underflows
        raise UserError(f"{where}.rotation: expected a quaternion (w, x, y, z) of norm {low:g} to {high:g}")
    if "velocity" in box:
        numbers(box["velocity"], 2, MAX_SPEED, f"{where}.velocity", nulls=True)
    (score,) = numbers([box.get("detection_score")], 1, 1.0, f"{where}.detection_score")
    if score < 0:
        raise UserError(f"{where}.detection_score: expected a number from 0 to 1, got {score!r}")
    return name, np.array(t), size, np.array(q), score


#: The detection benchmark's name our classes are written as.
RESULT_NAME = {"vehicle": "car", "human": "pedestrian"}


def results_document(logs: list, predictions: dict) -> dict:
    """A nuScenes results file of ``predictions``: ``(log folder, frame index) -> (boxes [N, 7],
    scores [N], class ids [N])`` in each frame's ego frame, moved into the global frame, sizes
    w, l, h; every frame of ``logs`` has an entry (empty without predictions)."""
    results = {}
    for log in logs:
        for frame, token in zip(log.frames, sample_tokens(log)):
            boxes, scores, classes = predictions.get((str(frame.log_dir), frame.index), (np.zeros((0, 7)), [], []))
            out = []
            for b, score, cls in list(zip(boxes, scores, classes))[:MAX_RESULT_BOXES]:
                T = frame.T_world_ego @ make_transform(rotation_z(float(b[6])), np.asarray(b[:3], float))
                out.append({
                    "sample_token": token, "translation": [float(v) for v in T[:3, 3]],
                    "size": [float(b[4]), float(b[3]), float(b[5])],
                    "rotation": [float(v) for v in quaternion_wxyz(T[:3, :3])], "velocity": [0.0, 0.0],
                    "detection_name": RESULT_NAME[CLASS_NAMES[int(cls)]], "detection_score": float(score),
                    "attribute_name": "",
                })  # fmt: skip
            results[token] = out
    meta = {"use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False, "use_external": False}
    return {"meta": meta, "results": results}
