"""Checkpoints: safetensors weights with a JSON config beside them. No pickle anywhere.

A checkpoint ``NAME`` is two files: ``NAME.safetensors`` (tensors only) and ``NAME.json``::

    {"format": "priorlens-checkpoint", "version": 1, "kind": "backbone",
     "config": {...dataclass fields...}, "history": {...}, "weights_sha256": "..."}

Loading checks, and reports on one line naming the file and field: that both files exist, that
the weights file is safetensors, that it is the one the JSON describes (hash), that the kind and
every config field match the code's dataclass, and that the tensors fit the model built from that
config. Resumable training state (optimizer moments, step counters) is flattened into tensors and
JSON the same way (:func:`optimizer_to_tensors`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from model.atomic import atomic_write_bytes, atomic_write_json
from model.errors import UserError
from model.files import read_json, read_regular

#: Most bytes a checkpoint's weights may hold (our largest is under 20 MB; a ViT-L is 1.2 GB).
MAX_WEIGHTS_BYTES = 4 * 2**30

FORMAT_NAME = "priorlens-checkpoint"
FORMAT_VERSION = 1


class CheckpointError(UserError, ValueError):
    """A checkpoint that cannot be used; the message is one line naming the file and field."""


def checkpoint_paths(path: str | Path) -> tuple[Path, Path]:
    """``(NAME.safetensors, NAME.json)`` for ``NAME``, ``NAME.safetensors`` or ``NAME.json``."""
    path = Path(path)
    if path.suffix in (".safetensors", ".json"):
        path = path.with_suffix("")
    return path.with_name(path.name + ".safetensors"), path.with_name(path.name + ".json")


def config_to_json(config: Any) -> dict:
    """A config dataclass (or an already JSON-shaped dict) as plain JSON values."""
    return json.loads(json.dumps(config if isinstance(config, dict) else dataclasses.asdict(config)))


def config_from_json(cls: type, raw: Any, file: Path) -> Any:
    """Rebuild dataclass ``cls`` from JSON; a missing, unknown or mistyped field is an error, except
    the fields of ``cls.ADDED_FIELDS`` (added later), which take the value given there."""
    if not isinstance(raw, dict):
        raise CheckpointError(f"{file}: config: expected an object of {cls.__name__} fields")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    # A field added after older files were written takes the value those files meant.
    raw = {**{k: v for k, v in getattr(cls, "ADDED_FIELDS", {}).items() if k not in raw}, **raw}
    unknown = sorted(set(raw) - set(fields))
    missing = sorted(set(fields) - set(raw))
    if unknown or missing:
        raise CheckpointError(
            f"{file}: config: does not match this priorlens's {cls.__name__} "
            f"(unknown fields {unknown}, missing fields {missing})"
        )
    hints = typing.get_type_hints(cls)
    values = {}
    for name, value in raw.items():
        if dataclasses.is_dataclass(hints[name]):  # a nested config, e.g. the detector's priors
            values[name] = config_from_json(hints[name], value, file)
            continue
        origin = typing.get_origin(hints[name])
        if origin is tuple and isinstance(value, list):
            value = tuple(value)
        expected = origin or hints[name]
        if expected is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(expected, type) and not isinstance(value, expected):
            raise CheckpointError(f"{file}: config.{name}: expected {expected.__name__}, got {json.dumps(value)}")
        values[name] = value
    try:
        return cls(**values)
    except (ValueError, TypeError) as e:  # the config's own checks (__post_init__)
        raise CheckpointError(f"{file}: config: {e}") from None


def check_sizes(config: Any, names: tuple[str, ...], maximum: int = 1 << 16) -> None:
    """Raise ValueError unless each named field of ``config`` is an integer in 1..``maximum``
    (or a tuple of them): sizes from a file must not allocate without bound."""
    for name in names:
        value = getattr(config, name)
        for v in value if isinstance(value, tuple) else (value,):
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= maximum:
                raise ValueError(f"{name}: expected whole numbers from 1 to {maximum}, got {value!r}")


def save_checkpoint(
    path: str | Path, kind: str, config: Any, tensors: dict[str, torch.Tensor], history: dict | None = None
) -> Path:
    """Write ``NAME.safetensors`` and ``NAME.json`` atomically (weights first, then the JSON that
    names their hash, so a reader never pairs new JSON with old weights)."""
    weights, meta = checkpoint_paths(path)
    data = save_safetensors({k: v.detach().contiguous().cpu() for k, v in tensors.items()})
    atomic_write_bytes(weights, data)
    doc = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "kind": kind,
        "config": config_to_json(config),
        "history": history or {},
        "weights_sha256": hashlib.sha256(data).hexdigest(),
    }
    atomic_write_json(meta, doc)
    return weights


def read_checkpoint(path: str | Path, kind: str, config_cls: type) -> tuple[Any, dict[str, torch.Tensor], dict]:
    """Read a checkpoint of ``kind``: returns ``(config, tensors, json document)``."""
    weights, meta = checkpoint_paths(path)
    for f in (meta, weights):
        if not f.exists():
            raise CheckpointError(f"{f}: checkpoint file is missing")
    doc = read_json(meta, error=CheckpointError)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT_NAME:
        raise CheckpointError(f'{meta}: format: expected "{FORMAT_NAME}"')
    version = doc.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version != FORMAT_VERSION:
        raise CheckpointError(f"{meta}: version: expected {FORMAT_VERSION}, got {json.dumps(doc.get('version'))}")
    if doc.get("kind") != kind:
        raise CheckpointError(f"{meta}: kind: expected a {kind} checkpoint, got {json.dumps(doc.get('kind'))}")
    config = config_from_json(config_cls, doc.get("config"), meta)
    data = read_regular(weights, MAX_WEIGHTS_BYTES, CheckpointError)
    try:
        tensors = load_safetensors(data)
    except (SafetensorError, ValueError, OSError) as e:
        raise CheckpointError(f"{weights}: not a safetensors file ({str(e).splitlines()[0][:80]})") from None
    if doc.get("weights_sha256") != hashlib.sha256(data).hexdigest():
        raise CheckpointError(f"{weights}: weights do not match the hash in {meta.name} (replaced or damaged)")
    return config, tensors, doc


def build_for_weights(build: Callable[[], torch.nn.Module], tensors: dict[str, torch.Tensor], file: Path):
    """The module ``build()`` makes, with ``tensors`` loaded. It is first built on the meta device
    (no memory) and checked against the weights, so a config that asks for a huge model is refused
    before anything is allocated: the weights file, whose size is real, bounds the model."""
    with torch.device("meta"):
        probe = build()
    _check_fit(probe, tensors, file)
    module = build()
    module.load_state_dict(tensors)  # the probe's names and shapes are the module's
    return module


def load_module_state(module: torch.nn.Module, tensors: dict[str, torch.Tensor], file: Path) -> None:
    """Load weights into ``module``; names or shapes that do not fit are one clear error."""
    _check_fit(module, tensors, file)
    module.load_state_dict(tensors)


def _check_fit(module: torch.nn.Module, tensors: dict[str, torch.Tensor], file: Path) -> None:
    own = module.state_dict()
    missing = sorted(set(own) - set(tensors))
    unexpected = sorted(set(tensors) - set(own))
    if missing or unexpected:
        raise CheckpointError(
            f"{file}: weights do not fit the model built from its config "
            f"({len(missing)} missing, e.g. {missing[:2]}; {len(unexpected)} unexpected, e.g. {unexpected[:2]})"
        )
    for name, t in tensors.items():
        if own[name].shape != t.shape:
            raise CheckpointError(
                f"{file}: weight {name}: shape {tuple(t.shape)} does not fit the model's {tuple(own[name].shape)}"
            )


def optimizer_to_tensors(optimizer: torch.optim.Optimizer, prefix: str = "optimizer.") -> tuple[dict, dict]:
    """Flatten an optimizer's state into tensors and a JSON-able remainder (hyper-parameters)."""
    state = optimizer.state_dict()
    tensors, scalars = {}, {}
    for idx, per_param in state["state"].items():
        for key, value in per_param.items():
            if torch.is_tensor(value):
                tensors[f"{prefix}{idx}.{key}"] = value
            else:
                scalars[f"{idx}.{key}"] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def optimizer_from_tensors(
    optimizer: torch.optim.Optimizer, tensors: dict, extra: dict, prefix: str = "optimizer."
) -> None:
    """Inverse of :func:`optimizer_to_tensors`."""
    state: dict[int, dict] = {}
    for name, value in tensors.items():
        if name.startswith(prefix):
            idx, key = name[len(prefix) :].split(".", 1)
            state.setdefault(int(idx), {})[key] = value
    for name, value in extra.get("scalars", {}).items():
        idx, key = name.split(".", 1)
        state.setdefault(int(idx), {})[key] = value
    optimizer.load_state_dict({"state": state, "param_groups": extra["param_groups"]})


def save_half_copy(source: str | Path, dest: str | Path) -> Path:
    """Copy a checkpoint with its floating-point tensors in float16 (half the bytes), keeping its
    kind, config and history; returns the new weights path."""
    weights, meta = checkpoint_paths(source)
    doc = read_json(meta, error=CheckpointError)
    fields_ok = isinstance(doc, dict) and isinstance(doc.get("kind"), str) and "config" in doc
    if not fields_ok or not isinstance(doc.get("history", {}), dict):
        raise CheckpointError(f"{meta}: expected a checkpoint's JSON (a kind, a config, a history object)")
    tensors = load_safetensors(read_regular(weights, MAX_WEIGHTS_BYTES, CheckpointError))
    half = {k: (v.half() if v.is_floating_point() else v) for k, v in tensors.items()}
    history = doc.get("history", {}) | {"shipped_as": "float16"}
    return save_checkpoint(dest, doc["kind"], doc["config"], half, history)
