"""The trace file: any DETR3D-family decoder's per-layer state for a set of frames, read by the
inspector as one more detector (docs/trace-format.md).

A trace file is a safetensors file. Its metadata entry ``priorlens_trace`` is a JSON header that
states the conventions (coordinate frame, box order, classes, cameras) and names the frames; its
tensors are named ``<frame>.<field>`` (``0.reference``, ``0.boxes``, ...), per frame and per layer.
safetensors holds tensors and strings only, so reading a file runs none of its content.

The reader checks everything before it returns: one wrong field is a one-line :class:`UserError`
that names the file and the field, and what was expected.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from model.atomic import atomic_write_bytes
from model.classes import CLASS_IDS, CLASS_NAMES
from model.errors import UserError, shown, shown_name
from model.files import read_regular
from model.geometry import is_rotation, transform_points, wrap_yaw
from model.jsonio import parse_json

FORMAT = "priorlens-trace"
VERSION = 1
#: The safetensors metadata key that holds the JSON header.
HEADER_KEY = "priorlens_trace"

#: Box column orders a file may state; ours is the first (model/geometry.py).
BOX_ORDERS = ("x,y,z,l,w,h,yaw", "x,y,z,w,l,h,yaw")
#: ``ego``: each frame's ego frame (x forward, y left, z up); ``sensor``: a frame of the file's
#: choice, with a per-frame ``T_ego_trace`` [4, 4] that carries it into the ego frame.
FRAMES = ("ego", "sensor")
#: What the file's class names may be: ours, or nuScenes detection names (folded into ours).
NUSCENES_CLASSES = {
    "car": "vehicle", "truck": "vehicle", "bus": "vehicle", "trailer": "vehicle", "construction_vehicle": "vehicle",
    "pedestrian": "human",
    "motorcycle": None, "bicycle": None, "traffic_cone": None, "barrier": None,
}  # fmt: skip
#: Query provenance codes (``origin_kind``), as model/detector/trace.py numbers them.
ORIGIN_KINDS = {0: "learned or unknown", 1: "camera ray", 2: "lidar point", 3: "image pixel"}
#: Ray sources a camera may number (``origin_source``): the inspector keys a ray by camera and source.
MAX_SOURCES = 100000
#: The most layers, queries, cameras and levels a file may hold per frame; classes and frames a file.
LIMITS = {"layers": 64, "queries": 20000, "cameras": 32, "levels": 16, "classes": 1000, "frames": 100000}
#: Most bytes a trace file may hold: about 1,700 frames of a DETR3D with 900 queries and every
#: field (1.2 MB a frame), 4,000 of ours. The file is read into memory.
MAX_TRACE_BYTES = 2 << 30
#: Longest string (a camera, log or sample token, the ``detector`` text) a header may hold.
MAX_TEXT = 1000
#: Highest frame index a ``{log, frame}`` id may name.
MAX_FRAME_INDEX = 2**31 - 1


@dataclass
class FrameTrace:
    """One frame's trace, in the conventions of its file (``L`` layers, ``Q`` queries, ``C``
    classes, ``N`` cameras, ``K`` feature levels).

    ``reference`` [L, Q, 3] metres: where each layer sampled; ``boxes`` [L, Q, 7] each layer's
    boxes (centre metres, sizes metres in the file's box order, yaw radians); ``scores`` [L, Q, C]
    class scores in [0, 1]. Optional: ``initial_reference`` [Q, 3] (the references before layer 1;
    default those of layer 1), ``uv`` [L, N, Q, 2] sampling locations in original-image pixels
    (u right, v down, pixel centres at integers) with ``valid`` [L, N, Q], ``weights`` [L, Q, N, K]
    attention weights, the query provenance ``origin_*`` [Q] (-1 where it does not apply) and, for a
    ``sensor`` frame, ``T_ego_trace`` [4, 4].
    """

    reference: np.ndarray
    boxes: np.ndarray
    scores: np.ndarray
    initial_reference: np.ndarray | None = None
    uv: np.ndarray | None = None
    valid: np.ndarray | None = None
    weights: np.ndarray | None = None
    origin_kind: np.ndarray | None = None
    origin_camera: np.ndarray | None = None
    origin_source: np.ndarray | None = None  # the 2D source (box) of a ray, numbered within its camera
    origin_step: np.ndarray | None = None
    origin_lidar_index: np.ndarray | None = None
    origin_pixel: np.ndarray | None = None  # [Q, 2] u, v of a pixel query (a single-camera detector)
    T_ego_trace: np.ndarray | None = None


#: Per field: its dimensions (``L``, ``Q``, ``C``, ``N``, ``K`` or a number) and its kind.
SHAPES: dict[str, tuple[tuple, str]] = {
    "reference": (("L", "Q", 3), "float"),
    "boxes": (("L", "Q", 7), "float"),
    "scores": (("L", "Q", "C"), "float"),
    "initial_reference": (("Q", 3), "float"),
    "uv": (("L", "N", "Q", 2), "float"),
    "valid": (("L", "N", "Q"), "bool"),
    "weights": (("L", "Q", "N", "K"), "float"),
    "origin_kind": (("Q",), "int"),
    "origin_camera": (("Q",), "int"),
    "origin_source": (("Q",), "int"),
    "origin_step": (("Q",), "int"),
    "origin_lidar_index": (("Q",), "int"),
    "origin_pixel": (("Q", 2), "float"),
    "T_ego_trace": ((4, 4), "float"),
}
ORIGIN_FIELDS = ("origin_kind", "origin_camera", "origin_source", "origin_step", "origin_lidar_index", "origin_pixel")


@dataclass
class TraceHeader:
    """What a trace file states once: ``classes`` (ours or nuScenes detection names, the order of
    ``scores``), ``cameras`` (the order of ``uv``, ``valid``, ``weights`` and ``origin_camera``),
    the coordinate ``frame`` (:data:`FRAMES`), the ``box_order`` (:data:`BOX_ORDERS`), a free-text
    ``detector`` name, and per frame an id: ``{"sample_token": ...}`` and/or ``{"log": NAME,
    "frame": INDEX}``."""

    classes: list[str]
    cameras: list[str]
    frames: list[dict] = field(default_factory=list)
    frame: str = "ego"
    box_order: str = BOX_ORDERS[0]
    detector: str = ""

    def to_json(self) -> dict:
        return {
            "format": FORMAT,
            "version": VERSION,
            "conventions": {
                "frame": self.frame,
                "box_order": self.box_order,
                "units": "metres, radians; yaw counter-clockwise about +z from +x",
                "pixels": "original image pixels, u right, v down, pixel centres at integers",
                "scores": "class probabilities in [0, 1] (sigmoid)",
            },
            "detector": self.detector,
            "classes": self.classes,
            "cameras": self.cameras,
            "frames": self.frames,
        }


def write_traces(path: str | Path, header: TraceHeader, traces: list[FrameTrace]) -> Path:
    """Write ``traces`` (one per ``header.frames`` entry) as a trace file, atomically; the file is
    checked as the reader checks it, so what is written can be read."""
    from safetensors.numpy import save

    if len(traces) != len(header.frames):
        raise ValueError(f"{len(traces)} traces for {len(header.frames)} frame ids")
    tensors = {}
    for i, trace in enumerate(traces):
        for f in fields(FrameTrace):
            value = getattr(trace, f.name)
            if value is not None:
                kind = SHAPES[f.name][1]
                dtype = {"float": np.float32, "int": np.int64, "bool": np.uint8}[kind]
                tensors[f"{i}.{f.name}"] = np.ascontiguousarray(np.asarray(value).astype(dtype))
    doc = header.to_json()
    data = save(tensors, metadata={HEADER_KEY: json.dumps(doc)})
    path = Path(path)
    _check_all(path, doc, tensors)
    atomic_write_bytes(path, data)
    return path


@dataclass
class TraceFile:
    """A checked trace file: its header and each frame's trace, still in the file's conventions."""

    path: Path
    header: TraceHeader
    traces: list[FrameTrace]

    @property
    def num_layers(self) -> int:
        return self.traces[0].reference.shape[0] if self.traces else 1


def read_trace_file(path: str | Path) -> TraceFile:
    """Read and check a trace file (module docstring); one-line errors name the file and field."""
    from safetensors import SafetensorError
    from safetensors.numpy import load

    path = Path(path)
    data = read_regular(path, MAX_TRACE_BYTES)
    meta = _metadata(data, path)
    try:
        tensors = load(data)
    except KeyError as e:  # a dtype numpy has not, such as bfloat16
        raise UserError(
            f"{path}: tensor dtype {shown(e.args[0] if e.args else e)}: expected F16, F32, F64, integers or BOOL"
        ) from None
    except (SafetensorError, ValueError, TypeError) as e:
        raise UserError(f"{path}: not a safetensors file ({shown(str(e).splitlines()[0] if str(e) else e)})") from None
    raw = meta.get(HEADER_KEY) if isinstance(meta, dict) else None
    if not isinstance(raw, str):
        raise UserError(f"{path}: metadata.{HEADER_KEY}: expected the JSON header of a trace (docs/trace-format.md)")
    doc = parse_json(raw, f"{path}: metadata.{HEADER_KEY}")
    header, traces = _check_all(path, doc, tensors)
    return TraceFile(path, header, traces)


def _metadata(data: bytes, path: Path) -> dict | None:
    """The ``__metadata__`` of a safetensors file's JSON header (safetensors' numpy reader drops it)."""
    if len(data) < 8:
        raise UserError(f"{path}: not a safetensors file (shorter than its header length)")
    n = int.from_bytes(data[:8], "little")
    if n > len(data) - 8 or n > 100 << 20:
        raise UserError(f"{path}: not a safetensors file (header length {n} past the end)")
    head = parse_json(data[8 : 8 + n], f"{path}: safetensors header")
    return head.get("__metadata__") if isinstance(head, dict) else None


def _check_all(path: Path, doc, tensors: dict[str, np.ndarray]) -> tuple[TraceHeader, list[FrameTrace]]:
    header = _check_header(path, doc)
    per_frame: list[dict[str, np.ndarray]] = [{} for _ in header.frames]
    for name, value in tensors.items():
        index, _, key = name.partition(".")
        if not re.fullmatch(r"0|[1-9][0-9]{0,8}", index) or key not in SHAPES:
            raise UserError(f"{path}: tensor {shown(name)}: expected FRAME.FIELD with FIELD one of {', '.join(SHAPES)}")
        if int(index) >= len(header.frames):
            raise UserError(f"{path}: tensor {name}: frame {index} is past the {len(header.frames)} frames listed")
        per_frame[int(index)][key] = value
    traces = [_check_frame(path, i, header, found) for i, found in enumerate(per_frame)]
    layers = {t.reference.shape[0] for t in traces}
    if len(layers) > 1:
        first = traces[0].reference.shape[0]
        i = next(i for i, t in enumerate(traces) if t.reference.shape[0] != first)
        raise UserError(f"{path}: {i}.reference: {traces[i].reference.shape[0]} layers, frame 0 has {first}")
    return header, traces


def _check_header(path: Path, doc) -> TraceHeader:
    where = f"{path}: metadata.{HEADER_KEY}"
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise UserError(f"{where}.format: expected {FORMAT!r}")
    version = doc.get("version")
    if not _is_index(version) or version != VERSION:  # not true, not 1.0: the integer 1
        raise UserError(f"{where}.version: expected {VERSION}, got {shown(version)}")
    conv = doc.get("conventions")
    if not isinstance(conv, dict):
        raise UserError(f"{where}.conventions: expected an object with frame and box_order")
    for key, allowed in (("frame", FRAMES), ("box_order", BOX_ORDERS)):
        if not isinstance(conv.get(key), str) or conv[key] not in allowed:
            raise UserError(
                f"{where}.conventions.{key}: expected one of {', '.join(allowed)}, got {shown(conv.get(key))}"
            )
    for key in ("units", "pixels", "scores"):  # free text for readers of the file
        if key in conv and not _is_text(conv[key]):
            raise UserError(f"{where}.conventions.{key}: expected a string of at most {MAX_TEXT} characters")
    classes = doc.get("classes")
    known = [*CLASS_NAMES, *NUSCENES_CLASSES]
    if (
        not isinstance(classes, list)
        or not 1 <= len(classes) <= LIMITS["classes"]
        or any(not isinstance(c, str) or c not in known for c in classes)
    ):
        most, names = LIMITS["classes"], ", ".join(known)
        raise UserError(f"{where}.classes: expected a list of class names (1 to {most}), each one of {names}")
    cameras = doc.get("cameras")
    if (
        not isinstance(cameras, list)
        or not 1 <= len(cameras) <= LIMITS["cameras"]
        or any(not _is_text(c) or not c for c in cameras)
        or len(set(cameras)) != len(cameras)
    ):
        raise UserError(f"{where}.cameras: expected a list of 1 to {LIMITS['cameras']} distinct camera names")
    frames = doc.get("frames")
    if not isinstance(frames, list) or len(frames) > LIMITS["frames"]:
        raise UserError(f"{where}.frames: expected a list of at most {LIMITS['frames']} frame ids")
    for i, f in enumerate(frames):
        _check_frame_id(f, f"{where}.frames[{i}]")
    detector = doc.get("detector", "")
    if not _is_text(detector):
        raise UserError(f"{where}.detector: expected a string of at most {MAX_TEXT} characters, got {shown(detector)}")
    return TraceHeader(classes, cameras, frames, conv["frame"], conv["box_order"], detector)


def _check_frame_id(ident, where: str) -> None:
    """A frame id: ``{"sample_token": TOKEN}``, ``{"log": NAME, "frame": INDEX}`` or both; each
    field that is given must be of its kind (a sample token of the wrong kind is refused, not
    passed over for the log and frame)."""
    if not isinstance(ident, dict) or not ("sample_token" in ident or "log" in ident or "frame" in ident):
        raise UserError(f"{where}: expected {{sample_token}} or {{log, frame}} (a frame index >= 0)")
    if "sample_token" in ident and not (_is_text(ident["sample_token"]) and ident["sample_token"]):
        raise UserError(f"{where}.sample_token: expected a token (a string), got {shown(ident['sample_token'])}")
    if "log" in ident or "frame" in ident:
        log, index = ident.get("log"), ident.get("frame")
        if not _is_text(log) or not log:
            raise UserError(f"{where}.log: expected a log name (a string) beside frame, got {shown(log)}")
        if not _is_index(index) or index > MAX_FRAME_INDEX:
            raise UserError(
                f"{where}.frame: expected a frame index 0 to {MAX_FRAME_INDEX} beside log, got {shown(index)}"
            )


def _is_index(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _is_text(value) -> bool:
    """``value`` is a string of at most :data:`MAX_TEXT` characters (shown in an error line only
    through :func:`model.errors.shown`)."""
    return isinstance(value, str) and len(value) <= MAX_TEXT


def _check_frame(path: Path, i: int, header: TraceHeader, found: dict[str, np.ndarray]) -> FrameTrace:
    for key in ("reference", "boxes", "scores"):
        if key not in found:
            raise UserError(f"{path}: {i}.{key}: missing (every frame needs reference, boxes and scores)")
    if header.frame == "sensor" and "T_ego_trace" not in found:
        raise UserError(f"{path}: {i}.T_ego_trace: missing (conventions.frame is sensor)")
    if ("uv" in found) != ("valid" in found):
        raise UserError(f"{path}: {i}.{'valid' if 'uv' in found else 'uv'}: missing (uv and valid come together)")
    if any(k in found for k in ORIGIN_FIELDS) and "origin_kind" not in found:
        raise UserError(f"{path}: {i}.origin_kind: missing (the other origin fields need it)")
    dims: dict[str, int] = {"C": len(header.classes), "N": len(header.cameras)}
    # L and Q are set by the first field that has them, in the order of SHAPES: reference first.
    for key in SHAPES:
        if key in found:
            found[key] = _check_shape(path, f"{i}.{key}", found[key], SHAPES[key], dims)
    t = FrameTrace(**found)
    _check_values(path, i, t, header)
    return t


def _check_shape(path: Path, where: str, value: np.ndarray, spec: tuple[tuple, str], dims: dict) -> np.ndarray:
    shape, kind = spec
    names = {"L": "layers", "Q": "queries", "K": "levels", "N": "cameras", "C": "classes"}
    if value.ndim != len(shape):
        raise UserError(
            f"{path}: {where}: expected {len(shape)} dimensions [{', '.join(map(str, shape))}], got {value.ndim}"
        )
    for d, (want, got) in enumerate(zip(shape, value.shape)):
        if isinstance(want, int):
            if got != want:
                raise UserError(f"{path}: {where}: dimension {d} is {got}, expected {want}")
        elif want not in dims:
            limit = LIMITS.get(names[want], LIMITS["queries"])
            if (want != "Q" and got < 1) or got > limit:
                raise UserError(f"{path}: {where}: {got} {names[want]}, expected 1 to {limit}")
            dims[want] = got
        elif got != dims[want]:
            given = "the header lists" if want in ("C", "N") else "the frame's other fields have"
            raise UserError(f"{path}: {where}: {got} {names[want]} where {given} {dims[want]}")
    if kind == "float":
        if value.dtype.kind != "f":
            raise UserError(f"{path}: {where}: expected floats, got {value.dtype}")
        with np.errstate(over="ignore"):  # checked after the cast: 1e300 in float64 is inf in float32
            value = value.astype(np.float32)
        if not np.isfinite(value).all():
            raise UserError(f"{path}: {where}: expected finite float32 numbers (found NaN or infinity)")
        return value
    if value.dtype.kind not in "iub":
        raise UserError(f"{path}: {where}: expected integers, got {value.dtype}")
    return value.astype(bool) if kind == "bool" else value.astype(np.int64)


def _check_values(path: Path, i: int, t: FrameTrace, header: TraceHeader) -> None:
    if (t.boxes[..., 3:6] <= 0).any() or (t.boxes[..., 3:6] > 1000).any():
        raise UserError(f"{path}: {i}.boxes: expected sizes of 0 to 1000 m (columns 3 to 5)")
    if (np.abs(t.boxes[..., 6]) > 100).any():
        raise UserError(f"{path}: {i}.boxes: expected yaws in radians (column 6, |yaw| <= 100)")
    if (t.scores < 0).any() or (t.scores > 1).any():
        raise UserError(f"{path}: {i}.scores: expected class probabilities in [0, 1]")
    if t.weights is not None and (t.weights < 0).any():
        raise UserError(f"{path}: {i}.weights: expected attention weights >= 0")
    for key in ("reference", "boxes", "initial_reference"):
        value = getattr(t, key)
        if value is not None and np.abs(value[..., :3]).max(initial=0) > 1e5:
            raise UserError(f"{path}: {i}.{key}: positions beyond 100 km")
    for key in ("uv", "origin_pixel"):
        value = getattr(t, key)
        if value is not None and np.abs(value).max(initial=0) > 1e7:
            raise UserError(f"{path}: {i}.{key}: pixels beyond 1e7")
    if t.origin_kind is not None:
        if not np.isin(t.origin_kind, list(ORIGIN_KINDS)).all():
            raise UserError(f"{path}: {i}.origin_kind: expected codes {', '.join(map(str, ORIGIN_KINDS))}")
        bounds = {"origin_camera": len(header.cameras), "origin_source": None, "origin_step": None}
        for key, top in bounds.items():
            value = getattr(t, key)
            if value is not None and ((value < -1).any() or (top is not None and (value >= top).any())):
                raise UserError(f"{path}: {i}.{key}: expected -1 or an index" + (f" below {top}" if top else " >= 0"))
        if t.origin_lidar_index is not None and (t.origin_lidar_index < -1).any():
            raise UserError(f"{path}: {i}.origin_lidar_index: expected -1 or an index >= 0")
        rays = t.origin_kind == 1
        if rays.any():  # a ray is its (camera, source) pair: both must name it
            for key, top in (("origin_camera", len(header.cameras)), ("origin_source", MAX_SOURCES)):
                value = getattr(t, key)
                if value is None or (value[rays] < 0).any() or (value[rays] >= top).any():
                    raise UserError(f"{path}: {i}.{key}: every ray query (origin_kind 1) needs one, 0 to {top - 1}")
    if t.T_ego_trace is not None:
        if header.frame == "ego":
            raise UserError(f"{path}: {i}.T_ego_trace: given, but conventions.frame is ego (say sensor)")
        T = t.T_ego_trace.astype(np.float64)
        if not is_rotation(T[:3, :3], 1e-3) or not np.allclose(T[3], [0, 0, 0, 1]) or np.abs(T[:3, 3]).max() > 1e5:
            raise UserError(f"{path}: {i}.T_ego_trace: expected a rigid transform (rotation, translation, 0 0 0 1)")
        if T[2, 2] < np.cos(np.radians(5)):  # boxes turn about z: the trace frame's z must point up
            raise UserError(f"{path}: {i}.T_ego_trace: expected a frame whose z axis points up (within 5 degrees)")


# --- into the ego frame and our classes ---------------------------------------------------------


def ego_boxes(t: FrameTrace, header: TraceHeader) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(reference [L, Q, 3], boxes [L, Q, 7], initial_reference [Q, 3] | None)`` in the ego
    frame and our box order (x, y, z, l, w, h, yaw)."""
    boxes = t.boxes.astype(np.float64).copy()
    if header.box_order == "x,y,z,w,l,h,yaw":
        boxes[..., [3, 4]] = boxes[..., [4, 3]]
    reference = t.reference.astype(np.float64)
    initial = None if t.initial_reference is None else t.initial_reference.astype(np.float64)
    if t.T_ego_trace is not None:
        T = t.T_ego_trace.astype(np.float64)
        reference = transform_points(T, reference)
        initial = None if initial is None else transform_points(T, initial)
        heading = np.stack([np.cos(boxes[..., 6]), np.sin(boxes[..., 6]), np.zeros(boxes.shape[:-1])], -1)
        heading = heading @ T[:3, :3].T
        boxes[..., :3] = transform_points(T, boxes[..., :3])
        boxes[..., 6] = np.arctan2(heading[..., 1], heading[..., 0])
    boxes[..., 6] = wrap_yaw(boxes[..., 6])
    return reference, boxes, initial


