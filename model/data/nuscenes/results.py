"""nuScenes results files in and out: the detection benchmark's predictions per sample token."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from model.classes import CLASS_NAMES
from model.data.nuscenes.tables import stable_token
from model.errors import UserError
from model.geometry import (
    invert_transform,
    make_transform,
    quaternion_wxyz,
    rotation_from_wxyz,
    rotation_z,
    yaw_of_rotation,
)

#: The detection benchmark's class names and the class each becomes (the others are left out).
RESULT_CLASSES = {
    "car": "vehicle", "truck": "vehicle", "bus": "vehicle", "trailer": "vehicle", "construction_vehicle": "vehicle",
    "pedestrian": "human",
    "motorcycle": None, "bicycle": None, "traffic_cone": None, "barrier": None,
}  # fmt: skip
#: The benchmark's limit of boxes per sample.
MAX_RESULT_BOXES = 500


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
    try:
        doc = json.loads(path.read_text())
    except OSError as e:
        raise UserError(f"{path}: cannot read ({e.strerror})") from None
    except ValueError as e:
        raise UserError(f"{path}: not JSON ({e})") from None
    results = doc.get("results") if isinstance(doc, dict) else None
    if not isinstance(results, dict):
        raise UserError(f"{path}: results: expected an object of sample token -> list of boxes")
    frames = frames_by_token(logs)
    unknown = [t for t in results if t not in frames]
    if unknown:
        raise UserError(f"{path}: results.{unknown[0]}: a sample token of none of the logs ({len(unknown)} such)")
    out = {}
    for token, boxes in results.items():
        log, frame = frames[token]
        where = f"{path}: results.{token}"
        if not isinstance(boxes, list):
            raise UserError(f"{where}: expected a list of boxes")
        if len(boxes) > MAX_RESULT_BOXES:
            raise UserError(f"{where}: {len(boxes)} boxes, the benchmark allows at most {MAX_RESULT_BOXES}")
        T_ego_world = invert_transform(frame.T_world_ego)
        rows, scores, classes = [], [], []
        for i, box in enumerate(boxes):
            name = box.get("detection_name") if isinstance(box, dict) else None
            if not isinstance(name, str) or name not in RESULT_CLASSES:
                raise UserError(
                    f"{where}[{i}].detection_name: expected one of {', '.join(RESULT_CLASSES)}, got {name!r}"
                )
            try:
                t = np.asarray(box["translation"], float).reshape(3)
                w, l, h = np.asarray(box["size"], float).reshape(3)
                q = np.asarray(box["rotation"], float).reshape(4)
                score = float(box["detection_score"])
            except (KeyError, TypeError, ValueError):
                raise UserError(
                    f"{where}[{i}]: expected translation [3], size [3], rotation [4], detection_score"
                ) from None
            values = np.concatenate([t, [w, l, h], q, [score]])
            if not np.isfinite(values).all() or min(w, l, h) <= 0 or not 0 < np.abs(q).max() < 1e6:
                raise UserError(
                    f"{where}[{i}]: expected finite numbers, positive sizes and a rotation quaternion of non-zero, "
                    "moderate norm"
                )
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
