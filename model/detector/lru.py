"""The inspection's memory: a dict bounded by entries and by the bytes of the tensors and arrays
its values hold (:class:`BoundedLRU`), the most recently used kept."""

from __future__ import annotations

import dataclasses
from collections import OrderedDict

import numpy as np
import torch


def payload_bytes(value) -> int:
    """Bytes of the tensors and arrays reachable from ``value`` (dataclasses, dicts, lists,
    tuples), each storage counted once: what holding ``value`` keeps in memory, near enough."""
    seen: set[int] = set()
    total = 0
    stack = [value]
    while stack:
        v = stack.pop()
        if isinstance(v, torch.Tensor):
            storage = v.untyped_storage()
            if storage.data_ptr() not in seen:
                seen.add(storage.data_ptr())
                total += storage.nbytes()
        elif isinstance(v, np.ndarray):
            base = v if v.base is None else v.base
            if isinstance(base, np.ndarray) and id(base) not in seen:
                seen.add(id(base))
                total += base.nbytes
        elif dataclasses.is_dataclass(v) and not isinstance(v, type):
            stack.extend(getattr(v, f.name) for f in dataclasses.fields(v))
        elif isinstance(v, dict):
            stack.extend(v.values())
        elif isinstance(v, (list, tuple)):
            stack.extend(v)
    return total


class BoundedLRU:
    """A dict that keeps its most recently used entries, at most ``capacity`` of them and at most
    ``max_bytes`` of their :func:`payload_bytes`, and drops the rest (the newest entry always
    stays, even alone over the budget)."""

    def __init__(self, capacity: int, max_bytes: int | None = None):
        if capacity < 1:
            raise ValueError(f"capacity: expected at least 1, got {capacity}")
        self.capacity = capacity
        self.max_bytes = max_bytes
        self.bytes = 0
        self.evicted = 0  # bytes of the entries dropped so far
        self._items: OrderedDict = OrderedDict()  # key -> (value, bytes)

    def get(self, key):
        if key not in self._items:
            return None
        self._items.move_to_end(key)
        return self._items[key][0]

    def put(self, key, value) -> None:
        if key in self._items:
            self.bytes -= self._items.pop(key)[1]
        size = payload_bytes(value) if self.max_bytes is not None else 0
        self._items[key] = (value, size)
        self.bytes += size
        while len(self._items) > 1 and (
            len(self._items) > self.capacity or (self.max_bytes is not None and self.bytes > self.max_bytes)
        ):
            gone = self._items.popitem(last=False)[1][1]
            self.bytes -= gone
            self.evicted += gone

    def __len__(self) -> int:
        return len(self._items)