def our_scores(scores: np.ndarray, classes: list[str]) -> np.ndarray:
    """Scores ``[..., len(CLASS_NAMES)]`` of the file's ``scores`` [..., C]: each of our classes
    takes the best of the file's classes that fold into it (0 where none does)."""
    out = np.zeros((*scores.shape[:-1], len(CLASS_NAMES)), np.float32)
    for c, name in enumerate(classes):
        ours = name if name in CLASS_IDS else NUSCENES_CLASSES[name]
        if ours is not None:
            k = CLASS_IDS[ours]
            out[..., k] = np.maximum(out[..., k], scores[..., c])
    return out


def camera_order(header: TraceHeader, names: tuple[str, ...], where: str) -> np.ndarray:
    """Per camera of a rig (``names``), its index among the file's cameras, -1 for a camera the
    file leaves out; a file camera the rig has not is a one-line error."""
    extra = [c for c in header.cameras if c not in names]
    if extra:
        has = ", ".join(map(shown_name, names))
        raise UserError(f"{where}: cameras: {shown_name(extra[0])} is not a camera of the log (it has {has})")
    return np.array([header.cameras.index(n) if n in header.cameras else -1 for n in names], np.int64)


# --- from our decoder ---------------------------------------------------------------------------


def frame_trace_of(trace) -> FrameTrace:
    """A :class:`model.detector.trace.DecoderTrace` of our decoder as a frame of a trace file
    (ego frame, our box order and classes, the rig's cameras)."""
    layers = trace.layers

    def stacked(key):
        values = [getattr(layer, key) for layer in layers]
        return None if any(v is None for v in values) else np.stack([v.numpy() for v in values])

    o = trace.origins
    return FrameTrace(
        reference=stacked("reference"), boxes=stacked("boxes"), scores=stacked("scores"),
        initial_reference=trace.initial_reference.numpy(), uv=stacked("uv"), valid=stacked("valid"),
        weights=stacked("weights"), origin_kind=o.kind.numpy(), origin_camera=o.camera.numpy(),
        origin_source=o.detection.numpy(), origin_step=o.step.numpy(), origin_lidar_index=o.lidar_index.numpy(),
        origin_pixel=None if o.pixel is None else o.pixel.numpy(),
    )  # fmt: skip
