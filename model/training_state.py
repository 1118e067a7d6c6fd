"""What the backbone and detector trainings share: the learning-rate schedule, the resumable
training state (weights, optimizer moments, step and history in a safetensors checkpoint) and the
clock of a run (how long it trained, on which machines)."""

from __future__ import annotations

import math
import platform
import threading
import time
from pathlib import Path
from typing import Any

import torch

from model.checkpoint import (
    checkpoint_paths,
    load_module_state,
    optimizer_from_tensors,
    optimizer_to_tensors,
    read_checkpoint,
    save_checkpoint,
)
from model.errors import UserError


def warmup_cosine_lr(step: int, total: int, peak: float, warmup: int) -> float:
    """Linear warm-up over ``warmup`` steps to ``peak``, then cosine decay to zero at ``total``."""
    if step < warmup:
        return peak * (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return 0.5 * peak * (1 + math.cos(math.pi * min(1.0, progress)))


def save_training_state(
    path: Path, kind: str, config: Any, model: torch.nn.Module, optimizer, step: int, train: dict, history: dict
) -> None:
    """Write weights, optimizer moments, the step, the training config and the history."""
    opt_tensors, opt_extra = optimizer_to_tensors(optimizer)
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()} | opt_tensors
    save_checkpoint(
        path, kind, config, tensors, {"step": step, "train_config": train, "optimizer": opt_extra, **history}
    )


def resume_training_state(
    path: Path,
    kind: str,
    config: Any,
    model: torch.nn.Module,
    optimizer,
    train: dict,
    history_keys: tuple[str, ...],
    added: dict | None = None,
) -> tuple[int, dict] | None:
    """Load a state written by :func:`save_training_state` into ``model`` and ``optimizer``;
    returns ``(step, history)``, or None when there is none. A state of another configuration is a
    one-line error (the run folder belongs to another run). ``added``: fields of ``train`` added
    after states were first written, with the value a state without them meant."""
    if not checkpoint_paths(path)[1].is_file():
        return None
    saved, tensors, doc = read_checkpoint(path, kind, type(config))
    saved_train = doc["history"].get("train_config")
    if isinstance(saved_train, dict):
        saved_train = {**(added or {}), **saved_train}
    if saved != config or saved_train != train:
        raise UserError(f"{checkpoint_paths(path)[1]}: a run with another configuration is in this folder")
    load_module_state(model, {k[6:]: v for k, v in tensors.items() if k.startswith("model.")}, path)
    optimizer_from_tensors(optimizer, tensors, doc["history"]["optimizer"])
    return int(doc["history"]["step"]), {k: doc["history"][k] for k in history_keys if k in doc["history"]}


def this_machine(device: str = "cpu", processes: int = 1) -> dict:
    """What a training process runs on: the CPU's model name, torch's threads, the device (with the
    GPU's name under cuda) and the number of processes of the run."""
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    entry = {"cpu": cpu or "unknown", "threads": torch.get_num_threads(), "device": device, "processes": processes}
    if device.startswith("cuda") and torch.cuda.is_available():
        entry["gpu"] = torch.cuda.get_device_name()
    return entry


#: How often the heartbeat thread looks at the clock, and how late a beat must come to count as
#: time the process did not run (stopped by ``SIGSTOP`` or Ctrl-Z): a sleeping thread of a busy
#: process wakes within milliseconds.
HEARTBEAT_S = 0.5
STOPPED_AFTER_S = 2.0
_real_monotonic = time.monotonic  # the heartbeat's own clock, whatever a caller does to time.monotonic
_stopped = {"seconds": 0.0, "thread": None}
_stopped_lock = threading.Lock()


def stopped_seconds() -> float:
    """Seconds this process has not run since the first call (stopped, then continued), as a
    heartbeat thread sees them: beats late by more than :data:`STOPPED_AFTER_S`."""
    with _stopped_lock:
        if _stopped["thread"] is None:
            _stopped["thread"] = threading.Thread(target=_heartbeat, name="priorlens-heartbeat", daemon=True)
            _stopped["thread"].start()
        return _stopped["seconds"]


def _heartbeat() -> None:
    while True:
        _beat(_real_monotonic, time.sleep)


def _beat(clock, sleep) -> None:
    """One beat: ``sleep`` for :data:`HEARTBEAT_S` as ``clock`` tells; a beat late by more than
    :data:`STOPPED_AFTER_S` adds its lateness to the seconds the process did not run."""
    start = clock()
    sleep(HEARTBEAT_S)
    late = clock() - start - HEARTBEAT_S
    if late > STOPPED_AFTER_S:
        with _stopped_lock:
            _stopped["seconds"] += late


class TrainingClock:
    """How long a run has trained, summed over its resumes: ``history["seconds"]`` of wall time
    (what went into the checkpoints: the steps after the last one an interruption loses are not
    counted, they are trained again; nor is the time the process was stopped,
    :func:`stopped_seconds`), and ``history["machines"]``, each machine it ran on once
    (:func:`this_machine`). Values a resumed history holds that are not of these types start over."""

    def __init__(self, history: dict, device: str = "cpu", processes: int = 1):
        seconds = history.get("seconds")
        valid = isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds >= 0
        history["seconds"] = float(seconds) if valid else 0.0
        machines = history.get("machines")
        machines = [m for m in machines if isinstance(m, dict)] if isinstance(machines, list) else []
        here = this_machine(device, processes)
        if here not in machines:
            machines.append(here)
        history["machines"] = machines
        self.history = history
        self._since, self._stopped = time.monotonic(), stopped_seconds()

    def lap(self) -> None:
        """Add the time since the last lap (or the start) to ``history["seconds"]``, less the time
        the process was stopped meanwhile: call it right before the history is written."""
        now, stopped = time.monotonic(), stopped_seconds()
        self.history["seconds"] += max(0.0, now - self._since - (stopped - self._stopped))
        self._since, self._stopped = now, stopped
