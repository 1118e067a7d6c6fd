"""Giving the memory of evicted cache entries back to the system.

glibc's allocator keeps most freed memory in its arenas for reuse, and a server whose threads
(the tabs, the prefetch worker, torch) allocate and free a few megabytes per frame fragments them:
its RSS keeps creeping up while the caches stay within their budget (``bench/memory.py``).
``malloc_trim(0)`` hands the free pages back. It walks every arena, so it runs only once enough
has been evicted since the last time, and not more often than every few seconds.
"""

from __future__ import annotations

import ctypes
import ctypes.util

#: Bytes the caches must have dropped since the last trim before the next one.
TRIM_AFTER_BYTES = 256 * 2**20
#: The least time (seconds) between two trims.
TRIM_INTERVAL_S = 5.0


def _malloc_trim():
    """glibc's ``malloc_trim``, or None where the C library has none (musl, macOS)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        trim = libc.malloc_trim
    except (OSError, AttributeError):
        return None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return trim


class MemoryReturner:
    """Calls ``malloc_trim(0)`` from :meth:`tick` once the caches have evicted
    :data:`TRIM_AFTER_BYTES` since the last call, at most every :data:`TRIM_INTERVAL_S`."""

    def __init__(self, after_bytes: int = TRIM_AFTER_BYTES, interval_s: float = TRIM_INTERVAL_S, trim=None):
        self.after_bytes, self.interval_s = after_bytes, interval_s
        self._trim = _malloc_trim() if trim is None else trim
        self._evicted_at_last = 0
        self._last = float("-inf")
        self.trims = 0

    def tick(self, evicted_bytes: int, now: float) -> bool:
        """Trim if it is due (``evicted_bytes``: the caches' total so far; ``now``: monotonic
        seconds); whether it did."""
        if self._trim is None or evicted_bytes - self._evicted_at_last < self.after_bytes:
            return False
        if now - self._last < self.interval_s:
            return False
        self._trim(0)
        self._evicted_at_last, self._last = evicted_bytes, now
        self.trims += 1
        return True
